#include "worker/sfm/features/features.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "worker/sfm/features/test_texture.h"

namespace citymesh::sfm {
namespace {
namespace fs = std::filesystem;

using testing::Texture;

// An 8-bit image of brightness `background` (0..1) with dark Gaussian blobs (depth 0.8) of σ
// `sigma_px` at `centres` (corner-origin pixel coordinates, as keypoints are).
cv::Mat BlobImage(int width, int height, double background, const std::vector<cv::Point2d>& centres,
                  double sigma_px) {
  cv::Mat image(height, width, CV_32F, cv::Scalar(background));
  for (int row = 0; row < height; ++row) {
    float* p = image.ptr<float>(row);
    for (int col = 0; col < width; ++col) {
      for (const cv::Point2d& c : centres) {
        const double dx = col + 0.5 - c.x, dy = row + 0.5 - c.y;
        if (std::abs(dx) > 6 * sigma_px || std::abs(dy) > 6 * sigma_px) continue;
        p[col] -= 0.8 * std::exp(-(dx * dx + dy * dy) / (2 * sigma_px * sigma_px));
      }
    }
  }
  cv::Mat image8;
  image.convertTo(image8, CV_8U, 255);
  return image8;
}

TEST(FeaturesOptions, CheckNamesTheField) {
  FeaturesOptions options;
  EXPECT_TRUE(options.Check().ok());
  options.max_features = 0;
  EXPECT_NE(options.Check().message().find("max_features"), absl::string_view::npos);
  options = {};
  options.mask_margin_px = -1;
  EXPECT_NE(options.Check().message().find("mask_margin_px"), absl::string_view::npos);
}

TEST(ExtractFeatures, NoKeypointInOrNearMaskedPixels) {
  cv::Mat image = Texture(512, 384, 1);
  cv::Mat mask(image.size(), CV_8U, cv::Scalar(255));
  const cv::Rect hole(150, 100, 200, 150);  // invalid block, like a car body
  mask(hole).setTo(0);
  mask.rowRange(330, 384).setTo(0);  // bottom band
  FeaturesOptions options;
  absl::StatusOr<ImageFeatures> features = ExtractFeatures(options, image, mask);
  ASSERT_TRUE(features.ok()) << features.status();
  ASSERT_GT(features->size(), 200u);
  for (const Keypoint& kp : features->keypoints) {
    // Margin: mask_margin_px + mask_margin_sigma·σ from the nearest invalid pixel.
    const double margin = options.mask_margin_px + options.mask_margin_sigma * kp.scale;
    const double dx = std::max({hole.x - double(kp.x), 0.0, kp.x - double(hole.x + hole.width)});
    const double dy = std::max({hole.y - double(kp.y), 0.0, kp.y - double(hole.y + hole.height)});
    EXPECT_GT(std::hypot(dx, dy), margin - 1.0) << kp.x << " " << kp.y << " σ " << kp.scale;
    EXPECT_LT(kp.y, 330 - margin + 1.0) << kp.x << " " << kp.y;
  }
  // Without the mask the same image has keypoints inside the hole: the filter did the work.
  absl::StatusOr<ImageFeatures> unmasked = ExtractFeatures(options, image, cv::Mat());
  ASSERT_TRUE(unmasked.ok());
  int inside = 0;
  for (const Keypoint& kp : unmasked->keypoints) inside += hole.contains(cv::Point(kp.x, kp.y));
  EXPECT_GT(inside, 20);
}

TEST(ExtractFeatures, RootSiftDescriptorsHaveUnitNorm) {
  absl::StatusOr<ImageFeatures> features = ExtractFeatures({}, Texture(300, 200, 2), cv::Mat());
  ASSERT_TRUE(features.ok());
  ASSERT_GT(features->size(), 10u);
  for (size_t i = 0; i < features->size(); ++i) {
    double l2 = 0;
    for (int k = 0; k < ImageFeatures::kDescriptorDim; ++k) {
      l2 += std::pow(features->descriptor(i)[k] / 512.0, 2);
    }
    EXPECT_NEAR(std::sqrt(l2), 1.0, 0.02);
  }
}

TEST(ExtractFeatures, MaxFeaturesKeepsTheStrongest) {
  FeaturesOptions options;
  options.max_features = 50;
  absl::StatusOr<ImageFeatures> features = ExtractFeatures(options, Texture(400, 300, 3), {});
  ASSERT_TRUE(features.ok());
  EXPECT_EQ(features->size(), 50u);
}

// Dark Gaussian blobs on white at known sub-pixel centres (block convention: pixel (c, r) covers
// [c, c+1) × [r, r+1)), rendered at 2000×1500 and extracted at 500 px: the keypoints must come back
// at full-resolution coordinates, with full-resolution scale.
TEST(ExtractFeatures, DownscaledKeypointsAreAtFullResolution) {
  const int width = 2000, height = 1500;
  const double blob_sigma_px = 12.0;
  std::vector<cv::Point2d> centres;
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 5; ++c)
      centres.push_back({200.0 + c * 400 + 0.37 * r, 200.0 + r * 360 + 0.21 * c});
  }
  const cv::Mat image8 = BlobImage(width, height, 1.0, centres, blob_sigma_px);
  FeaturesOptions options;
  options.max_image_size_px = 500;  // factor 4
  absl::StatusOr<ImageFeatures> features = ExtractFeatures(options, image8, cv::Mat());
  ASSERT_TRUE(features.ok());
  EXPECT_EQ(features->width, width);
  EXPECT_EQ(features->height, height);
  for (const cv::Point2d& c : centres) {
    // The keypoint nearest to the blob centre whose scale fits the blob (σ_blob·√2 for a DoG
    // extremum of a Gaussian, within a factor of 2).
    double best = 1e9;
    for (const Keypoint& kp : features->keypoints) {
      if (kp.scale < blob_sigma_px * 0.7 || kp.scale > blob_sigma_px * 3) continue;
      best = std::min(best, std::hypot(kp.x - c.x, kp.y - c.y));
    }
    EXPECT_LT(best, 1.5) << "blob at " << c.x << " " << c.y;
  }
}

TEST(ExtractFeatures, KeypointsAreUnbiased) {
  // Dark Gaussian blobs (σ 3 px) at sub-pixel positions (corner-origin convention, as the
  // keypoints are), at full resolution: the keypoint on each blob is within a few hundredths
  // of a pixel of its centre, with no common offset (OpenCV's own positions are 0.25 px off).
  const int width = 640, height = 480;
  const double blob_sigma_px = 3.0;
  std::vector<cv::Point2d> centres;
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 5; ++c)
      centres.push_back({60.0 + c * 120 + 0.13 * r + 0.07 * c, 60.0 + r * 110 + 0.29 * c});
  }
  const cv::Mat image8 = BlobImage(width, height, 0.9, centres, blob_sigma_px);
  absl::StatusOr<ImageFeatures> features = ExtractFeatures(FeaturesOptions{}, image8, cv::Mat());
  ASSERT_TRUE(features.ok());
  double sum_dx = 0, sum_dy = 0;
  int found = 0;
  for (const cv::Point2d& c : centres) {
    const Keypoint* best = nullptr;
    for (const Keypoint& kp : features->keypoints) {
      if (best == nullptr || std::hypot(kp.x - c.x, kp.y - c.y) < std::hypot(best->x - c.x, best->y - c.y))
        best = &kp;
    }
    ASSERT_NE(best, nullptr);
    const double dx = best->x - c.x, dy = best->y - c.y;
    if (std::hypot(dx, dy) > 1.0) continue;  // no keypoint on this blob
    EXPECT_LT(std::abs(dx), 0.1) << "blob at " << c.x << " " << c.y;
    EXPECT_LT(std::abs(dy), 0.1) << "blob at " << c.x << " " << c.y;
    sum_dx += dx;
    sum_dy += dy;
    ++found;
  }
  ASSERT_GE(found, 15);
  EXPECT_LT(std::abs(sum_dx / found), 0.03);
  EXPECT_LT(std::abs(sum_dy / found), 0.03);
}

TEST(RunFeatures, WritesEveryImageAndNamesBadOnes) {
  const fs::path dir =
      fs::temp_directory_path() / ("citymesh_features_" + std::to_string(getpid()));
  fs::create_directories(dir / "images");
  fs::create_directories(dir / "masks");
  cv::imwrite((dir / "images/a.png").string(), Texture(320, 240, 4));
  cv::imwrite((dir / "images/b.jpg").string(), Texture(320, 240, 5));
  cv::Mat mask(240, 320, CV_8U, cv::Scalar(255));
  mask.rowRange(200, 240).setTo(0);
  cv::imwrite((dir / "masks/cam.png").string(), mask);

  api::Block block;
  block.name = "t";
  block.crs = "LOCAL";
  api::Sensor sensor;
  sensor.id = "cam";
  sensor.platform = api::Platform::kMms;
  sensor.width = 320;
  sensor.height = 240;
  sensor.fx = sensor.fy = 300;
  sensor.cx = 160;
  sensor.cy = 120;
  sensor.mask = "masks/cam.png";
  block.sensors.push_back(sensor);
  for (const char* file : {"images/a.png", "images/b.jpg"}) {
    api::Image image;
    image.file = file;
    image.sensor = "cam";
    block.images.push_back(image);
  }
  RecordingProgress progress;
  absl::StatusOr<FeaturesSummary> summary = RunFeatures({}, {&block, dir, dir / "out"}, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->images, 2);
  ASSERT_EQ(summary->per_platform.count("mms"), 1u);
  EXPECT_GT(summary->per_platform.at("mms").min, 50);
  EXPECT_EQ(summary->ToJson()["per_platform"]["mms"]["images"], 2);
  for (const char* file : {"images/a.png", "images/b.jpg"}) {
    absl::StatusOr<ImageFeatures> read = ReadFeatures(dir / "out" / FeaturesArtifactName(file));
    ASSERT_TRUE(read.ok()) << read.status();
    EXPECT_EQ(read->width, 320);
    for (const Keypoint& kp : read->keypoints) EXPECT_LT(kp.y, 200);
  }
  EXPECT_FALSE(progress.entries().empty());

  block.images[1].file = "images/missing.jpg";
  summary = RunFeatures({}, {&block, dir, dir / "out2"}, progress);
  ASSERT_FALSE(summary.ok());
  EXPECT_NE(summary.status().message().find("images/missing.jpg"), absl::string_view::npos);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace citymesh::sfm
