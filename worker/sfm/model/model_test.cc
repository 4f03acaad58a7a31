#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <random>

#include "worker/sfm/model/camera.h"
#include "worker/sfm/model/features_io.h"
#include "worker/sfm/model/matches_io.h"

namespace citymesh::sfm {
namespace {

namespace fs = std::filesystem;

Intrinsics DistortedCamera() {
  api::Sensor s;
  s.width = 640, s.height = 480;
  s.fx = 800, s.fy = 805, s.cx = 321.5, s.cy = 238.25;
  s.k1 = -0.12, s.k2 = 0.03, s.k3 = -0.004, s.p1 = 0.0008, s.p2 = -0.0005;
  return Intrinsics::FromSensor(s);
}

TEST(Camera, ProjectsThePrincipalRayToThePrincipalPoint) {
  Intrinsics in = DistortedCamera();
  Pose pose;
  pose.center = {10, 20, 30};
  pose.world_from_cam = Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).matrix();
  const Eigen::Vector3d ahead = pose.center + 7.0 * pose.ViewDirection();
  auto uv = ProjectWorldPoint(in, pose, ahead);
  ASSERT_TRUE(uv.has_value());
  EXPECT_NEAR(uv->x(), 321.5, 1e-9);
  EXPECT_NEAR(uv->y(), 238.25, 1e-9);
  EXPECT_FALSE(ProjectWorldPoint(in, pose, pose.center - pose.ViewDirection()).has_value());
}

TEST(Camera, MatchesTheHandWrittenBrownConradyFormula) {
  Intrinsics in = DistortedCamera();
  const double xn = 0.21, yn = -0.17, r2 = xn * xn + yn * yn;
  const double radial = 1 - 0.12 * r2 + 0.03 * r2 * r2 - 0.004 * r2 * r2 * r2;
  const double xd = xn * radial + 2 * 0.0008 * xn * yn + -0.0005 * (r2 + 2 * xn * xn);
  const double yd = yn * radial + 0.0008 * (r2 + 2 * yn * yn) + 2 * -0.0005 * xn * yn;
  Pose pose;  // identity: camera axes = world axes
  auto uv = ProjectWorldPoint(in, pose, Eigen::Vector3d(xn * 4, yn * 4, 4));
  ASSERT_TRUE(uv.has_value());
  EXPECT_NEAR(uv->x(), 800 * xd + 321.5, 1e-9);
  EXPECT_NEAR(uv->y(), 805 * yd + 238.25, 1e-9);
}

TEST(Camera, UndistortionInvertsProjectionOverTheWholeImage) {
  Intrinsics in = DistortedCamera();
  Pose pose;
  pose.center = {1, 2, 3};
  pose.world_from_cam = Eigen::AngleAxisd(-1.1, Eigen::Vector3d(0.2, 1, 0.1).normalized()).matrix();
  for (double u = 0; u <= 640; u += 80) {
    for (double v = 0; v <= 480; v += 60) {
      const Eigen::Vector3d ray = WorldRayFromPixel(in, pose, {u, v});
      auto back = ProjectWorldPoint(in, pose, pose.center + 12.0 * ray);
      ASSERT_TRUE(back.has_value());
      EXPECT_NEAR(back->x(), u, 1e-6) << u << "," << v;
      EXPECT_NEAR(back->y(), v, 1e-6) << u << "," << v;
    }
  }
}

TEST(Camera, PointsFarOutsideTheFieldOfViewDoNotFoldBackIntoTheImage) {
  Intrinsics in = DistortedCamera();  // k1 = -0.12: the radial curve turns over near r = 1.7
  Pose pose;
  EXPECT_TRUE(ProjectWorldPoint(in, pose, Eigen::Vector3d(0.4, 0.3, 1)).has_value());
  EXPECT_FALSE(ProjectWorldPoint(in, pose, Eigen::Vector3d(3, 2, 1)).has_value());
}

TEST(Camera, OpenCvPixelCentresAreHalfAPixelOff) {
  EXPECT_EQ(PixelFromOpenCv(0, 0), Eigen::Vector2d(0.5, 0.5));
  EXPECT_EQ(OpenCvFromPixel({10.5, 3.5}), Eigen::Vector2f(10, 3));
  EXPECT_NEAR(RotationAngleDeg(Eigen::Matrix3d::Identity(),
                               Eigen::AngleAxisd(0.01, Eigen::Vector3d::UnitZ()).matrix()),
              0.01 * 180 / M_PI, 1e-9);
}

class TempDir : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ =
        fs::temp_directory_path() /
        ("citymesh_sfm_model_" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) +
         "_" + ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

using FeaturesIo = TempDir;
using MatchesIo = TempDir;

TEST_F(FeaturesIo, RoundTripsAndRejectsDamagedFiles) {
  ImageFeatures f;
  f.width = 640, f.height = 480;
  std::mt19937 rng(3);
  for (int i = 0; i < 50; ++i) {
    f.keypoints.push_back(
        {float(rng() % 640) + 0.25f, float(rng() % 480) + 0.5f, 1.5f + i, 0.1f * i});
    for (int d = 0; d < ImageFeatures::kDescriptorDim; ++d) f.descriptors.push_back(rng() & 255);
  }
  const fs::path path = dir_ / "a.sift";
  ASSERT_TRUE(WriteFeatures(path, f).ok());
  auto back = ReadFeatures(path);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->width, 640);
  ASSERT_EQ(back->size(), 50u);
  EXPECT_EQ(back->keypoints[7].x, f.keypoints[7].x);
  EXPECT_EQ(back->keypoints[7].scale, f.keypoints[7].scale);
  EXPECT_EQ(back->descriptors, f.descriptors);
  EXPECT_EQ(back->xy(3), Eigen::Vector2d(f.keypoints[3].x, f.keypoints[3].y));

  fs::resize_file(path, fs::file_size(path) - 1);
  auto truncated = ReadFeatures(path);
  EXPECT_EQ(truncated.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(truncated.status().message().find("a.sift"), std::string::npos);
  std::ofstream(dir_ / "b.sift") << "CMMATCH1 not features";
  EXPECT_EQ(ReadFeatures(dir_ / "b.sift").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(FeaturesArtifactName("images/uav/0001_uav-nadir.jpg"),
            "features/images/uav/0001_uav-nadir.jpg.sift");
}

TEST_F(MatchesIo, RoundTripsAndRejectsDamagedFiles) {
  std::vector<PairMatches> pairs = {
      {.image_a = 0,
       .image_b = 3,
       .kind = PairKind::kAerial,
       .putative = 40,
       .matches = {{1, 2}, {5, 9}, {7, 7}}},
      {.image_a = 4, .image_b = 2, .kind = PairKind::kCross, .putative = 0, .matches = {}},
  };
  const fs::path path = dir_ / "matches.bin";
  ASSERT_TRUE(WriteMatches(path, pairs).ok());
  auto back = ReadMatches(path);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(*back, pairs);
  fs::resize_file(path, fs::file_size(path) - 3);
  EXPECT_EQ(ReadMatches(path).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(PairKindName(PairKind::kTerrestrial), "terrestrial");
}

}  // namespace
}  // namespace citymesh::sfm
