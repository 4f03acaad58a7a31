// The stage registry: stage name (api/pipeline.h) → the function that runs it on a task
// directory. Later issues add their stages in BuiltinStages(); a job runs the stages that exist.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "worker/core/stage.h"

namespace citymesh::stages {

struct RegisteredStage {
  std::string name;
  core::StageFunction run;
  bool testing_only = false;
};

class StageRegistry {
 public:
  // The name must be a stage of api/pipeline.h, registered once, with the same testing_only flag.
  absl::Status Register(std::string name, core::StageFunction run);
  const RegisteredStage* Find(std::string_view name) const;
  std::vector<std::string> Names() const;

 private:
  std::vector<RegisteredStage> stages_;
};

// Every stage this worker can run; testing-only stages only when enable_test_stages.
StageRegistry BuiltinStages(bool enable_test_stages);

// The stage adapters: map the task directory to the stage's Inputs and Outputs.
absl::StatusOr<nlohmann::json> RunValidateStage(const core::StageContext& context);
absl::StatusOr<nlohmann::json> RunTestingSleepStage(const core::StageContext& context);
// sfm_stages.cc
absl::StatusOr<nlohmann::json> RunFeaturesStage(const core::StageContext& context);
absl::StatusOr<nlohmann::json> RunMatchStage(const core::StageContext& context);
absl::StatusOr<nlohmann::json> RunSfmStage(const core::StageContext& context);
// dense_stages.cc
absl::StatusOr<nlohmann::json> RunDenseStage(const core::StageContext& context);
absl::StatusOr<nlohmann::json> RunFuseStage(const core::StageContext& context);
absl::StatusOr<nlohmann::json> RunMeshStage(const core::StageContext& context);
absl::StatusOr<nlohmann::json> RunExportStage(const core::StageContext& context);
// evaluate_stage.cc
absl::StatusOr<nlohmann::json> RunEvaluateStage(const core::StageContext& context);
// texture_stage.cc
absl::StatusOr<nlohmann::json> RunTextureStage(const core::StageContext& context);
// preprocess_stages.cc
absl::StatusOr<nlohmann::json> RunSelectStage(const core::StageContext& context);
absl::StatusOr<nlohmann::json> RunEqualizeStage(const core::StageContext& context);
absl::StatusOr<nlohmann::json> RunMaskStage(const core::StageContext& context);

}  // namespace citymesh::stages
