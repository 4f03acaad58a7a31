// Exterior-orientation error of an adjusted block against known true poses (simulator truth,
// benchmark ground truth): camera-centre and rotation RMSE per platform, optionally after a 7-DoF
// similarity alignment (for blocks without control points, whose datum is arbitrary).
// Used by the evaluate stage's report and by the SfM benchmarks.
#pragma once

#include <Eigen/Core>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"

namespace citymesh::evaluate {

struct CameraPose {
  std::string file;      // image file, the key matched between estimate and truth
  std::string platform;  // "aerial", "mms", "backpack" (taken from the truth)
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  Eigen::Matrix3d world_from_cam = Eigen::Matrix3d::Identity();
};

struct PoseErrorOptions {
  // Align the estimate to the truth by the least-squares similarity of the camera centres before
  // measuring (Umeyama). Off for georeferenced blocks: there the datum itself is being tested.
  bool align_similarity = false;
};

struct PlatformPoseError {
  int true_images = 0;       // images of this platform in the truth
  int estimated_images = 0;  // of those, how many the estimate has
  double center_rmse_m = 0;  // sqrt(mean |C − C_true|²)
  double center_median_m = 0;
  double center_max_m = 0;
  double rotation_rmse_deg = 0;
  double rotation_max_deg = 0;
};

struct PoseErrorSummary {
  std::map<std::string, PlatformPoseError> platforms;  // plus "all"
  double similarity_scale = 1;                         // when aligned
  nlohmann::json ToJson() const;
};

// The poses of a block.json or truth/cameras.json (platform from the image's sensor).
std::vector<CameraPose> PosesOfBlock(const api::Block& block);

// The registered images of a citymesh-sfm-step/1 file (sfm/steps/<step>.json, block CRS), which
// the sfm stage writes after each step. InvalidArgument naming the member at fault.
absl::StatusOr<std::vector<CameraPose>> PosesOfSfmStep(const nlohmann::json& step);

// Matches `estimate` to `truth` by file. InvalidArgument when no image matches, or when
// alignment is asked for with fewer than 3 matched images.
absl::StatusOr<PoseErrorSummary> ComparePoses(const std::vector<CameraPose>& estimate,
                                              const std::vector<CameraPose>& truth,
                                              const PoseErrorOptions& options);

}  // namespace citymesh::evaluate
