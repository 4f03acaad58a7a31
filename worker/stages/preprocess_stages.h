// What dense and texture read of the pre-processing stages' artifacts (issue 7).
#pragma once

#include <filesystem>
#include <map>
#include <optional>
#include <set>
#include <string>

#include "absl/status/statusor.h"
#include "api/block.h"
#include "opencv2/core.hpp"

namespace citymesh::stages {

struct Preprocessing {
  std::optional<std::set<std::string>> selected_images;  // nullopt: every image
  std::map<std::string, cv::Mat> colour_luts;            // per image file, 1×256 CV_8UC3
};

// artifacts_dir/select/selection.json, equalize/luts.json and mask/<image>.png, each optional
// (a job without the stage, or a stage that wrote nothing); the masks are set as the images'
// masks in *block (dense and texture read image.mask before the sensor's).
absl::StatusOr<Preprocessing> ReadPreprocessing(const std::filesystem::path& artifacts_dir,
                                                api::Block* block);

}  // namespace citymesh::stages
