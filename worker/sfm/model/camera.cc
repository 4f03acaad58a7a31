#include "worker/sfm/model/camera.h"

#include <algorithm>
#include <cmath>

namespace citymesh::sfm {

Intrinsics Intrinsics::FromSensor(const api::Sensor& s) {
  Intrinsics in;
  in.width = s.width;
  in.height = s.height;
  const double p[kNumParams] = {s.fx, s.fy, s.cx, s.cy, s.k1, s.k2, s.k3, s.p1, s.p2};
  std::copy(p, p + kNumParams, in.params);
  return in;
}

api::Sensor Intrinsics::ToSensor(const api::Sensor& sensor) const {
  api::Sensor s = sensor;
  s.fx = params[0], s.fy = params[1], s.cx = params[2], s.cy = params[3];
  s.k1 = params[4], s.k2 = params[5], s.k3 = params[6], s.p1 = params[7], s.p2 = params[8];
  return s;
}

std::optional<Eigen::Vector2d> ProjectWorldPoint(const Intrinsics& intrinsics, const Pose& pose,
                                                 const Eigen::Vector3d& world, double min_depth) {
  const Eigen::Vector3d cam = pose.CamFromWorld(world);
  if (!(cam.z() > min_depth)) return std::nullopt;
  // Beyond the radius where the radial polynomial stops growing, distortion folds far-away
  // points back into the image: such a point is outside the field of view, not a pixel.
  const double* p = intrinsics.params;
  const double r2 = (cam.x() * cam.x() + cam.y() * cam.y()) / (cam.z() * cam.z());
  if (1 + r2 * (3 * p[4] + r2 * (5 * p[5] + r2 * 7 * p[6])) <= 0.05) return std::nullopt;
  Eigen::Vector2d uv;
  ProjectCamPoint(intrinsics.params, cam.data(), uv.data());
  return uv;
}

Eigen::Vector2d NormalizedFromPixel(const Intrinsics& in, const Eigen::Vector2d& pixel) {
  const double* p = in.params;
  const Eigen::Vector2d target((pixel.x() - p[2]) / p[0], (pixel.y() - p[3]) / p[1]);
  Eigen::Vector2d x = target;  // distortion is small: the distorted point is a good start
  for (int iteration = 0; iteration < 20; ++iteration) {
    Eigen::Vector2d d;
    DistortNormalized(p, x.x(), x.y(), &d.x(), &d.y());
    const Eigen::Vector2d residual = d - target;
    if (residual.squaredNorm() < 1e-24) break;
    // Numerical Jacobian of the distortion: cheap, and robust for every coefficient set.
    const double h = 1e-7;
    Eigen::Matrix2d jacobian;
    for (int axis = 0; axis < 2; ++axis) {
      Eigen::Vector2d xh = x;
      xh[axis] += h;
      Eigen::Vector2d dh;
      DistortNormalized(p, xh.x(), xh.y(), &dh.x(), &dh.y());
      jacobian.col(axis) = (dh - d) / h;
    }
    x -= jacobian.partialPivLu().solve(residual);
  }
  return x;
}

Eigen::Vector3d WorldRayFromPixel(const Intrinsics& intrinsics, const Pose& pose,
                                  const Eigen::Vector2d& pixel) {
  const Eigen::Vector2d n = NormalizedFromPixel(intrinsics, pixel);
  return (pose.world_from_cam * Eigen::Vector3d(n.x(), n.y(), 1.0)).normalized();
}

double RotationAngleDeg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  const Eigen::Matrix3d r = a.transpose() * b;
  const double c = std::clamp((r.trace() - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * 180.0 / M_PI;
}

}  // namespace citymesh::sfm
