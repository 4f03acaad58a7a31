#include "worker/sfm/reconstruct/aerial_surface.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>

#include "worker/core/progress.h"
#include "worker/dense/cloud/ply.h"
#include "worker/dense/stereo/test_scene.h"

namespace citymesh::sfm {
namespace {

namespace fs = std::filesystem;
using dense::testing::Camera;
using dense::testing::Render;
using dense::testing::Wall;

// Two "aerial" cameras 3 m apart looking at the textured wall 10 m away (a roof seen from above,
// turned on its side), and a third at the first one's station (no baseline to it).
class AerialSurfaceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("citymesh-aerial-surface-" +
            std::to_string(::testing::UnitTest::GetInstance()->random_seed()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
    const Intrinsics k = Camera(320, 240, 300);
    api::Sensor sensor;
    sensor.id = "nadir";
    sensor.platform = api::Platform::kAerial;
    sensor.width = k.width;
    sensor.height = k.height;
    block_.sensors.push_back(sensor);
    rec_.sensors.push_back({.sensor = sensor, .intrinsics = k, .calibration = k});
    const Eigen::Vector3d centres[] = {{0, 0, 0}, {3, 0, 0}, {0.05, 0, 0}};
    for (int i = 0; i < 3; ++i) {
      Pose pose;
      pose.center = centres[i];
      api::Image image;
      image.file = "image" + std::to_string(i) + ".png";
      image.sensor = sensor.id;
      block_.images.push_back(image);
      cv::imwrite((dir_ / image.file).string(), Render(k, pose, wall_));
      ReconImage r;
      r.block_image = i;
      r.file = image.file;
      r.sensor = 0;
      r.pose = pose;
      rec_.images.push_back(r);
    }
    // Tie points on the wall that all three see.
    for (double u = 1; u < 16; u += 1.0) {
      for (double v = 1; v < 12; v += 1.0) {
        const Eigen::Vector3d x = wall_[0].origin + u * wall_[0].axis_u + v * wall_[0].axis_v;
        Point3D p;
        p.xyz = x;
        for (int i = 0; i < 3; ++i) {
          const auto px = ProjectWorldPoint(k, rec_.images[i].pose, x);
          if (!px || px->x() < 0 || px->y() < 0 || px->x() > k.width || px->y() > k.height) {
            p.track.clear();
            break;
          }
          p.track.push_back({.image = i, .feature = 0, .uv_px = *px});
        }
        if (p.track.size() == 3) points_.push_back(p);
      }
    }
  }
  void TearDown() override { fs::remove_all(dir_); }

  // Distance of a point to the wall's plane.
  double OffWall(const Eigen::Vector3d& x) const {
    return std::abs((x - wall_[0].origin).dot(wall_[0].Normal()));
  }

  fs::path dir_;
  std::vector<dense::testing::TexturedPlane> wall_ = Wall();
  api::Block block_;
  Reconstruction rec_;
  std::vector<Point3D> points_;
  std::vector<bool> all_ = std::vector<bool>(3, true);
};

TEST_F(AerialSurfaceTest, PointsLieOnTheSurface) {
  ASSERT_GT(points_.size(), 50u);
  AerialSurfaceOptions options;
  options.min_baseline_m = 1.0;
  options.max_neighbors = 1;
  AerialSurfaceSummary summary;
  RecordingProgress progress;
  const std::vector<Eigen::Vector3d> surface =
      DenseAerialSurface(options, block_, dir_, rec_, all_, points_, summary, progress);
  // Images 0 and 2 pair with image 1 (3 m away), image 1 with one of them; never 0 with 2.
  EXPECT_EQ(summary.pairs, 3);
  EXPECT_EQ(summary.images, 3);
  EXPECT_EQ(summary.skipped, 0);
  EXPECT_EQ(summary.points, surface.size());
  // Half-resolution grid, every 2nd pixel: 80 × 60 per pair at most.
  EXPECT_GT(surface.size(), 3 * 80 * 60 / 2);
  std::vector<double> off;
  for (const auto& x : surface) off.push_back(OffWall(x));
  std::sort(off.begin(), off.end());
  EXPECT_LT(off[off.size() / 2], 0.05);       // 1 GSD at 10 m is 3.3 cm
  EXPECT_LT(off[off.size() * 9 / 10], 0.25);  // SGM's outliers are few
}

TEST_F(AerialSurfaceTest, TheFileKeepsOnePointPerCellWithItsCameraDirection) {
  AerialSurfaceOptions options;
  options.min_baseline_m = 1.0;
  options.max_neighbors = 1;
  AerialSurfaceSummary summary;
  RecordingProgress progress;
  std::vector<Eigen::Vector3d> toward;
  const std::vector<Eigen::Vector3d> surface =
      DenseAerialSurface(options, block_, dir_, rec_, all_, points_, summary, progress, &toward);
  ASSERT_EQ(toward.size(), surface.size());
  ASSERT_GT(surface.size(), 1000u);
  for (size_t i = 0; i < surface.size(); i += 97) {
    EXPECT_NEAR(toward[i].norm(), 1.0, 1e-9);
    EXPECT_LT(toward[i].z(), -0.5) << "the cameras look along +z at the wall";
  }
  const fs::path file = dir_ / "aerial_surface.ply";
  ASSERT_TRUE(WriteAerialSurface(file, surface, toward, 0.25).ok());
  absl::StatusOr<dense::PlyTable> ply = dense::ReadPly(file);
  ASSERT_TRUE(ply.ok()) << ply.status();
  // Thinned (the wall seen is about 4 m × 3 m: ~200 cells of 0.25 m), still on the wall.
  EXPECT_LT(ply->num_vertices, surface.size() / 4);
  EXPECT_GT(ply->num_vertices, 50u);
  std::vector<double> off;
  for (size_t i = 0; i < ply->num_vertices; ++i) {
    off.push_back(OffWall({ply->vertex.at("x")[i], ply->vertex.at("y")[i], ply->vertex.at("z")[i]}));
    EXPECT_NEAR(Eigen::Vector3d(ply->vertex.at("nx")[i], ply->vertex.at("ny")[i],
                                ply->vertex.at("nz")[i]).norm(), 1.0, 1e-5);
  }
  std::sort(off.begin(), off.end());
  EXPECT_LT(off[off.size() / 2], 0.05);
  EXPECT_FALSE(WriteAerialSurface(file, surface, {}, 0.25).ok()) << "one direction per point";
}

TEST_F(AerialSurfaceTest, NoPairWithoutABaseline) {
  AerialSurfaceOptions options;
  options.min_baseline_m = 5.0;  // more than any two stations here
  AerialSurfaceSummary summary;
  RecordingProgress progress;
  EXPECT_TRUE(
      DenseAerialSurface(options, block_, dir_, rec_, all_, points_, summary, progress).empty());
  EXPECT_EQ(summary.pairs, 0);
  options.min_baseline_m = 1.0;
  options.max_neighbors = 0;  // off
  EXPECT_TRUE(
      DenseAerialSurface(options, block_, dir_, rec_, all_, points_, summary, progress).empty());
}

TEST_F(AerialSurfaceTest, UnreadableImagesAreSkippedNotFatal) {
  fs::remove(dir_ / "image1.png");
  AerialSurfaceOptions options;
  options.min_baseline_m = 1.0;
  options.max_neighbors = 1;
  AerialSurfaceSummary summary;
  RecordingProgress progress;
  EXPECT_TRUE(
      DenseAerialSurface(options, block_, dir_, rec_, all_, points_, summary, progress).empty());
  EXPECT_EQ(summary.pairs, 0);
  EXPECT_EQ(summary.skipped, 3);
}

TEST(AerialSurfaceOptions, NamesTheBadField) {
  EXPECT_TRUE(AerialSurfaceOptions().Check().ok());
  AerialSurfaceOptions options;
  options.grid_scale = 2;
  EXPECT_NE(options.Check().message().find("grid_scale"), std::string::npos);
}

}  // namespace
}  // namespace citymesh::sfm
