#include "worker/dense/stereo/sweep.h"

#include <algorithm>
#include <cmath>
#include <iostream>
#include <vector>

#include "gtest/gtest.h"
#include "worker/dense/stereo/test_scene.h"

namespace citymesh::dense {
namespace {

using testing::Camera;
using testing::LookAt;
using testing::PinholeDepth;
using testing::PointsSeenByBoth;
using testing::Render;
using testing::TexturedPlane;

// A street seen by a camera moving along it (an MMS front camera): a façade 4 m to the right
// parallel to the motion, the road 1.5 m below, and a wall across the street 16 m ahead.
std::vector<TexturedPlane> Street() {
  std::vector<TexturedPlane> planes(3);
  planes[0].axis_u = Eigen::Vector3d(0, 0, 1);
  planes[0].axis_v = Eigen::Vector3d(0, 1, 0);
  planes[0].origin = Eigen::Vector3d(4, -4, 0);
  planes[1].axis_u = Eigen::Vector3d(1, 0, 0);
  planes[1].axis_v = Eigen::Vector3d(0, 0, 1);
  planes[1].origin = Eigen::Vector3d(-8, 1.5, 0);
  planes[2].axis_u = Eigen::Vector3d(1, 0, 0);
  planes[2].axis_v = Eigen::Vector3d(0, 1, 0);
  planes[2].origin = Eigen::Vector3d(-8, -6, 16);
  for (int i = 0; i < 3; ++i) {
    planes[i].texel_m = 0.01;
    planes[i].texture = sfm::testing::Texture(1600, 1200, 11 + i, {1.5, 4.0, 12.0});
  }
  return planes;
}

struct Scene {
  std::vector<TexturedPlane> planes = Street();
  StereoView ref, src;
  cv::Mat ref_image, src_image;
  std::vector<Eigen::Vector3d> points;
};

Scene MakeForwardScene(const Eigen::Vector3d& src_center) {
  Scene s;
  s.ref.intrinsics = Camera(480, 360, 420, -0.05, 0.001);
  s.ref.pose.center = Eigen::Vector3d(0, 0, 0);
  s.ref.pose.world_from_cam = LookAt(s.ref.pose.center, Eigen::Vector3d(0.2, 0, 10));
  s.src.intrinsics = Camera(480, 360, 420, 0.03);
  s.src.pose.center = src_center;
  s.src.pose.world_from_cam = LookAt(src_center, src_center + Eigen::Vector3d(0, 0.1, 10));
  s.ref_image = Render(s.ref.intrinsics, s.ref.pose, s.planes);
  s.src_image = Render(s.src.intrinsics, s.src.pose, s.planes);
  // Sparse points: a coarse grid on every plane, kept where both views see it.
  s.points = PointsSeenByBoth(s.planes, s.ref.intrinsics, s.ref.pose, s.src.intrinsics,
                              s.src.pose, 0.5, 0.5);
  return s;
}

struct Score {
  double valid_fraction = 0, median_rel = 1, p90_rel = 1, within_2_sigma = 0;
  // Of the façade pixels (x > 3.9 m) whose point the source sees.
  double facade_valid_fraction = 0;
};

Score ScoreDepth(const Scene& s, const PinholeGrid& grid, const PairDepth& d) {
  std::vector<double> rel;
  int covered = 0, truth_pixels = 0, facade = 0, facade_valid = 0;
  for (int i = 0; i < grid.height; ++i) {
    for (int j = 0; j < grid.width; ++j) {
      const double truth =
          PinholeDepth(s.planes, s.ref.pose, grid.fx, grid.fy, grid.cx, grid.cy, i, j);
      if (truth <= 0) continue;
      ++truth_pixels;
      const Eigen::Vector3d x =
          s.ref.pose.center +
          s.ref.pose.world_from_cam * (truth * Eigen::Vector3d((j + 0.5 - grid.cx) / grid.fx,
                                                               (i + 0.5 - grid.cy) / grid.fy, 1.0));
      const auto in_src = sfm::ProjectWorldPoint(s.src.intrinsics, s.src.pose, x);
      const bool on_facade = x.x() > 3.9 && in_src && in_src->x() > 0 && in_src->y() > 0 &&
                             in_src->x() < s.src.intrinsics.width &&
                             in_src->y() < s.src.intrinsics.height;
      facade += on_facade;
      const float z = d.depth.at<float>(i, j);
      if (z <= 0) continue;
      EXPECT_GT(d.sigma.at<float>(i, j), 0);
      facade_valid += on_facade;  // (valid façade pixels outside the source: not counted)
      rel.push_back(std::abs(z - truth) / truth);
      covered += std::abs(z - truth) <= 2 * d.sigma.at<float>(i, j);
    }
  }
  Score score;
  if (rel.empty()) return score;
  score.valid_fraction = double(rel.size()) / truth_pixels;
  score.facade_valid_fraction = facade > 0 ? double(facade_valid) / facade : 0;
  score.within_2_sigma = double(covered) / rel.size();
  std::sort(rel.begin(), rel.end());
  score.median_rel = rel[rel.size() / 2];
  score.p90_rel = rel[rel.size() * 90 / 100];
  return score;
}

// Forward motion of 1.5 m: the epipole lies inside both images, so rectification refuses the
// pair; the sweep must recover the façade and the road.
TEST(Sweep, ForwardMotionDepth) {
  const Scene s = MakeForwardScene(Eigen::Vector3d(0.05, 0.0, 1.5));
  ASSERT_GT(s.points.size(), 100u);
  const PinholeGrid grid = PinholeGridOf(s.ref.intrinsics, 1.0);
  EXPECT_EQ(ComputeRectification(RectifyOptions(), s.ref, s.src, grid, s.points).status().code(),
            absl::StatusCode::kFailedPrecondition);
  absl::StatusOr<PairDepth> d = SweepPair(SweepOptions(), SgmOptions(), s.ref, s.ref_image,
                                          cv::Mat(), s.src, s.src_image, cv::Mat(), grid, s.points);
  ASSERT_TRUE(d.ok()) << d.status();
  const Score score = ScoreDepth(s, grid, *d);
  std::cout << "valid " << score.valid_fraction << " facade_valid " << score.facade_valid_fraction
            << " median_rel " << score.median_rel << " p90_rel " << score.p90_rel
            << " within_2_sigma " << score.within_2_sigma << " labels " << d->num_disparities
            << " seconds " << d->seconds << "\n";
  // Pixels near the epipole (the end wall around the image centre) are dropped by
  // max_sigma_gsd: 0.47 measured; the façade is what the pair is for.
  EXPECT_GT(score.valid_fraction, 0.4);
  EXPECT_GT(score.facade_valid_fraction, 0.7);
  EXPECT_LT(score.median_rel, 0.01);
  EXPECT_LT(score.p90_rel, 0.05);
  EXPECT_GT(score.within_2_sigma, 0.6);
}

// A lateral pair, where rectification works too: the sweep must agree with the truth as well.
TEST(Sweep, LateralPairDepth) {
  const Scene s = MakeForwardScene(Eigen::Vector3d(-0.8, 0.05, 0.1));
  const PinholeGrid grid = PinholeGridOf(s.ref.intrinsics, 1.0);
  absl::StatusOr<PairDepth> d = SweepPair(SweepOptions(), SgmOptions(), s.ref, s.ref_image,
                                          cv::Mat(), s.src, s.src_image, cv::Mat(), grid, s.points);
  ASSERT_TRUE(d.ok()) << d.status();
  const Score score = ScoreDepth(s, grid, *d);
  std::cout << "valid " << score.valid_fraction << " median_rel " << score.median_rel << " p90_rel "
            << score.p90_rel << " within_2_sigma " << score.within_2_sigma << " labels "
            << d->num_disparities << " seconds " << d->seconds << "\n";
  EXPECT_GT(score.valid_fraction, 0.6);
  EXPECT_LT(score.median_rel, 0.01);
  EXPECT_LT(score.p90_rel, 0.05);
}

TEST(Sweep, MaskAndErrors) {
  const Scene s = MakeForwardScene(Eigen::Vector3d(0.05, 0.0, 1.5));
  const PinholeGrid grid = PinholeGridOf(s.ref.intrinsics, 1.0);
  // Right half of the reference masked: no depth there.
  cv::Mat mask(s.ref_image.size(), CV_8U, cv::Scalar(255));
  mask.colRange(mask.cols / 2, mask.cols).setTo(0);
  absl::StatusOr<PairDepth> d = SweepPair(SweepOptions(), SgmOptions(), s.ref, s.ref_image, mask,
                                          s.src, s.src_image, cv::Mat(), grid, s.points);
  ASSERT_TRUE(d.ok()) << d.status();
  int right_valid = 0, left_valid = 0;
  for (int i = 0; i < grid.height; ++i) {
    for (int j = 0; j < grid.width; ++j) {
      (j > grid.width / 2 + 10 ? right_valid : left_valid) += d->depth.at<float>(i, j) > 0;
    }
  }
  EXPECT_EQ(right_valid, 0);
  EXPECT_GT(left_valid, 10000);
  // Too few points, zero baseline, bad options.
  d = SweepPair(SweepOptions(), SgmOptions(), s.ref, s.ref_image, cv::Mat(), s.src, s.src_image,
                cv::Mat(), grid, {s.points[0]});
  EXPECT_EQ(d.status().code(), absl::StatusCode::kFailedPrecondition);
  d = SweepPair(SweepOptions(), SgmOptions(), s.ref, s.ref_image, cv::Mat(), s.ref, s.ref_image,
                cv::Mat(), grid, s.points);
  EXPECT_EQ(d.status().code(), absl::StatusCode::kFailedPrecondition);
  SweepOptions o;
  o.max_labels = 12;
  EXPECT_NE(o.Check().message().find("max_labels"), std::string::npos);
  o = SweepOptions();
  o.max_sweep_bytes = 1e6;
  d = SweepPair(o, SgmOptions(), s.ref, s.ref_image, cv::Mat(), s.src, s.src_image, cv::Mat(), grid,
                s.points);
  EXPECT_EQ(d.status().code(), absl::StatusCode::kResourceExhausted);
}

}  // namespace
}  // namespace citymesh::dense
