#include "worker/stages/stage_io.h"

namespace citymesh::stages {

absl::StatusOr<api::Block> ReadTaskBlock(const core::TaskDir& dir) {
  absl::StatusOr<std::string> text =
      core::ReadFileToString(dir.inputs_dir() / "dataset" / "block.json");
  if (!text.ok()) return text.status();
  return api::ParseBlockText(*text);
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
