// Stage adapters of the pre-processing stages (select, equalize, mask; worker/preprocess/):
// job options → Options, the sfm model → Model, outputs below DIR/outputs/<stage>/ and the
// summary → DIR/outputs/<stage>.json. Also the reading side for dense and texture
// (ReadPreprocessing).
#include "worker/stages/preprocess_stages.h"

#include <fstream>

#include "absl/strings/str_cat.h"
#include "worker/preprocess/preprocess.h"
#include "worker/stages/job_options.h"
#include "worker/stages/registry.h"
#include "worker/stages/stage_io.h"

namespace citymesh::stages {
namespace {

// sfm/origin.json's origin (zero when absent): selection.json gives planes in the CRS too.
Eigen::Vector3d ModelOrigin(const std::filesystem::path& model_dir) {
  try {
    std::ifstream in(model_dir / "origin.json");
    if (!in) return Eigen::Vector3d::Zero();
    const nlohmann::json j = nlohmann::json::parse(in);
    const nlohmann::json& o = j.at("origin");
    return {o.at(0).get<double>(), o.at(1).get<double>(), o.at(2).get<double>()};
  } catch (const nlohmann::json::exception&) {
    return Eigen::Vector3d::Zero();
  }
}

}  // namespace

// What select, equalize and mask all start from: the task's block and the sfm stage's model.
struct BlockAndModel {
  api::Block block;
  preprocess::Model model;
};

std::filesystem::path SfmModelDir(const core::StageContext& context) {
  return context.dir.inputs_dir() / "artifacts" / "sfm";
}

absl::StatusOr<BlockAndModel> ReadBlockAndModel(const core::StageContext& context,
                                                bool aerial_surface = false) {
  absl::StatusOr<api::Block> block = ReadTaskBlock(context.dir);
  if (!block.ok()) return block.status();
  absl::StatusOr<preprocess::Model> model =
      preprocess::ReadModel(*block, SfmModelDir(context), aerial_surface);
  if (!model.ok()) return model.status();
  return BlockAndModel{std::move(*block), std::move(*model)};
}

absl::StatusOr<nlohmann::json> RunSelectStage(const core::StageContext& context) {
  preprocess::SelectOptions options;
  absl::Status read =
      JobOptionsReader(context.task.options, "select")
          .Read("enabled", &options.enabled)
          .Read("sample_spacing_m", &options.planes.sample_spacing_m)
          .Read("distance_threshold_m", &options.planes.distance_threshold_m)
          .Read("ransac_iterations", &options.planes.ransac_iterations)
          .Read("min_plane_points", &options.planes.min_points)
          .Read("connect_cell_m", &options.planes.connect_cell_m)
          .Read("max_planes", &options.planes.max_planes)
          .Read("normal_split_deg", &options.planes.normal_split_deg)
          .Read("min_corners_inside", &options.min_corners_inside)
          .Read("min_unoccluded_fraction", &options.min_unoccluded_fraction)
          .Read("occlusion_cell_px", &options.occlusion_cell_px)
          .Read("occlusion_tolerance_m", &options.occlusion_tolerance_m)
          .Read("max_distance_m", &options.max_distance_m)
          .Read("max_view_angle_deg", &options.max_view_angle_deg)
          .Read("min_points_inside_fraction", &options.min_points_inside_fraction)
          .Read("min_covered_points", &options.min_covered_points)
          .Read("min_plane_share", &options.min_plane_share)
          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  absl::StatusOr<BlockAndModel> input = ReadBlockAndModel(context, /*aerial_surface=*/true);
  if (!input.ok()) return input.status();
  absl::StatusOr<preprocess::SelectSummary> summary =
      preprocess::RunSelect(options, input->model, context.progress);
  if (!summary.ok()) return summary.status();
  nlohmann::json selection = summary->ToJson(ModelOrigin(SfmModelDir(context)));
  absl::StatusOr<std::filesystem::path> out = context.dir.OutputPath("select/selection.json");
  if (!out.ok()) return out.status();
  if (absl::Status s = core::WriteFileAtomically(*out, selection.dump(1)); !s.ok()) return s;
  // The task summary: the counts, not the per-plane and per-image lists.
  selection.erase("planes");
  selection.erase("images");
  return WriteSummaryArtifact(context.dir, "select.json", selection);
}

absl::StatusOr<nlohmann::json> RunEqualizeStage(const core::StageContext& context) {
  preprocess::EqualizeOptions options;
  absl::Status read = JobOptionsReader(context.task.options, "equalize")
                          .Read("enabled", &options.enabled)
                          .Read("source", &options.source)
                          .Read("min_link_points", &options.min_link_points)
                          .Read("min_link_track_length", &options.min_link_track_length)
                          .Read("scope", &options.scope)
                          .Read("sample_step_px", &options.sample_step_px)
                          .Read("footprint_m", &options.footprint_m)
                          .Read("min_image_samples", &options.min_image_samples)
                          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  absl::StatusOr<BlockAndModel> input = ReadBlockAndModel(context);
  if (!input.ok()) return input.status();
  std::map<std::string, preprocess::ColourLut> luts;
  absl::StatusOr<preprocess::EqualizeSummary> summary =
      preprocess::RunEqualize(options, input->block, context.dir.inputs_dir() / "dataset",
                              input->model, &luts, context.progress);
  if (!summary.ok()) return summary.status();
  if (!luts.empty()) {
    absl::StatusOr<std::filesystem::path> out = context.dir.OutputPath("equalize/luts.json");
    if (!out.ok()) return out.status();
    if (absl::Status s = preprocess::WriteLuts(*out, luts); !s.ok()) return s;
  }
  return WriteSummaryArtifact(context.dir, "equalize.json", summary->ToJson());
}

absl::StatusOr<nlohmann::json> RunMaskStage(const core::StageContext& context) {
  preprocess::MaskOptions options;
  absl::Status read = JobOptionsReader(context.task.options, "mask")
                          .Read("moving_objects", &options.moving_objects)
                          .Read("max_image_size_px", &options.max_image_size_px)
                          .Read("max_neighbor_distance_m", &options.max_neighbor_distance_m)
                          .Read("depth_cell_px", &options.depth_cell_px)
                          .Read("colour_threshold", &options.colour_threshold)
                          .Read("max_ray_elevation_deg", &options.max_ray_elevation_deg)
                          .Read("open_px", &options.open_px)
                          .Read("close_px", &options.close_px)
                          .Read("min_region_px", &options.min_region_px)
                          .Read("dilate_px", &options.dilate_px)
                          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  absl::StatusOr<BlockAndModel> input = ReadBlockAndModel(context);
  if (!input.ok()) return input.status();
  absl::StatusOr<preprocess::MaskSummary> summary =
      preprocess::RunMask(options, input->block, context.dir.inputs_dir() / "dataset",
                          input->model, context.dir.outputs_dir(), context.progress);
  if (!summary.ok()) return summary.status();
  return WriteSummaryArtifact(context.dir, "mask.json", summary->ToJson());
}

absl::StatusOr<Preprocessing> ReadPreprocessing(const std::filesystem::path& artifacts_dir,
                                                api::Block* block) {
  Preprocessing out;
  absl::StatusOr<std::optional<std::set<std::string>>> selected =
      preprocess::ReadSelection(artifacts_dir / "select" / "selection.json");
  if (!selected.ok()) return selected.status();
  out.selected_images = std::move(*selected);
  absl::StatusOr<std::map<std::string, cv::Mat>> luts =
      preprocess::ReadLuts(artifacts_dir / "equalize" / "luts.json");
  if (!luts.ok()) return luts.status();
  out.colour_luts = std::move(*luts);
  preprocess::ApplyMasks(artifacts_dir / "mask", block);
  return out;
}

}  // namespace citymesh::stages
