// Middlebury Aloe benchmark of the dense matcher (issue 5, "Must show"): our SGM and OpenCV's
// StereoSGBM (MODE_HH, 256 disparities, block 5, the documented P1 = 8·cn·5², P2 = 32·cn·5²) on
// the same pair in the same process, scored against the ground-truth disparity.
#pragma once

#include <filesystem>

#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/dense/stereo/sgm.h"

namespace citymesh::dense::bench {

struct MiddleburyOptions {
  std::filesystem::path data_dir;  // holds aloeL.jpg, aloeR.jpg, aloeGT.png
  // 1 = full resolution; 2 = both images area-downsampled by 2 and the ground truth's
  // disparities halved (nearest-neighbour, unknown stays unknown), the disparity range halved.
  int downsample = 1;
  bool run_opencv = true;
  SgmOptions sgm;  // num_disparities is overwritten with 256 / downsample
};

// One JSON object: {"data":..., "downsample":..., "ours":{...}, "opencv":{...},
// "ratio_bad2_ours_over_opencv":...}; each method has bad1_all, bad2_all (share of ground-truth
// pixels with |d − d_gt| > 1 / 2 px, invalid counted as bad), bad2_valid (over the valid ones
// only), density (valid share of ground-truth pixels), seconds. "ours" also holds
// bad2_all_unfilled / density_unfilled / bad2_valid_unfilled (before hole filling) and
// sigma_coverage (share of valid pixels with |error| ≤ σ).
absl::StatusOr<nlohmann::json> RunMiddlebury(const MiddleburyOptions& options);

}  // namespace citymesh::dense::bench
