#include "worker/stages/stage_io.h"

#include "api/pipeline.h"

namespace citymesh::stages {

absl::StatusOr<api::Block> ReadTaskBlock(const core::TaskDir& dir) {
  absl::StatusOr<std::string> text =
      core::ReadFileToString(dir.inputs_dir() / "dataset" / "block.json");
  if (!text.ok()) return text.status();
  absl::StatusOr<api::Block> block = api::ParseBlockText(*text);
  if (!block.ok()) return block.status();
  absl::StatusOr<core::Task> task = dir.ReadTask();
  if (!task.ok()) return task.status();
  const api::StageSpec* spec = api::FindStage(task->stage);
  if (spec != nullptr && spec->reusable_per_dataset) return block;
  absl::StatusOr<std::vector<api::Platform>> platforms = api::PlatformsOption(task->options);
  if (!platforms.ok()) return platforms.status();
  return api::RestrictToPlatforms(*std::move(block), *platforms);
}

absl::StatusOr<nlohmann::json> WriteSummaryArtifact(const core::TaskDir& dir,
                                                    const std::string& name,
                                                    nlohmann::json summary) {
  absl::StatusOr<std::filesystem::path> output = dir.OutputPath(name);
  if (!output.ok()) return output.status();
  if (absl::Status s = core::WriteFileAtomically(*output, summary.dump(2)); !s.ok()) return s;
  return summary;
}

}  // namespace citymesh::stages
