#include "worker/sfm/adjust/colmap_model.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <regex>
#include <sstream>

#include "worker/sfm/adjust/synthetic_scene.h"

namespace citymesh::sfm {
namespace {

std::filesystem::path TempDir(const std::string& name) {
  const char* base = std::getenv("TEST_TMPDIR");
  std::filesystem::path dir = std::filesystem::path(base ? base : "/tmp") /
                              ("citymesh_colmap_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  return dir;
}

Reconstruction SmallModel() {
  testing::AerialOptions options;
  options.stations_x = 2, options.stations_y = 2;
  options.scene.points = 300;
  const testing::Scene scene = testing::MakeAerialScene(options);
  Reconstruction rec = testing::StartReconstruction(scene);
  rec.images[3].registered = false;  // left out of the model
  rec.images[3].reason = "no verified pair";
  for (Point3D& p : rec.points) {
    std::erase_if(p.track, [](const Observation& o) { return o.image == 3; });
  }
  std::erase_if(rec.points, [](const Point3D& p) { return p.track.size() < 2; });
  UpdatePointErrors(rec);
  return rec;
}

TEST(ColmapModelTest, WriteAndReadBack) {
  const Reconstruction rec = SmallModel();
  const auto dir = TempDir("roundtrip");
  ASSERT_TRUE(WriteColmapText(rec, dir).ok());
  const auto model = ReadColmapText(dir);
  ASSERT_TRUE(model.ok()) << model.status();
  ASSERT_EQ(model->cameras.size(), rec.sensors.size());
  EXPECT_EQ(model->cameras[0].model, "FULL_OPENCV");
  ASSERT_EQ(model->cameras[0].params.size(), 12u);
  const double* k = rec.sensors[0].intrinsics.params;
  EXPECT_DOUBLE_EQ(model->cameras[0].params[0], k[0]);
  EXPECT_DOUBLE_EQ(model->cameras[0].params[6], k[7]);  // p1
  EXPECT_DOUBLE_EQ(model->cameras[0].params[8], k[6]);  // k3
  EXPECT_EQ(model->cameras[0].params[9], 0.0);
  EXPECT_EQ(static_cast<int>(model->images.size()), rec.NumRegistered());
  for (const ColmapImage& image : model->images) {
    const ReconImage& original = rec.images[image.id - 1];
    EXPECT_EQ(image.name, original.file);
    EXPECT_EQ(image.camera_id, original.sensor + 1);
    const Pose pose = image.ToPose();
    EXPECT_LT((pose.center - original.pose.center).norm(), 1e-9);
    EXPECT_LT((pose.world_from_cam - original.pose.world_from_cam).norm(), 1e-12);
  }
  ASSERT_EQ(model->points.size(), rec.points.size());
  size_t observations = 0;
  for (const ColmapPoint3D& point : model->points) {
    const Point3D& original = rec.points[point.id - 1];
    EXPECT_LT((point.xyz - original.xyz).norm(), 1e-9);
    ASSERT_EQ(point.track.size(), original.track.size());
    for (const ColmapTrackElement& t : point.track) {
      // The track points at the 2D point that points back at it, with the measured pixel.
      const ColmapImage* image = nullptr;
      for (const ColmapImage& i : model->images) {
        if (i.id == t.image_id) image = &i;
      }
      ASSERT_NE(image, nullptr);
      EXPECT_EQ(image->points2d[t.point2d_idx].point3d_id, point.id);
    }
    observations += point.track.size();
  }
  EXPECT_EQ(observations, rec.NumObservations());
  std::ifstream origin(dir / "origin.json");
  const nlohmann::json j = nlohmann::json::parse(origin);
  EXPECT_EQ(j["origin"][0].get<double>(), rec.origin.x());
  EXPECT_EQ(j["crs"], "EPSG:2326");
  std::filesystem::remove_all(dir);
}

TEST(ColmapModelTest, WithFeaturesEveryKeypointIsListed) {
  const Reconstruction rec = SmallModel();
  std::vector<ImageFeatures> features(rec.images.size());
  std::vector<uint32_t> max_feature(rec.images.size(), 0);
  for (const Point3D& p : rec.points) {
    for (const Observation& o : p.track)
      max_feature[o.image] = std::max(max_feature[o.image], o.feature);
  }
  for (size_t i = 0; i < features.size(); ++i) {
    features[i].keypoints.resize(max_feature[i] + 5);  // untriangulated extras
  }
  for (const Point3D& p : rec.points) {
    for (const Observation& o : p.track) {
      features[o.image].keypoints[o.feature].x = static_cast<float>(o.uv_px.x());
      features[o.image].keypoints[o.feature].y = static_cast<float>(o.uv_px.y());
    }
  }
  const auto dir = TempDir("features");
  ColmapWriteOptions options;
  options.features = &features;
  ASSERT_TRUE(WriteColmapText(rec, dir, options).ok());
  const auto model = ReadColmapText(dir);
  ASSERT_TRUE(model.ok());
  for (const ColmapImage& image : model->images) {
    EXPECT_EQ(image.points2d.size(), features[image.id - 1].size());
    EXPECT_EQ(image.points2d.back().point3d_id, -1);
  }
  for (const ColmapPoint3D& point : model->points) {
    for (const ColmapTrackElement& t : point.track) {
      const Point3D& original = rec.points[point.id - 1];
      bool found = false;
      for (const Observation& o : original.track) {
        found =
            found || (o.image + 1 == t.image_id && static_cast<int>(o.feature) == t.point2d_idx);
      }
      EXPECT_TRUE(found);
    }
  }
  features.pop_back();
  EXPECT_FALSE(WriteColmapText(rec, dir, options).ok());
  std::filesystem::remove_all(dir);
}

TEST(ColmapModelTest, ColmapModelAnalyzerReadsTheModel) {
  const char* colmap = "/usr/bin/colmap";
  if (!std::filesystem::exists(colmap)) {
    if (std::getenv("CITYMESH_REQUIRE_COLMAP")) FAIL() << colmap << " missing";
    GTEST_SKIP() << colmap << " not installed";
  }
  const Reconstruction rec = SmallModel();
  const auto dir = TempDir("analyzer");
  ASSERT_TRUE(WriteColmapText(rec, dir).ok());
  const std::string command =
      std::string(colmap) + " model_analyzer --path " + dir.string() + " 2>&1";
  FILE* pipe = ::popen(command.c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  std::string output;
  char buffer[4096];
  while (size_t n = std::fread(buffer, 1, sizeof buffer, pipe)) output.append(buffer, n);
  ASSERT_EQ(::pclose(pipe), 0) << output;
  std::printf("%s", output.c_str());
  auto count = [&](const std::string& label) -> long {
    std::smatch m;
    if (!std::regex_search(output, m, std::regex(label + ":\\s*([0-9]+)"))) return -1;
    return std::stol(m[1]);
  };
  EXPECT_EQ(count("Cameras"), static_cast<long>(rec.sensors.size()));
  EXPECT_EQ(count("Registered images"), rec.NumRegistered());
  EXPECT_EQ(count("Points"), static_cast<long>(rec.points.size()));
  EXPECT_EQ(count("Observations"), static_cast<long>(rec.NumObservations()));
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace citymesh::sfm
