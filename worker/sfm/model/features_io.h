// Features of one image (stage features → stages match and sfm) and their file,
// artifacts/features/<image file>.sift, e.g. features/images/uav/0001_uav-nadir.jpg.sift.
//
// File layout, little-endian: "CMSIFT01", uint32 width, height, count, descriptor_dim;
// count × float32 {x, y, scale, orientation_rad}; count × descriptor_dim uint8.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace citymesh::sfm {

struct Keypoint {
  // Block pixel convention (camera.h): (0, 0) is the top-left corner of the image.
  float x = 0, y = 0;
  float scale = 1;        // SIFT scale in pixels of the full-resolution image
  float orientation = 0;  // radians
};

struct ImageFeatures {
  static constexpr int kDescriptorDim = 128;
  int width = 0, height = 0;  // of the full-resolution image the keypoints refer to
  std::vector<Keypoint> keypoints;
  // RootSIFT (L1-normalise, square root), times 512, rounded and clamped to 0..255, row-major
  // keypoints.size() × kDescriptorDim. Compare with the L2 distance. Keypoints added by guided
  // cross-platform matching may carry an all-zero descriptor.
  std::vector<uint8_t> descriptors;

  size_t size() const { return keypoints.size(); }
  const uint8_t* descriptor(size_t i) const { return descriptors.data() + i * kDescriptorDim; }
  Eigen::Vector2d xy(size_t i) const { return {keypoints[i].x, keypoints[i].y}; }
};

// Artifact name of an image's features: "features/" + image file + ".sift".
std::string FeaturesArtifactName(const std::string& image_file);

absl::Status WriteFeatures(const std::filesystem::path& path, const ImageFeatures& features);
// InvalidArgument naming the file when it is truncated, has a bad magic or inconsistent sizes.
absl::StatusOr<ImageFeatures> ReadFeatures(const std::filesystem::path& path);

}  // namespace citymesh::sfm
