// Stage adapter of the evaluate stage (worker/evaluate/evaluate.h): job options → options, the
// task's artifacts (sfm, fuse, mesh; api/pipeline.cc depends_on) as the result folder, the
// dataset's truth/ when the block is simulated → report.json, report.html, cmd.ply, cmd.glb and
// outputs/evaluate.json.
#include <system_error>

#include "worker/evaluate/evaluate.h"
#include "worker/stages/job_options.h"
#include "worker/stages/registry.h"
#include "worker/stages/stage_io.h"

namespace citymesh::stages {

absl::StatusOr<nlohmann::json> RunEvaluateStage(const core::StageContext& context) {
  evaluate::EvaluateOptions options;
  absl::Status read = JobOptionsReader(context.task.options, "evaluate")
                          .Read("histogram_max_m", &options.histogram_max_m)
                          .Read("histogram_bins", &options.histogram_bins)
                          .Read("colour_ramp_max_m", &options.colour_ramp_max_m)
                          .Read("write_cmd_ply", &options.write_cmd_ply)
                          .Read("write_cmd_glb", &options.write_cmd_glb)
                          .Read("glb_max_points", &options.glb_max_points)
                          .Read("write_html", &options.write_html)
                          .Read("plot_width_px", &options.plot_width_px)
                          .Read("use_truth", &options.use_truth)
                          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) {
    return absl::InvalidArgumentError("/options/evaluate/" + std::string(s.message()));
  }
  absl::StatusOr<api::Block> block = ReadTaskBlock(context.dir);
  if (!block.ok()) return block.status();
  evaluate::EvaluateInputs inputs;
  inputs.block = &*block;
  inputs.dataset_dir = context.dir.inputs_dir() / "dataset";
  inputs.result_dir = context.dir.inputs_dir() / "artifacts";
  std::error_code ec;
  if (options.use_truth && std::filesystem::is_directory(inputs.dataset_dir / "truth", ec)) {
    inputs.truth_dir = inputs.dataset_dir / "truth";
  }
  inputs.output_dir = context.dir.outputs_dir();
  inputs.job = context.task.job_id;
  absl::StatusOr<evaluate::EvaluateSummary> summary =
      evaluate::RunEvaluate(options, inputs, context.progress);
  if (!summary.ok()) return summary.status();
  return WriteSummaryArtifact(context.dir, "evaluate.json", summary->ToJson());
}

}  // namespace citymesh::stages
