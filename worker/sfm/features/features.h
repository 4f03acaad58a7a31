// The `features` stage (DESIGN.md §3, paper 2.3): SIFT keypoints with RootSIFT descriptors per
// image, never inside masked pixels, at a bounded extraction resolution. Writes
// output_dir/features/<image file>.sift (model/features_io.h) for every image of the block.
#pragma once

#include <filesystem>
#include <map>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"
#include "worker/sfm/model/features_io.h"

namespace cv {
class Mat;
}

namespace citymesh::sfm {

struct FeaturesOptions {
  // Images whose longer side exceeds this are downscaled (area filter) for extraction; keypoints
  // are scaled back to full resolution. 3200 keeps the 3072-px Strecha images at full resolution
  // (as COLMAP's default does) and bounds memory: OpenCV's SIFT doubles the image first, so a
  // 6 Mpx image costs ~1.5 GB of pyramid.
  int max_image_size_px = 3200;
  // Keep at most this many keypoints, the strongest by DoG response (after the mask filter).
  int max_features = 8000;
  // DoG contrast threshold in OpenCV's units (divided by octave_layers inside OpenCV; 0.04 is
  // Lowe's / COLMAP's 0.0067). Lower than OpenCV's default so the small, smooth-shaded
  // simulator images still give ~1000+ keypoints; max_features bounds the count on real photos.
  double contrast_threshold = 0.02;
  double edge_threshold = 10.0;  // Lowe's principal-curvature ratio bound
  int octave_layers = 3;         // scales per octave
  double sigma = 1.6;            // Gaussian σ of the base octave
  // Descriptors become RootSIFT (L1 normalise, square root; Arandjelović & Zisserman 2012), which
  // match better under L2. Off stores plain SIFT (L2-normalised) in the same ×512 uint8 scale.
  bool root_sift = true;
  // A keypoint is kept only when the nearest invalid (masked) pixel is farther than
  // mask_margin_px + mask_margin_sigma × its scale σ, both at extraction resolution, so its
  // descriptor window does not straddle the mask edge (the car body must not make features).
  double mask_margin_px = 3.0;
  double mask_margin_sigma = 2.0;
  // Images extracted at once; 0 = TBB's choice (one per core). Each 6 Mpx image needs ~1.5 GB.
  int max_parallel_images = 0;

  absl::Status Check() const;  // names the field and the rule it breaks
};

// Features of one image. `image` is 8-bit grey or BGR; `mask` is empty (all valid) or 8-bit single
// channel of the image's size with 255 = valid (anything else invalid). InvalidArgument for an
// empty image or a mask of the wrong size/type.
absl::StatusOr<ImageFeatures> ExtractFeatures(const FeaturesOptions& options, const cv::Mat& image,
                                              const cv::Mat& mask);

struct FeaturesInputs {
  const api::Block* block = nullptr;
  std::filesystem::path dataset_dir;  // block.json's folder: images and masks at manifest paths
  std::filesystem::path output_dir;   // features/<image file>.sift are written below it
};

struct KeypointStats {
  int images = 0;
  int min = 0, median = 0, max = 0;  // keypoints per image
};

struct FeaturesSummary {
  int images = 0;
  int64_t keypoints = 0;
  std::map<std::string, KeypointStats> per_platform;  // "aerial" / "mms" / "backpack"
  int extraction_max_size_px = 0;                     // options.max_image_size_px
  double seconds = 0;
  nlohmann::json ToJson() const;
};

// Extracts every image of the block in parallel (TBB) and writes its features file. The first
// error (unreadable image or mask, write failure) is returned naming the image file.
absl::StatusOr<FeaturesSummary> RunFeatures(const FeaturesOptions& options,
                                            const FeaturesInputs& inputs, Progress& progress);

}  // namespace citymesh::sfm
