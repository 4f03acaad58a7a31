#include "cli/evaluate_command.h"

#include <cstdio>

#include "api/block.h"
#include "cli/commands.h"
#include "worker/core/task_dir.h"
#include "worker/evaluate/evaluate.h"

namespace citymesh::cli {
namespace {

// Progress on stderr, one line per step: a re-score takes seconds to minutes.
class StderrProgress final : public Progress {
 public:
  void Report(double fraction, std::string_view message) override {
    std::fprintf(stderr, "evaluate %3.0f%%  %.*s\n", 100 * fraction,
                 static_cast<int>(message.size()), message.data());
  }
};

int Usage(const std::string& message) {
  std::fprintf(stderr, "citymesh evaluate: error: %s\n", message.c_str());
  return kExitUsage;
}

}  // namespace

int EvaluateResult(const EvaluateCommandOptions& options) {
  namespace fs = std::filesystem;
  fs::path block_dir = options.block_dir;
  if (block_dir.empty()) {
    if (options.truth_dir.empty()) {
      return Usage(
          "give --block BLOCK_DIR (or --truth BLOCK_DIR/truth, whose parent is the block)");
    }
    block_dir = fs::absolute(options.truth_dir).lexically_normal().parent_path();
    if (block_dir.filename().empty()) block_dir = block_dir.parent_path();  // "truth/" spelling
  }
  if (!fs::is_directory(options.result_dir)) {
    return Usage(options.result_dir.string() + ": not a folder");
  }
  if (!options.truth_dir.empty() && !fs::exists(options.truth_dir / "cameras.json")) {
    return Usage((options.truth_dir / "cameras.json").string() +
                 ": missing (--truth takes a simulated block's truth/ folder)");
  }
  absl::StatusOr<std::string> text = core::ReadFileToString(block_dir / "block.json");
  if (!text.ok()) return Usage((block_dir / "block.json").string() + ": cannot read");
  absl::StatusOr<api::Block> block = api::ParseBlockText(*text);
  if (!block.ok()) {
    return Usage((block_dir / "block.json").string() + ": " +
                 std::string(block.status().message()));
  }
  // A result of a job run with the option "platforms" is re-scored with the same platforms:
  // its report.json names them (api::BlockPlatforms of the job's block).
  if (absl::StatusOr<nlohmann::json> previous =
          core::ReadJsonFile(options.result_dir / "report.json");
      previous.ok() && previous->contains("platforms")) {
    nlohmann::json job_options = {{"platforms", (*previous)["platforms"]}};
    absl::StatusOr<std::vector<api::Platform>> platforms = api::PlatformsOption(job_options);
    if (!platforms.ok()) {
      return Usage((options.result_dir / "report.json").string() + ": " +
                   std::string(platforms.status().message()));
    }
    block = api::RestrictToPlatforms(*std::move(block), *platforms);
    if (!block.ok()) return Usage(std::string(block.status().message()));
  }
  evaluate::EvaluateInputs inputs;
  inputs.block = &*block;
  inputs.dataset_dir = block_dir;
  inputs.result_dir = options.result_dir;
  inputs.truth_dir = options.truth_dir;
  inputs.output_dir = options.result_dir;
  StderrProgress progress;
  absl::StatusOr<evaluate::EvaluateSummary> summary =
      evaluate::RunEvaluate(evaluate::EvaluateOptions{}, inputs, progress);
  if (!summary.ok()) {
    std::fprintf(stderr, "citymesh evaluate: error: %s\n",
                 std::string(summary.status().message()).c_str());
    return summary.status().code() == absl::StatusCode::kInternal ? kExitFailed : kExitUsage;
  }
  // One line per region on stdout: what a reviewer looks at first.
  std::printf("%-24s %9s %9s %9s %9s\n", "region", "points", "mean_m", "median_m", "p90_m");
  for (const nlohmann::json& r : summary->report["mesh"]["regions"]) {
    const nlohmann::json& cmd = r["cmd"];
    std::printf("%-24s %9lld %9.3f %9.3f %9.3f\n", r["name"].get<std::string>().c_str(),
                static_cast<long long>(cmd["count"].get<int64_t>()), cmd["mean_m"].get<double>(),
                cmd["median_m"].get<double>(), cmd["p90_m"].get<double>());
  }
  const nlohmann::json& all = summary->report["mesh"]["overall"];
  std::printf("%-24s %9lld %9.3f %9.3f %9.3f\n", "all",
              static_cast<long long>(all["count"].get<int64_t>()), all["mean_m"].get<double>(),
              all["median_m"].get<double>(), all["p90_m"].get<double>());
  std::printf("wrote %s\n", (options.result_dir / "report.json").string().c_str());
  return kExitOk;
}

}  // namespace citymesh::cli
