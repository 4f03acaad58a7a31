#include "worker/stages/registry.h"

#include <iostream>

#include "absl/strings/str_cat.h"
#include "api/pipeline.h"
#include "worker/testing/testing_sleep.h"
#include "worker/validate/validate.h"

namespace citymesh::stages {

absl::Status StageRegistry::Register(std::string name, core::StageFunction run) {
  const api::StageSpec* spec = api::FindStage(name);
  if (spec == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat("stage '", name, "' is not in api/pipeline.h"));
  }
  if (Find(name) != nullptr) {
    return absl::AlreadyExistsError(absl::StrCat("stage '", name, "' registered twice"));
  }
  stages_.push_back({std::move(name), std::move(run), spec->testing_only});
  return absl::OkStatus();
}

const RegisteredStage* StageRegistry::Find(std::string_view name) const {
  for (const RegisteredStage& stage : stages_) {
    if (stage.name == name) return &stage;
  }
  return nullptr;
}

std::vector<std::string> StageRegistry::Names() const {
  std::vector<std::string> names;
  for (const RegisteredStage& stage : stages_) names.push_back(stage.name);
  return names;
}

StageRegistry BuiltinStages(bool enable_test_stages) {
  StageRegistry registry;
  // A failure here is a programming error in this file; the registry test catches it.
  registry.Register("validate", RunValidateStage).IgnoreError();
  registry.Register("features", RunFeaturesStage).IgnoreError();
  registry.Register("match", RunMatchStage).IgnoreError();
  registry.Register("sfm", RunSfmStage).IgnoreError();
  registry.Register("select", RunSelectStage).IgnoreError();
  registry.Register("equalize", RunEqualizeStage).IgnoreError();
  registry.Register("mask", RunMaskStage).IgnoreError();
  registry.Register("dense", RunDenseStage).IgnoreError();
  registry.Register("fuse", RunFuseStage).IgnoreError();
  registry.Register("mesh", RunMeshStage).IgnoreError();
  registry.Register("texture", RunTextureStage).IgnoreError();
  registry.Register("export", RunExportStage).IgnoreError();
  registry.Register("evaluate", RunEvaluateStage).IgnoreError();
  if (enable_test_stages) registry.Register("testing_sleep", RunTestingSleepStage).IgnoreError();
  return registry;
}

absl::StatusOr<nlohmann::json> RunValidateStage(const core::StageContext& context) {
  validate::ValidateOptions options;
  // Optional job option {"validate": {"verify_sha256": false, ...}}.
  if (auto it = context.task.options.find("validate");
      it != context.task.options.end() && it->is_object()) {
    if (it->contains("verify_sha256") && (*it)["verify_sha256"].is_boolean()) {
      options.verify_sha256 = (*it)["verify_sha256"];
    }
    if (it->contains("min_control_observations") &&
        (*it)["min_control_observations"].is_number_integer()) {
      options.min_control_observations = (*it)["min_control_observations"];
    }
  }
  if (absl::Status s = options.Check(); !s.ok()) return s;
  validate::ValidateInputs inputs{.dataset_dir = context.dir.inputs_dir() / "dataset"};
  validate::ValidateSummary summary = validate::InspectBlock(options, inputs, context.progress);
  // Every problem goes to the log, so the user sees them all, not only the first.
  for (const validate::ValidateIssue& warning : summary.warnings) {
    std::cerr << "warning: " << warning.message << "\n";
  }
  for (const validate::ValidateIssue& error : summary.errors) {
    std::cerr << "error: " << error.message << "\n";
  }
  if (summary.error_count > static_cast<int>(summary.errors.size())) {
    std::cerr << "error: ... " << summary.error_count - summary.errors.size()
              << " more errors not listed\n";
  }
  std::cerr.flush();
  nlohmann::json json = summary.ToJson();
  absl::StatusOr<std::filesystem::path> output = context.dir.OutputPath("validate.json");
  if (!output.ok()) return output.status();
  if (absl::Status s = core::WriteFileAtomically(*output, json.dump(2)); !s.ok()) return s;
  if (absl::Status s = validate::StatusOfSummary(summary); !s.ok()) return s;
  return json;
}

absl::StatusOr<nlohmann::json> RunTestingSleepStage(const core::StageContext& context) {
  nlohmann::json testing = context.task.options.value("testing", nlohmann::json(nullptr));
  absl::StatusOr<testing_stage::TestingSleepOptions> options =
      testing_stage::TestingSleepOptionsFromJson(testing);
  if (!options.ok()) return options.status();
  testing_stage::TestingSleepInputs inputs{
      .index = context.task.index, .count = context.task.count, .attempt = context.task.attempt};
  absl::StatusOr<testing_stage::TestingSleepSummary> summary =
      testing_stage::RunTestingSleep(*options, inputs, context.progress);
  if (!summary.ok()) return summary.status();
  nlohmann::json json = summary->ToJson();
  // One small artifact per task, so output upload and fan-out are exercised too.
  absl::StatusOr<std::filesystem::path> output =
      context.dir.OutputPath(absl::StrCat("testing/sleep-", context.task.index, ".json"));
  if (!output.ok()) return output.status();
  if (absl::Status s = core::WriteFileAtomically(*output, json.dump(2)); !s.ok()) return s;
  return json;
}

}  // namespace citymesh::stages
