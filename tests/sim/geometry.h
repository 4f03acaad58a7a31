// Camera model and small geometry helpers shared by every part of the simulator.
// Frames: "local" is the simulator's engineering frame (x east, y north, z up, metres) whose
// origin sits at Scene::origin in EPSG:2326; all geometry is built and traced in local
// coordinates (floats keep sub-millimetre there) and shifted to block coordinates only when
// written. Camera axes follow OpenCV/COLMAP (x right, y down, z forward), DESIGN.md §4.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>
#include <optional>
#include <string>

namespace citymesh::sim {

using Vec2 = Eigen::Vector2d;
using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

constexpr double kPi = 3.14159265358979323846;
inline double Deg2Rad(double d) { return d * kPi / 180.0; }
inline double Rad2Deg(double r) { return r * 180.0 / kPi; }

// Interior orientation of one sensor: pinhole + Brown–Conrady distortion in OpenCV's order.
struct Intrinsics {
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  double k1 = 0, k2 = 0, k3 = 0, p1 = 0, p2 = 0;

  // Normalised undistorted image-plane coordinates -> distorted normalised coordinates.
  Vec2 Distort(const Vec2& xy) const {
    const double x = xy.x(), y = xy.y();
    const double r2 = x * x + y * y;
    const double radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    return {x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y};
  }
  // Inverse of Distort by Newton iterations; distortion of real lenses is mild enough that a
  // handful of steps converges to 1e-12 everywhere inside the image.
  Vec2 Undistort(const Vec2& xyd) const {
    Vec2 xy = xyd;
    for (int it = 0; it < 8; ++it) {
      const double x = xy.x(), y = xy.y();
      const double r2 = x * x + y * y;
      const double radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
      const double dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);  // d radial / d r2
      const Vec2 f = Distort(xy) - xyd;
      Eigen::Matrix2d j;
      j(0, 0) = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x;
      j(0, 1) = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
      j(1, 0) = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
      j(1, 1) = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x;
      const double det = j(0, 0) * j(1, 1) - j(0, 1) * j(1, 0);
      const Vec2 step((j(1, 1) * f.x() - j(0, 1) * f.y()) / det,
                      (j(0, 0) * f.y() - j(1, 0) * f.x()) / det);
      xy -= step;
      if (step.squaredNorm() < 1e-28) break;
    }
    return xy;
  }
  double MeanFocal() const { return 0.5 * (fx + fy); }
};

// Exterior orientation: camera centre and R_world_from_cam (columns are the camera axes in the
// world frame). Centre may be local or block coordinates depending on context.
struct Pose {
  Vec3 center = Vec3::Zero();
  Mat3 world_from_cam = Mat3::Identity();
};

struct Camera {
  Intrinsics k;
  Pose pose;  // local frame

  // Projects a local-frame point; nullopt when behind the camera. Pixel (0,0) is the top-left
  // corner of the top-left pixel.
  std::optional<Vec2> Project(const Vec3& x_world) const {
    const Vec3 xc = pose.world_from_cam.transpose() * (x_world - pose.center);
    if (xc.z() <= 1e-6) return std::nullopt;
    const Vec2 d = k.Distort({xc.x() / xc.z(), xc.y() / xc.z()});
    return Vec2(k.fx * d.x() + k.cx, k.fy * d.y() + k.cy);
  }
  double Depth(const Vec3& x_world) const {
    return (pose.world_from_cam.transpose() * (x_world - pose.center)).z();
  }
  // Unit ray direction (world) through pixel coordinate (u, v).
  Vec3 RayDirection(double u, double v) const {
    const Vec2 xy = k.Undistort({(u - k.cx) / k.fx, (v - k.cy) / k.fy});
    return (pose.world_from_cam * Vec3(xy.x(), xy.y(), 1.0)).normalized();
  }
  bool InImage(const Vec2& uv, double margin = 0) const {
    return uv.x() >= margin && uv.y() >= margin && uv.x() < k.width - margin &&
           uv.y() < k.height - margin;
  }
};

// Rotation whose camera looks along `forward` with image "down" as close to -up as possible.
// Returns world_from_cam with columns (right, down, forward).
inline Mat3 LookRotation(const Vec3& forward, const Vec3& up_hint = Vec3::UnitZ()) {
  const Vec3 f = forward.normalized();
  Vec3 right = f.cross(up_hint);
  if (right.norm() < 1e-9) right = f.cross(Vec3::UnitY());
  right.normalize();
  const Vec3 down = f.cross(right);
  Mat3 r;
  r.col(0) = right;
  r.col(1) = down;
  r.col(2) = f;
  return r;
}

// Direction from azimuth (degrees clockwise from north, the surveyor's convention) and
// elevation (degrees above the horizon) in the local east-north-up frame.
inline Vec3 DirectionFromAzEl(double az_deg, double el_deg) {
  const double az = Deg2Rad(az_deg), el = Deg2Rad(el_deg);
  return {std::sin(az) * std::cos(el), std::cos(az) * std::cos(el), std::sin(el)};
}

// Rotation about the z axis (yaw, counter-clockwise seen from above) — vehicles and people.
inline Mat3 RotZ(double rad) { return Eigen::AngleAxisd(rad, Vec3::UnitZ()).toRotationMatrix(); }

// Small-angle rotation from a rotation vector (radians) — attitude errors.
inline Mat3 RotVec(const Vec3& w) {
  const double a = w.norm();
  if (a < 1e-15) return Mat3::Identity();
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

// Axis-aligned box in local coordinates.
struct Box3 {
  Vec3 min = Vec3::Zero(), max = Vec3::Zero();
  bool Contains(const Vec3& p, double pad = 0) const {
    return (p.array() >= min.array() - pad).all() && (p.array() <= max.array() + pad).all();
  }
};

}  // namespace citymesh::sim
