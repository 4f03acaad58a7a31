// The evaluate stage (DESIGN.md §3, issue [G], paper 3.2): the accuracy report of a finished
// reconstruction.
//
// - Unsigned distance from every reference LiDAR point (block `reference`) to the mesh, overall
//   and per named region of the block: count, mean, median, RMSE, P90, P95, max, histogram.
// - The reference points coloured by that distance (cmd.ply, cmd.glb; cmd_cloud.h).
// - Ground control and check points: residuals from the sfm stage's summary.
// - SfM statistics per platform (images, registered, reprojection RMSE, tie points,
//   cross-platform links).
// - With simulator truth (truth/ beside block.json): pose error per platform against
//   truth/cameras.json, and the fused cloud and the mesh against truth/mesh.ply.
// - Time and peak memory per stage (stage_resources.h).
// Written as report.json (api/schemas/report.schema.json) and report.html (report_html.h).
//
// A result folder (RESULT) has DESIGN.md §4's result layout: sfm/ (COLMAP model, origin.json,
// steps/final.json), sfm.json, dense.ply, mesh.ply, and the stages' summaries <stage>.json.
// The stage reads it from its task's artifacts; `citymesh evaluate` from a fetched result.
#pragma once

#include <filesystem>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"

namespace citymesh::evaluate {

struct EvaluateOptions {
  // Histogram of the distances: `histogram_bins` equal bins over 0..histogram_max_m; the paper
  // ramps and bins 0–1 m.
  double histogram_max_m = 1.0;
  int histogram_bins = 20;
  double colour_ramp_max_m = 1.0;  // red at and beyond this distance (cmd.ply, cmd.glb, plots)
  bool write_cmd_ply = true;
  bool write_cmd_glb = true;
  // cmd.glb holds at most this many points (every k-th reference point): a portal overlay of a
  // city's LiDAR would otherwise be gigabytes. 0 = all.
  int glb_max_points = 2'000'000;
  bool write_html = true;
  int plot_width_px = 960;  // width of the report's PNG plots
  // Score against truth/ of the dataset when it exists (simulated blocks).
  bool use_truth = true;
  absl::Status Check() const;  // names the field and the rule it breaks
};

struct EvaluateInputs {
  const api::Block* block = nullptr;
  std::filesystem::path dataset_dir;  // block.json's folder: reference cloud paths are relative
  std::filesystem::path result_dir;   // RESULT, see above
  std::filesystem::path truth_dir;    // truth/ (cameras.json, mesh.ply); empty = no truth
  std::filesystem::path output_dir;   // report.json, report.html, cmd.ply, cmd.glb
  std::string job;                    // job id for the report ("" when unknown)
  // Stage summaries without a "resources" member are skipped; the evaluate stage's own entry is
  // measured here, from this time on.
  bool measure_self = true;
};

struct EvaluateSummary {
  nlohmann::json report;  // what report.json holds
  int64_t reference_points = 0;
  int regions = 0;
  double overall_mean_m = 0;
  double seconds = 0;
  nlohmann::json ToJson() const;  // the stage summary (evaluate.json): small, no histograms
};

// FailedPrecondition when the result lacks the mesh or the sfm summary, or the block has no
// reference cloud; errors from reading files name the file.
absl::StatusOr<EvaluateSummary> RunEvaluate(const EvaluateOptions& options,
                                            const EvaluateInputs& inputs, Progress& progress);

}  // namespace citymesh::evaluate
