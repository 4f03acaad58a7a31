#include "worker/dense/stereo/depth_map.h"

#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>

#include "gtest/gtest.h"

namespace citymesh::dense {
namespace {
namespace fs = std::filesystem;

fs::path TempDir(const std::string& name) {
  const fs::path dir =
      fs::temp_directory_path() / ("citymesh_dense_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

DepthMap Sample() {
  DepthMap m;
  m.image = "images/uav/0001.jpg";
  m.platform = api::Platform::kBackpack;
  m.width = 7;
  m.height = 5;
  m.fx = 500.5;
  m.fy = 501.25;
  m.cx = 3.5;
  m.cy = 2.5;
  m.world_from_cam << 0, 1, 0, 1, 0, 0, 0, 0, -1;
  m.center = Eigen::Vector3d(1.5, -2.25, 30.125);
  m.neighbors = {"images/uav/0002.jpg", "images/mms/0001.jpg"};
  m.valid_fraction = 0.75;
  m.gsd_m = 0.031;
  m.depth = cv::Mat(5, 7, CV_32F);
  m.sigma = cv::Mat(5, 7, CV_32F);
  m.color = cv::Mat(5, 7, CV_8UC3);
  for (int r = 0; r < 5; ++r) {
    for (int c = 0; c < 7; ++c) {
      m.depth.at<float>(r, c) = (r == 0 && c == 0) ? 0.f : 10.f + r + c * 0.125f;
      m.sigma.at<float>(r, c) = 0.01f * (r + 1);
      m.color.at<cv::Vec3b>(r, c) = cv::Vec3b(r * 10, c * 20, 200);
    }
  }
  return m;
}

TEST(DepthMap, RoundTrip) {
  const fs::path dir = TempDir("roundtrip");
  const DepthMap m = Sample();
  ASSERT_TRUE(WriteDepthMap(dir, m).ok());
  for (const char* suffix : {".depth.bin", ".sigma.bin", ".color.png", ".json"}) {
    EXPECT_TRUE(fs::exists(dir / "depth" / "images" / "uav" / (std::string("0001.jpg") + suffix)))
        << suffix;
  }
  absl::StatusOr<DepthMap> r = ReadDepthMap(dir, m.image);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->image, m.image);
  EXPECT_EQ(r->platform, m.platform);
  EXPECT_EQ(r->width, 7);
  EXPECT_EQ(r->height, 5);
  EXPECT_EQ(r->fy, m.fy);
  EXPECT_EQ(r->world_from_cam, m.world_from_cam);
  EXPECT_EQ(r->center, m.center);
  EXPECT_EQ(r->neighbors, m.neighbors);
  EXPECT_EQ(r->gsd_m, m.gsd_m);
  EXPECT_EQ(cv::norm(r->depth, m.depth, cv::NORM_INF), 0);
  EXPECT_EQ(cv::norm(r->sigma, m.sigma, cv::NORM_INF), 0);
  EXPECT_EQ(cv::norm(r->color, m.color, cv::NORM_INF), 0);
  // The JSON names the fields the fuse stage reads.
  std::ifstream in(DepthMapPath(dir, m.image, ".json"));
  const nlohmann::json j = nlohmann::json::parse(in);
  EXPECT_EQ(j["format"], "citymesh-depth/1");
  EXPECT_EQ(j["platform"], "backpack");
  EXPECT_EQ(j["world_from_cam"][0][1], 1.0);
  fs::remove_all(dir);
}

// Byte layout of COLMAP's format: "W&H&C&" then planar float32 little-endian.
TEST(DepthMap, ColmapLayout) {
  const fs::path dir = TempDir("layout");
  cv::Mat two(2, 3, CV_32FC2);
  for (int r = 0; r < 2; ++r) {
    for (int c = 0; c < 3; ++c) two.at<cv::Vec2f>(r, c) = cv::Vec2f(r * 3 + c, 100 + r * 3 + c);
  }
  ASSERT_TRUE(WriteColmapFloatMap(dir / "m.bin", two).ok());
  std::ifstream in(dir / "m.bin", std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_EQ(bytes.substr(0, 6), "3&2&2&");
  ASSERT_EQ(bytes.size(), 6 + 12 * sizeof(float));
  float values[12];
  std::memcpy(values, bytes.data() + 6, sizeof(values));
  for (int k = 0; k < 6; ++k) {
    EXPECT_EQ(values[k], float(k));            // channel 0, row-major
    EXPECT_EQ(values[6 + k], float(100 + k));  // then channel 1
  }
  absl::StatusOr<cv::Mat> back = ReadColmapFloatMap(dir / "m.bin");
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(cv::norm(*back, two, cv::NORM_INF), 0);
  // Truncated and malformed files are refused.
  { std::ofstream(dir / "t.bin", std::ios::binary) << "3&2&1&abc"; }
  EXPECT_EQ(ReadColmapFloatMap(dir / "t.bin").status().code(), absl::StatusCode::kInvalidArgument);
  { std::ofstream(dir / "h.bin", std::ios::binary) << "3&x&1&"; }
  EXPECT_EQ(ReadColmapFloatMap(dir / "h.bin").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ReadColmapFloatMap(dir / "none.bin").status().code(), absl::StatusCode::kNotFound);
  fs::remove_all(dir);
}

TEST(DepthMap, WriteRefusesMismatchedRasters) {
  const fs::path dir = TempDir("bad");
  DepthMap m = Sample();
  m.sigma = cv::Mat(4, 7, CV_32F, cv::Scalar(0));
  EXPECT_EQ(WriteDepthMap(dir, m).code(), absl::StatusCode::kInvalidArgument);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace citymesh::dense
