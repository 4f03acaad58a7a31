// Test helper for the dense tests: textured planes rendered into cameras of the block model
// (distortion included), with the exact depth of every pixel, so depth maps can be scored.
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <limits>
#include <optional>
#include <vector>

#include "opencv2/core.hpp"
#include "worker/sfm/features/test_texture.h"
#include "worker/sfm/model/camera.h"

namespace citymesh::dense::testing {

struct TexturedPlane {
  Eigen::Vector3d origin;          // world position of texel (0, 0)
  Eigen::Vector3d axis_u, axis_v;  // orthonormal, along the texture's columns and rows
  double texel_m = 0.01;
  cv::Mat texture;  // 8-bit grey
  Eigen::Vector3d Normal() const { return axis_u.cross(axis_v); }
};

// World point where `ray` from `center` first meets a plane (inside its texture), with the
// texture value; false when it meets none.
inline bool Intersect(const std::vector<TexturedPlane>& planes, const Eigen::Vector3d& center,
                      const Eigen::Vector3d& ray, Eigen::Vector3d* point, double* value) {
  double best = std::numeric_limits<double>::infinity();
  for (const TexturedPlane& p : planes) {
    const Eigen::Vector3d n = p.Normal();
    const double den = ray.dot(n);
    if (std::abs(den) < 1e-12) continue;
    const double t = (p.origin - center).dot(n) / den;
    if (t <= 0 || t >= best) continue;
    const Eigen::Vector3d x = center + t * ray;
    const double s = (x - p.origin).dot(p.axis_u) / p.texel_m;
    const double r = (x - p.origin).dot(p.axis_v) / p.texel_m;
    if (s < 0 || r < 0 || s > p.texture.cols - 2 || r > p.texture.rows - 2) continue;
    const int s0 = static_cast<int>(s), r0 = static_cast<int>(r);
    const double a = s - s0, b = r - r0;
    const auto at = [&](int rr, int ss) { return double(p.texture.at<uint8_t>(rr, ss)); };
    *value = (1 - b) * ((1 - a) * at(r0, s0) + a * at(r0, s0 + 1)) +
             b * ((1 - a) * at(r0 + 1, s0) + a * at(r0 + 1, s0 + 1));
    *point = x;
    best = t;
  }
  return std::isfinite(best);
}

// 8-bit grey image of the camera, 2×2 supersampled; `depth` (optional) gets the camera-z depth
// of each pixel centre (0 where no plane).
inline cv::Mat Render(const sfm::Intrinsics& k, const sfm::Pose& pose,
                      const std::vector<TexturedPlane>& planes, cv::Mat* depth = nullptr) {
  cv::Mat image(k.height, k.width, CV_8U, cv::Scalar(0));
  if (depth) *depth = cv::Mat(k.height, k.width, CV_32F, cv::Scalar(0));
  for (int i = 0; i < k.height; ++i) {
    for (int j = 0; j < k.width; ++j) {
      double sum = 0;
      for (int s = 0; s < 4; ++s) {
        const Eigen::Vector2d px(j + 0.25 + 0.5 * (s % 2), i + 0.25 + 0.5 * (s / 2));
        Eigen::Vector3d x;
        double v = 0;
        if (Intersect(planes, pose.center, sfm::WorldRayFromPixel(k, pose, px), &x, &v)) sum += v;
      }
      image.at<uint8_t>(i, j) = cv::saturate_cast<uint8_t>(sum / 4);
      if (depth) {
        Eigen::Vector3d x;
        double v;
        if (Intersect(planes, pose.center,
                      sfm::WorldRayFromPixel(k, pose, Eigen::Vector2d(j + 0.5, i + 0.5)), &x, &v)) {
          depth->at<float>(i, j) = static_cast<float>(pose.CamFromWorld(x).z());
        }
      }
    }
  }
  return image;
}

// Depth along z of an undistorted pinhole grid pixel centre (0 where no plane).
inline double PinholeDepth(const std::vector<TexturedPlane>& planes, const sfm::Pose& pose,
                           double fx, double fy, double cx, double cy, int i, int j) {
  const Eigen::Vector3d ray =
      pose.world_from_cam * Eigen::Vector3d((j + 0.5 - cx) / fx, (i + 0.5 - cy) / fy, 1.0);
  Eigen::Vector3d x;
  double v;
  if (!Intersect(planes, pose.center, ray.normalized(), &x, &v)) return 0;
  return pose.CamFromWorld(x).z();
}

// A 16 × 12 m wall 10 m in front of the origin, tilted 11° about the vertical axis.
inline std::vector<TexturedPlane> Wall(int seed = 7) {
  TexturedPlane p;
  p.axis_u = Eigen::Vector3d(1, 0, 0.2).normalized();
  p.axis_v = Eigen::Vector3d(0, 1, 0);
  p.texel_m = 0.01;
  p.origin = Eigen::Vector3d(0, 0, 10) - 8.0 * p.axis_u - 6.0 * p.axis_v;
  p.texture = sfm::testing::Texture(1600, 1200, seed, {1.5, 4.0, 12.0});
  return {p};
}

inline sfm::Intrinsics Camera(int w, int h, double f, double k1 = 0, double p1 = 0) {
  sfm::Intrinsics k;
  k.width = w;
  k.height = h;
  const double p[9] = {f, f, w / 2.0, h / 2.0, k1, 0, 0, p1, 0};
  std::copy(p, p + 9, k.params);
  return k;
}

// Rotation turning the camera's z axis towards `target` from `center`, y roughly down (+y).
inline Eigen::Matrix3d LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - center).normalized();
  const Eigen::Vector3d x = Eigen::Vector3d(0, 1, 0).cross(z).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d r;
  r << x, y, z;
  return r;
}

// "Sparse points" of a test scene: points on the planes, on a grid of `step` m from `start` m
// along each plane's axes (16 × 12 m), that both cameras see.
inline std::vector<Eigen::Vector3d> PointsSeenByBoth(const std::vector<TexturedPlane>& planes,
                                                     const sfm::Intrinsics& ki,
                                                     const sfm::Pose& pi,
                                                     const sfm::Intrinsics& kj,
                                                     const sfm::Pose& pj, double start,
                                                     double step) {
  const auto inside = [](const std::optional<Eigen::Vector2d>& q, const sfm::Intrinsics& k) {
    return q && q->x() > 0 && q->y() > 0 && q->x() < k.width && q->y() < k.height;
  };
  std::vector<Eigen::Vector3d> points;
  for (const TexturedPlane& p : planes) {
    for (double u = start; u < 16; u += step) {
      for (double v = start; v < 12; v += step) {
        const Eigen::Vector3d x = p.origin + u * p.axis_u + v * p.axis_v;
        if (inside(sfm::ProjectWorldPoint(ki, pi, x), ki) &&
            inside(sfm::ProjectWorldPoint(kj, pj, x), kj)) {
          points.push_back(x);
        }
      }
    }
  }
  return points;
}

}  // namespace citymesh::dense::testing
