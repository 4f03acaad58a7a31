// What every stage adapter does with its task directory: read the block, write its summary as
// an artifact (DIR/outputs/<stage>.json) so users can read it with the results.
#pragma once

#include <string>

#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/core/task_dir.h"

namespace citymesh::stages {

// inputs/dataset/block.json, parsed and restricted to the job option "platforms"
// (api::RestrictToPlatforms). Stages reused across the jobs of a dataset (api::StageSpec
// reusable_per_dataset: features) see every image, because their artifacts are shared by jobs
// with different platform subsets; every other stage sees only the job's platforms.
absl::StatusOr<api::Block> ReadTaskBlock(const core::TaskDir& dir);

// Writes `summary` to outputs/<name> and returns it (the task summary).
absl::StatusOr<nlohmann::json> WriteSummaryArtifact(const core::TaskDir& dir,
                                                    const std::string& name,
                                                    nlohmann::json summary);

}  // namespace citymesh::stages
