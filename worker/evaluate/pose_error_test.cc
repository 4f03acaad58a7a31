#include "worker/evaluate/pose_error.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>

namespace citymesh::evaluate {
namespace {

std::vector<CameraPose> Truth() {
  std::vector<CameraPose> truth;
  for (int i = 0; i < 6; ++i) {
    CameraPose p;
    p.file = "images/" + std::to_string(i) + ".jpg";
    p.platform = i < 3 ? "aerial" : "mms";
    p.center = Eigen::Vector3d(10.0 * i, 3.0 * (i % 2), i < 3 ? 120.0 : 2.5);
    p.world_from_cam = Eigen::AngleAxisd(0.2 * i, Eigen::Vector3d::UnitZ()).matrix();
    truth.push_back(p);
  }
  return truth;
}

TEST(PoseError, MeasuresCentreAndRotationPerPlatform) {
  std::vector<CameraPose> estimate = Truth();
  estimate[3].center.x() += 0.3;  // mms: errors 0.3, 0.4, 0 → RMSE sqrt(0.25/3)
  estimate[4].center.y() -= 0.4;
  estimate[0].world_from_cam =
      estimate[0].world_from_cam * Eigen::AngleAxisd(M_PI / 180, Eigen::Vector3d::UnitX());
  estimate.pop_back();  // image 5 missing
  auto summary = ComparePoses(estimate, Truth(), {});
  ASSERT_TRUE(summary.ok()) << summary.status();
  const PlatformPoseError& mms = summary->platforms.at("mms");
  EXPECT_EQ(mms.true_images, 3);
  EXPECT_EQ(mms.estimated_images, 2);
  EXPECT_NEAR(mms.center_rmse_m, std::sqrt((0.09 + 0.16) / 2), 1e-12);
  EXPECT_NEAR(mms.center_max_m, 0.4, 1e-12);
  const PlatformPoseError& aerial = summary->platforms.at("aerial");
  EXPECT_NEAR(aerial.rotation_max_deg, 1.0, 1e-9);
  EXPECT_NEAR(aerial.center_rmse_m, 0.0, 1e-12);
  EXPECT_EQ(summary->platforms.at("all").estimated_images, 5);
}

TEST(PoseError, SimilarityAlignmentRemovesTheDatum) {
  const Eigen::Matrix3d rotation =
      Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized()).matrix();
  const double scale = 0.25;
  const Eigen::Vector3d shift(100, -50, 7);
  std::vector<CameraPose> estimate = Truth();
  for (CameraPose& p : estimate) {
    p.center = scale * rotation * p.center + shift;
    p.world_from_cam = rotation * p.world_from_cam;
  }
  auto raw = ComparePoses(estimate, Truth(), {});
  ASSERT_TRUE(raw.ok());
  EXPECT_GT(raw->platforms.at("all").center_rmse_m, 10);
  auto aligned = ComparePoses(estimate, Truth(), {.align_similarity = true});
  ASSERT_TRUE(aligned.ok());
  EXPECT_NEAR(aligned->similarity_scale, 1 / scale, 1e-9);
  EXPECT_LT(aligned->platforms.at("all").center_rmse_m, 1e-9);
  EXPECT_LT(aligned->platforms.at("all").rotation_rmse_deg, 1e-6);
}

TEST(PoseError, RejectsUnmatchedBlocks) {
  std::vector<CameraPose> estimate = Truth();
  for (CameraPose& p : estimate) p.file += ".other";
  EXPECT_EQ(ComparePoses(estimate, Truth(), {}).status().code(),
            absl::StatusCode::kInvalidArgument);
  std::vector<CameraPose> two = Truth();
  two.resize(2);
  EXPECT_EQ(ComparePoses(two, Truth(), {.align_similarity = true}).status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace citymesh::evaluate
