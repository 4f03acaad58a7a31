// The camera model of a survey block (DESIGN.md §4), shared by every SfM part:
//   x_cam = world_from_camᵀ · (X − center)          camera axes x right, y down, z forward
//   (xn, yn) = (x_cam.x / x_cam.z, x_cam.y / x_cam.z)
//   (xd, yd) = Brown–Conrady(xn, yn; k1 k2 k3 p1 p2)   OpenCV's order and formula
//   u = fx · xd + cx,  v = fy · yd + cy
// Pixel (0, 0) is the top-left CORNER of the top-left pixel (its centre is 0.5, 0.5), as in COLMAP
// and in block.json. OpenCV puts pixel centres at integer coordinates: a cv::KeyPoint at pt has
// block pixel coordinates pt + (0.5, 0.5) (see PixelFromOpenCv).
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <Eigen/Geometry>
#include <optional>

#include "api/block.h"

namespace citymesh::sfm {

// Interior orientation with the distortion coefficients in one array, the order Ceres blocks use:
// params = {fx, fy, cx, cy, k1, k2, k3, p1, p2}.
struct Intrinsics {
  static constexpr int kNumParams = 9;
  int width = 0, height = 0;
  double params[kNumParams] = {0, 0, 0, 0, 0, 0, 0, 0, 0};

  double fx() const { return params[0]; }
  double fy() const { return params[1]; }
  double cx() const { return params[2]; }
  double cy() const { return params[3]; }

  static Intrinsics FromSensor(const api::Sensor& sensor);
  // Writes fx fy cx cy k1 k2 k3 p1 p2 back into a copy of `sensor`.
  api::Sensor ToSensor(const api::Sensor& sensor) const;
};

// Exterior orientation: camera centre and rotation from camera to world axes.
struct Pose {
  Eigen::Matrix3d world_from_cam = Eigen::Matrix3d::Identity();
  Eigen::Vector3d center = Eigen::Vector3d::Zero();

  Eigen::Vector3d CamFromWorld(const Eigen::Vector3d& world) const {
    return world_from_cam.transpose() * (world - center);
  }
  Eigen::Vector3d ViewDirection() const { return world_from_cam.col(2); }
};

// Brown–Conrady distortion of normalised coordinates, templated so Ceres can differentiate it.
// p = {fx, fy, cx, cy, k1, k2, k3, p1, p2}.
template <typename T>
void DistortNormalized(const T* p, const T& xn, const T& yn, T* xd, T* yd) {
  const T r2 = xn * xn + yn * yn;
  const T radial = T(1) + r2 * (p[4] + r2 * (p[5] + r2 * p[6]));
  *xd = xn * radial + T(2) * p[7] * xn * yn + p[8] * (r2 + T(2) * xn * xn);
  *yd = yn * radial + p[7] * (r2 + T(2) * yn * yn) + T(2) * p[8] * xn * yn;
}

// Pixel of a point given in camera axes (z > 0 expected; the caller checks), templated for Ceres.
template <typename T>
void ProjectCamPoint(const T* p, const T* cam_point, T* uv) {
  const T xn = cam_point[0] / cam_point[2];
  const T yn = cam_point[1] / cam_point[2];
  T xd, yd;
  DistortNormalized(p, xn, yn, &xd, &yd);
  uv[0] = p[0] * xd + p[2];
  uv[1] = p[1] * yd + p[3];
}

// Pixel of a world point, or nullopt when the point is not in front of the camera (z ≤ min_depth)
// or so far outside the field of view that the distortion polynomial folds it back.
std::optional<Eigen::Vector2d> ProjectWorldPoint(const Intrinsics& intrinsics, const Pose& pose,
                                                 const Eigen::Vector3d& world,
                                                 double min_depth = 1e-6);

// Normalised undistorted coordinates (xn, yn) of a pixel: inverts the distortion by Gauss–Newton
// (exact to ~1e-10 for the distortions of survey cameras). The ray in camera axes is (xn, yn, 1).
Eigen::Vector2d NormalizedFromPixel(const Intrinsics& intrinsics, const Eigen::Vector2d& pixel);

// Unit ray in world axes through a pixel.
Eigen::Vector3d WorldRayFromPixel(const Intrinsics& intrinsics, const Pose& pose,
                                  const Eigen::Vector2d& pixel);

// Distance between the lines through two rays with unit directions (parallel rays: the distance
// of a's origin to line b). Two rays of one true correspondence meet: 0 up to the noise.
inline double RayDistance(const Eigen::Vector3d& origin_a, const Eigen::Vector3d& direction_a,
                          const Eigen::Vector3d& origin_b, const Eigen::Vector3d& direction_b) {
  const Eigen::Vector3d n = direction_a.cross(direction_b);
  if (n.norm() < 1e-9) return (origin_a - origin_b).cross(direction_b).norm();
  return std::abs((origin_b - origin_a).dot(n.normalized()));
}

inline Eigen::Vector2d PixelFromOpenCv(float x, float y) { return {x + 0.5, y + 0.5}; }
inline Eigen::Vector2f OpenCvFromPixel(const Eigen::Vector2d& p) {
  return {static_cast<float>(p.x() - 0.5), static_cast<float>(p.y() - 0.5)};
}

// Angle in degrees of the rotation a⁻¹·b.
double RotationAngleDeg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b);

}  // namespace citymesh::sfm
