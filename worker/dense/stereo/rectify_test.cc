#include "worker/dense/stereo/rectify.h"

#include <algorithm>
#include <cmath>
#include <iostream>
#include <vector>

#include "gtest/gtest.h"
#include "opencv2/imgproc.hpp"
#include "worker/dense/stereo/test_scene.h"

namespace citymesh::dense {
namespace {

using testing::Camera;
using testing::LookAt;
using testing::PinholeDepth;
using testing::Render;
using testing::Wall;

struct Scene {
  std::vector<testing::TexturedPlane> planes = Wall();
  StereoView ref, src;
  cv::Mat ref_image, src_image;
  std::vector<Eigen::Vector3d> points;  // sparse points seen by both
};

Scene MakeScene(const Eigen::Vector3d& src_center) {
  Scene s;
  s.ref.intrinsics = Camera(480, 360, 420, -0.06, 0.001);
  s.ref.pose.center = Eigen::Vector3d(0, 0, 0);
  s.ref.pose.world_from_cam = LookAt(s.ref.pose.center, Eigen::Vector3d(0.3, 0.2, 10));
  s.src.intrinsics = Camera(480, 360, 400, 0.04);
  s.src.pose.center = src_center;
  s.src.pose.world_from_cam = LookAt(src_center, Eigen::Vector3d(0, 0, 10));
  s.ref_image = Render(s.ref.intrinsics, s.ref.pose, s.planes);
  s.src_image = Render(s.src.intrinsics, s.src.pose, s.planes);
  s.points = testing::PointsSeenByBoth({s.planes[0]}, s.ref.intrinsics, s.ref.pose,
                                      s.src.intrinsics, s.src.pose, 1.0, 0.5);
  return s;
}

struct DepthScore {
  double valid_fraction = 0, median_rel = 1, p95_rel = 1, within_2_sigma = 0;
};

DepthScore Score(const Scene& s, const PinholeGrid& grid, const PairDepth& d) {
  std::vector<double> rel;
  int covered = 0, truth_pixels = 0;
  for (int i = 0; i < grid.height; ++i) {
    for (int j = 0; j < grid.width; ++j) {
      const double truth =
          PinholeDepth(s.planes, s.ref.pose, grid.fx, grid.fy, grid.cx, grid.cy, i, j);
      if (truth <= 0) continue;
      ++truth_pixels;
      const float z = d.depth.at<float>(i, j);
      if (z <= 0) continue;
      EXPECT_GT(d.sigma.at<float>(i, j), 0);
      rel.push_back(std::abs(z - truth) / truth);
      covered += std::abs(z - truth) <= 2 * d.sigma.at<float>(i, j);
    }
  }
  DepthScore score;
  if (rel.empty()) return score;
  score.valid_fraction = double(rel.size()) / truth_pixels;
  score.within_2_sigma = double(covered) / rel.size();
  std::sort(rel.begin(), rel.end());
  score.median_rel = rel[rel.size() / 2];
  score.p95_rel = rel[rel.size() * 95 / 100];
  return score;
}

void ExpectGoodDepth(const Eigen::Vector3d& src_center) {
  const Scene s = MakeScene(src_center);
  ASSERT_GT(s.points.size(), 50u);
  const PinholeGrid grid = PinholeGridOf(s.ref.intrinsics, 1.0);
  absl::StatusOr<PairDepth> d = MatchPair(RectifyOptions(), SgmOptions(), s.ref, s.ref_image,
                                          cv::Mat(), s.src, s.src_image, cv::Mat(), grid, s.points);
  ASSERT_TRUE(d.ok()) << d.status();
  const DepthScore score = Score(s, grid, *d);
  std::cout << "valid " << score.valid_fraction << " median_rel " << score.median_rel << " p95_rel "
            << score.p95_rel << " within_2_sigma " << score.within_2_sigma << " disparities "
            << d->num_disparities << " seconds " << d->seconds << "\n";
  // The views overlap on about 80 % of the reference; the depth is 10-11 m, B = 1 m, so one
  // pixel of disparity is ~2.5 % of the depth.
  EXPECT_GT(score.valid_fraction, 0.6);
  EXPECT_LT(score.median_rel, 0.003);
  EXPECT_LT(score.p95_rel, 0.015);
  EXPECT_GT(score.within_2_sigma, 0.8);
}

TEST(Rectify, HorizontalBaselineDepth) { ExpectGoodDepth(Eigen::Vector3d(1.0, 0.05, 0.1)); }

TEST(Rectify, VerticalBaselineDepth) { ExpectGoodDepth(Eigen::Vector3d(0.1, -1.0, -0.05)); }

TEST(Rectify, SourceToTheLeftDepth) { ExpectGoodDepth(Eigen::Vector3d(-1.0, 0.1, 0.0)); }

// A wide-angle pair whose baseline is 45° from the viewing direction (an MMS oblique camera
// moving along the street): the rectified plane's horizon cuts through the reference, so the
// window is cropped; the part kept must still give accurate depth.
TEST(Rectify, ObliqueWideAngleIsCropped) {
  Scene s;
  s.ref.intrinsics = Camera(480, 360, 200, -0.02);  // 100° horizontal field of view
  s.ref.pose.center = Eigen::Vector3d(0, 0, 0);
  s.ref.pose.world_from_cam = LookAt(s.ref.pose.center, Eigen::Vector3d(0, 0, 10));
  s.src.intrinsics = s.ref.intrinsics;
  s.src.pose.center = Eigen::Vector3d(0.7, 0.0, 0.7);
  s.src.pose.world_from_cam = LookAt(s.src.pose.center, Eigen::Vector3d(0.7, 0, 10));
  s.ref_image = Render(s.ref.intrinsics, s.ref.pose, s.planes);
  s.src_image = Render(s.src.intrinsics, s.src.pose, s.planes);
  for (double u = 1; u < 16; u += 0.5) {
    for (double v = 1; v < 12; v += 0.5) {
      const auto& p = s.planes[0];
      s.points.push_back(p.origin + u * p.axis_u + v * p.axis_v);
    }
  }
  const PinholeGrid grid = PinholeGridOf(s.ref.intrinsics, 1.0);
  absl::StatusOr<Rectification> r =
      ComputeRectification(RectifyOptions(), s.ref, s.src, grid, s.points);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_LE(r->size.area(), RectifyOptions().max_area_factor * grid.width * grid.height + 1000);
  absl::StatusOr<PairDepth> d = MatchPair(RectifyOptions(), SgmOptions(), s.ref, s.ref_image,
                                          cv::Mat(), s.src, s.src_image, cv::Mat(), grid, s.points);
  ASSERT_TRUE(d.ok()) << d.status();
  const DepthScore score = Score(s, grid, *d);
  std::cout << "oblique: valid " << score.valid_fraction << " median_rel " << score.median_rel
            << " p95_rel " << score.p95_rel << "\n";
  EXPECT_GT(score.valid_fraction, 0.3);
  EXPECT_LT(score.median_rel, 0.005);
  EXPECT_LT(score.p95_rel, 0.03);
}

// The rectified cameras put every point on one row in both images, at the columns the
// disparity model predicts, and the remap tables point at the distorted projections.
TEST(Rectify, GeometryIsEpipolar) {
  const Scene s = MakeScene(Eigen::Vector3d(0.8, 0.3, 0.2));
  const PinholeGrid grid = PinholeGridOf(s.ref.intrinsics, 1.0);
  absl::StatusOr<Rectification> r =
      ComputeRectification(RectifyOptions(), s.ref, s.src, grid, s.points);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_NEAR(r->baseline_m, Eigen::Vector3d(0.8, 0.3, 0.2).norm(), 1e-12);
  for (size_t k = 0; k < s.points.size(); k += 17) {
    const Eigen::Vector3d& x = s.points[k];
    const Eigen::Vector3d a = r->rect_from_ref * s.ref.pose.CamFromWorld(x);
    const Eigen::Vector3d b = r->rect_from_src * s.src.pose.CamFromWorld(x);
    const double ua = r->f * a.x() / a.z() + r->cx_ref, va = r->f * a.y() / a.z() + r->cy;
    const double ub = r->f * b.x() / b.z() + r->cx_src, vb = r->f * b.y() / b.z() + r->cy;
    EXPECT_NEAR(va, vb, 1e-6);
    EXPECT_NEAR(ua - ub, r->f * r->baseline_m / a.z() - r->min_disparity_px, 1e-6);
    EXPECT_GE(ua - ub, 0);
    EXPECT_LT(ua - ub, r->num_disparities);
    // Remap table at the rectified pixel → the distorted pixel of the reference.
    const int j = static_cast<int>(ua), i = static_cast<int>(va);
    if (i < 0 || j < 0 || i >= r->size.height || j >= r->size.width) continue;
    const auto ref_px = sfm::ProjectWorldPoint(s.ref.intrinsics, s.ref.pose, x);
    ASSERT_TRUE(ref_px.has_value());
    // (j, i) is within one pixel of the point, so the table is too.
    EXPECT_NEAR(r->ref_map_x.at<float>(i, j) + 0.5, ref_px->x(), 1.5);
    EXPECT_NEAR(r->ref_map_y.at<float>(i, j) + 0.5, ref_px->y(), 1.5);
  }
}

TEST(Rectify, MaskedReferencePixelsGetNoDepth) {
  const Scene s = MakeScene(Eigen::Vector3d(1.0, 0.0, 0.0));
  cv::Mat mask(s.ref_image.size(), CV_8U, cv::Scalar(255));
  mask(cv::Rect(100, 80, 120, 90)).setTo(0);
  const PinholeGrid grid = PinholeGridOf(s.ref.intrinsics, 1.0);
  absl::StatusOr<PairDepth> d = MatchPair(RectifyOptions(), SgmOptions(), s.ref, s.ref_image, mask,
                                          s.src, s.src_image, cv::Mat(), grid, s.points);
  ASSERT_TRUE(d.ok()) << d.status();
  cv::Mat ux, uy, grid_mask;
  UndistortMaps(s.ref, grid, &ux, &uy);
  cv::remap(mask, grid_mask, ux, uy, cv::INTER_NEAREST, cv::BORDER_CONSTANT, cv::Scalar(255));
  int masked = 0, valid_elsewhere = 0;
  for (int i = 0; i < grid.height; ++i) {
    for (int j = 0; j < grid.width; ++j) {
      if (grid_mask.at<uint8_t>(i, j) == 0) {
        ++masked;
        EXPECT_EQ(d->depth.at<float>(i, j), 0.f) << i << "," << j;
      } else {
        valid_elsewhere += d->depth.at<float>(i, j) > 0;
      }
    }
  }
  EXPECT_GT(masked, 9000);
  EXPECT_GT(valid_elsewhere, 50000);
}

TEST(Rectify, RefusesForwardMotionAndTooFewPoints) {
  const Scene s = MakeScene(Eigen::Vector3d(1.0, 0.0, 0.0));
  const PinholeGrid grid = PinholeGridOf(s.ref.intrinsics, 1.0);
  StereoView forward = s.src;
  forward.pose.center = Eigen::Vector3d(0.05, 0, 1.0);
  absl::StatusOr<Rectification> r =
      ComputeRectification(RectifyOptions(), s.ref, forward, grid, s.points);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kFailedPrecondition);
  r = ComputeRectification(RectifyOptions(), s.ref, s.src, grid, {s.points[0]});
  EXPECT_EQ(r.status().code(), absl::StatusCode::kFailedPrecondition);
  RectifyOptions o;
  o.max_disparities = 8;
  EXPECT_NE(o.Check().message().find("max_disparities"), std::string::npos);
  o = RectifyOptions();
  o.max_sgm_bytes = 1e7;  // 480 × 360 × ≥ 24 disparities × 3 bytes > 10 MB
  r = ComputeRectification(o, s.ref, s.src, grid, s.points);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kResourceExhausted);
}

TEST(Rectify, ScaleIntrinsicsKeepsCornerConvention) {
  const sfm::Intrinsics k = Camera(641, 480, 500);
  const sfm::Intrinsics h = ScaleIntrinsics(k, 0.5);
  EXPECT_EQ(h.width, 321);
  EXPECT_EQ(h.height, 240);
  EXPECT_NEAR(h.cx(), 320.5 * 321.0 / 641, 1e-12);
  EXPECT_NEAR(h.fy(), 250, 1e-12);
}

// A street-level side view: a textured ground 2.2 m below two cameras 3 m apart along the
// street, a wall 12 m away. The ground's disparity grows by B / h ≈ 1.4 px per row, so SGM's
// smoothness term fights it; the ground pass matches it flat.
TEST(Rectify, GroundPassMatchesTheSlantedGround) {
  testing::TexturedPlane ground;
  ground.axis_u = Eigen::Vector3d(1, 0, 0);
  ground.axis_v = Eigen::Vector3d(0, 0, 1);
  ground.origin = Eigen::Vector3d(-8, 2.2, 0.5);
  ground.texture = sfm::testing::Texture(1600, 1200, 3, {1.5, 4.0, 12.0});
  testing::TexturedPlane wall;
  wall.axis_u = Eigen::Vector3d(1, 0, 0);
  wall.axis_v = Eigen::Vector3d(0, 1, 0);
  wall.origin = Eigen::Vector3d(-8, -6, 12);
  wall.texture = sfm::testing::Texture(1600, 1200, 5, {1.5, 4.0, 12.0});
  const std::vector<testing::TexturedPlane> planes = {ground, wall};
  StereoView ref, src;
  ref.intrinsics = src.intrinsics = Camera(480, 360, 420);
  ref.pose.center = Eigen::Vector3d(0, 0, 0);
  src.pose.center = Eigen::Vector3d(3, 0, 0);
  ref.pose.world_from_cam = LookAt(ref.pose.center, Eigen::Vector3d(0, 1.2, 10));
  src.pose.world_from_cam = LookAt(src.pose.center, Eigen::Vector3d(3, 1.2, 10));
  const cv::Mat ref_image = Render(ref.intrinsics, ref.pose, planes);
  const cv::Mat src_image = Render(src.intrinsics, src.pose, planes);
  // Sparse points on both planes, so the first pass's range covers the ground too: only the
  // smoothness term differs between the passes.
  const std::vector<Eigen::Vector3d> points = testing::PointsSeenByBoth(
      planes, ref.intrinsics, ref.pose, src.intrinsics, src.pose, 0.5, 0.5);
  ASSERT_GT(points.size(), 50u);
  const PinholeGrid grid = PinholeGridOf(ref.intrinsics, 1.0);
  const Eigen::Vector4d plane(0, 1, 0, -2.2);  // y = 2.2 (y is down in this scene)
  struct Result {
    double ground_valid = 0, ground_median_rel = 1, wall_valid = 0, from_ground = 0;
  };
  auto run = [&](std::optional<Eigen::Vector4d> with) {
    absl::StatusOr<PairDepth> d = MatchPair(RectifyOptions(), SgmOptions(), ref, ref_image,
                                            cv::Mat(), src, src_image, cv::Mat(), grid, points,
                                            with);
    EXPECT_TRUE(d.ok()) << d.status();
    Result r;
    if (!d.ok()) return r;
    std::vector<double> rel;
    int ground_pixels = 0, wall_pixels = 0, wall_valid = 0;
    for (int i = 0; i < grid.height; ++i) {
      for (int j = 0; j < grid.width; ++j) {
        const Eigen::Vector3d ray =
            ref.pose.world_from_cam *
            Eigen::Vector3d((j + 0.5 - grid.cx) / grid.fx, (i + 0.5 - grid.cy) / grid.fy, 1);
        Eigen::Vector3d x;
        double value;
        if (!testing::Intersect(planes, ref.pose.center, ray.normalized(), &x, &value)) continue;
        const double truth = ref.pose.CamFromWorld(x).z();
        const float z = d->depth.at<float>(i, j);
        if (std::abs(x.y() - 2.2) < 1e-6) {
          ++ground_pixels;
          if (z > 0) rel.push_back(std::abs(z - truth) / truth);
        } else {
          ++wall_pixels;
          wall_valid += z > 0;
        }
      }
    }
    r.ground_valid = double(rel.size()) / std::max(1, ground_pixels);
    r.wall_valid = double(wall_valid) / std::max(1, wall_pixels);
    r.from_ground = d->ground_fraction;
    if (!rel.empty()) {
      std::sort(rel.begin(), rel.end());
      r.ground_median_rel = rel[rel.size() / 2];
    }
    return r;
  };
  const Result plain = run(std::nullopt), with_ground = run(plane);
  std::cout << "ground valid " << plain.ground_valid << " -> " << with_ground.ground_valid
            << " (median rel " << plain.ground_median_rel << " -> "
            << with_ground.ground_median_rel << "), wall valid " << plain.wall_valid << " -> "
            << with_ground.wall_valid << ", from the ground pass " << with_ground.from_ground
            << "\n";
  EXPECT_EQ(plain.from_ground, 0);
  EXPECT_GT(with_ground.from_ground, 0.05);
  EXPECT_GT(with_ground.ground_valid, plain.ground_valid + 0.3);  // measured 0.06 -> 0.55
  EXPECT_LT(with_ground.ground_median_rel, 0.002);
  EXPECT_GE(with_ground.wall_valid, plain.wall_valid);  // the first pass's pixels are kept
}

}  // namespace
}  // namespace citymesh::dense
