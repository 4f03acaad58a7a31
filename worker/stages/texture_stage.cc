// Stage adapter of the texture stage (worker/texture/texture.h): job options → TextureOptions,
// the artifacts of sfm and mesh → TextureInputs, summary → DIR/outputs/texture.json.
#include "absl/strings/str_cat.h"
#include "worker/stages/job_options.h"
#include "worker/stages/preprocess_stages.h"
#include "worker/stages/registry.h"
#include "worker/stages/stage_io.h"
#include "worker/texture/texture.h"

namespace citymesh::stages {

absl::StatusOr<nlohmann::json> RunTextureStage(const core::StageContext& context) {
  texture::TextureOptions options;
  absl::Status read = JobOptionsReader(context.task.options, "texture")
                          .Read("max_image_size_px", &options.max_image_size_px)
                          .Read("min_cos_view_angle", &options.min_cos_view_angle)
                          .Read("max_pose_sigma_px", &options.max_pose_sigma_px)
                          .Read("min_texel_size_m", &options.min_texel_size_m)
                          .Read("smoothness", &options.smoothness)
                          .Read("max_potts_iterations", &options.max_potts_iterations)
                          .Read("photo_consistency", &options.photo_consistency)
                          .Read("photo_consistency_sigma", &options.photo_consistency_sigma)
                          .Read("seam_levelling", &options.seam_levelling)
                          .Read("levelling_smoothness", &options.levelling_smoothness)
                          .Read("seam_blending", &options.seam_blending)
                          .Read("blend_width_px", &options.blend_width_px)
                          .Read("max_blend_gap", &options.max_blend_gap)
                          .Read("max_atlas_size_px", &options.max_atlas_size_px)
                          .Read("padding_px", &options.padding_px)
                          .Read("jpeg_quality", &options.jpeg_quality)
                          .Read("texture_lods", &options.texture_lods)
                          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  absl::StatusOr<api::Block> block = ReadTaskBlock(context.dir);
  if (!block.ok()) return block.status();
  const std::filesystem::path artifacts = context.dir.inputs_dir() / "artifacts";
  absl::StatusOr<Preprocessing> pre = ReadPreprocessing(artifacts, &*block);
  if (!pre.ok()) return pre.status();
  texture::TextureInputs inputs;
  inputs.selected_images = std::move(pre->selected_images);
  inputs.colour_luts = std::move(pre->colour_luts);
  inputs.block = &*block;
  inputs.dataset_dir = context.dir.inputs_dir() / "dataset";
  inputs.model_dir = artifacts / "sfm";
  inputs.mesh = artifacts / "mesh.ply";
  for (int lod = 1; std::filesystem::exists(artifacts / absl::StrCat("mesh_lod", lod, ".ply"));
       ++lod) {
    inputs.lods.push_back(artifacts / absl::StrCat("mesh_lod", lod, ".ply"));
  }
  inputs.output_dir = context.dir.outputs_dir();
  absl::StatusOr<texture::TextureSummary> summary =
      texture::RunTexture(options, inputs, context.progress);
  if (!summary.ok()) return summary.status();
  return WriteSummaryArtifact(context.dir, "texture.json", summary->ToJson());
}

}  // namespace citymesh::stages
