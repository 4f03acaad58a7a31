// Stage adapters of the structure-from-motion stages (features, match, sfm): job options →
// Options, task directory → Inputs, summary → DIR/outputs/<stage>.json and the task summary.
#include <cstdlib>
#include <iostream>

#include "absl/strings/str_cat.h"
#include "api/block.h"
#include "worker/sfm/features/features.h"
#include "worker/sfm/matching/match.h"
#include "worker/sfm/reconstruct/reconstruct.h"
#include "worker/stages/job_options.h"
#include "worker/stages/registry.h"
#include "worker/stages/stage_io.h"

namespace citymesh::stages {

absl::StatusOr<nlohmann::json> RunFeaturesStage(const core::StageContext& context) {
  sfm::FeaturesOptions options;
  absl::Status read = JobOptionsReader(context.task.options, "features")
                          .Read("max_image_size_px", &options.max_image_size_px)
                          .Read("max_features", &options.max_features)
                          .Read("contrast_threshold", &options.contrast_threshold)
                          .Read("edge_threshold", &options.edge_threshold)
                          .Read("octave_layers", &options.octave_layers)
                          .Read("sigma", &options.sigma)
                          .Read("root_sift", &options.root_sift)
                          .Read("mask_margin_px", &options.mask_margin_px)
                          .Read("mask_margin_sigma", &options.mask_margin_sigma)
                          .Read("max_parallel_images", &options.max_parallel_images)
                          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  absl::StatusOr<api::Block> block = ReadTaskBlock(context.dir);
  if (!block.ok()) return block.status();
  sfm::FeaturesInputs inputs{.block = &*block,
                             .dataset_dir = context.dir.inputs_dir() / "dataset",
                             .output_dir = context.dir.outputs_dir()};
  absl::StatusOr<sfm::FeaturesSummary> summary =
      sfm::RunFeatures(options, inputs, context.progress);
  if (!summary.ok()) return summary.status();
  return WriteSummaryArtifact(context.dir, "features.json", summary->ToJson());
}

absl::StatusOr<nlohmann::json> RunMatchStage(const core::StageContext& context) {
  sfm::MatchOptions options;
  absl::Status read =
      JobOptionsReader(context.task.options, "match")
          .Read("max_aerial_pairs_per_image", &options.pairs.max_aerial_pairs_per_image)
          .Read("max_terrestrial_pairs_per_image", &options.pairs.max_terrestrial_pairs_per_image)
          .Read("min_pairs_per_image", &options.pairs.min_pairs_per_image)
          .Read("max_view_angle_deg", &options.pairs.max_view_angle_deg)
          .Read("max_ratio", &options.matching.max_ratio)
          .Read("max_error_px", &options.matching.max_error_px)
          .Read("guided_matching", &options.matching.guided_matching)
          .Read("min_inliers", &options.matching.min_inliers)
          .Read("try_cross_pairs", &options.try_cross_pairs)
          .Read("max_parallel_pairs", &options.max_parallel_pairs)
          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  absl::StatusOr<api::Block> block = ReadTaskBlock(context.dir);
  if (!block.ok()) return block.status();
  sfm::MatchInputs inputs{.block = &*block,
                          .features_dir = context.dir.inputs_dir() / "artifacts",
                          .output_dir = context.dir.outputs_dir()};
  absl::StatusOr<sfm::MatchSummary> summary = sfm::RunMatch(options, inputs, context.progress);
  if (!summary.ok()) return summary.status();
  return WriteSummaryArtifact(context.dir, "match.json", summary->ToJson());
}

absl::StatusOr<nlohmann::json> RunSfmStage(const core::StageContext& context) {
  sfm::SfmOptions options;
  absl::Status read = JobOptionsReader(context.task.options, "sfm")
                          .Read("min_features", &options.min_features)
                          .Read("min_image_observations", &options.min_image_observations)
                          .Read("min_registered_fraction", &options.min_registered_fraction)
                          .Read("cross_platform", &options.cross_platform)
                          .Read("cross_dsm_cell_m", &options.cross.dsm_cell_m)
                          .Read("cross_dsm_percentile", &options.cross.dsm_percentile)
                          .Read("cross_guided_recall_mode", &options.cross.guided_recall_mode)
                          .Read("cross_dense_neighbors", &options.aerial_surface.max_neighbors)
                          .Read("min_alignment_links", &options.min_alignment_links)
                          .Read("cross_seed_tracked_keypoints",
                                &options.cross.seed_tracked_keypoints)
                          .Read("rig_constraint", &options.bundle.rig_constraint)
                          .Read("rig_extrinsic_sigma_m", &options.bundle.rig_extrinsic_sigma_m)
                          .Read("rig_extrinsic_sigma_deg", &options.bundle.rig_extrinsic_sigma_deg)
                          .Read("use_pose_priors", &options.bundle.use_pose_priors)
                          .Read("use_control_points", &options.bundle.use_control_points)
                          .Read("refine_intrinsics", &options.bundle.refine_intrinsics)
                          .Read("focal_sigma_px", &options.bundle.focal_sigma_px)
                          .Read("principal_point_sigma_px", &options.bundle.principal_point_sigma_px)
                          .Read("radial_sigma", &options.bundle.radial_sigma)
                          .Read("tangential_sigma", &options.bundle.tangential_sigma)
                          .Read("observation_sigma_px", &options.bundle.observation_sigma_px)
                          .Read("gcp_sigma_px", &options.bundle.gcp_sigma_px)
                          .Read("max_iterations", &options.bundle.max_iterations)
                          .Read("num_threads", &options.bundle.num_threads)
                          .Read("check_prior_frame", &options.georeference.check_prior_frame)
                          .Finish();
  if (!read.ok()) return read;
  // Development: the cross matcher's synthetic views and surface go to this existing folder.
  if (const char* debug = std::getenv("CITYMESH_CROSS_DEBUG_DIR"); debug && *debug) {
    options.cross.debug_dir = debug;
  }
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  absl::StatusOr<api::Block> block = ReadTaskBlock(context.dir);
  if (!block.ok()) return block.status();
  sfm::SfmInputs inputs{.block = &*block,
                        .dataset_dir = context.dir.inputs_dir() / "dataset",
                        .features_dir = context.dir.inputs_dir() / "artifacts",
                        .matches_file = context.dir.inputs_dir() / "artifacts" / "matches.bin",
                        .output_dir = context.dir.outputs_dir()};
  absl::StatusOr<sfm::SfmSummary> summary = sfm::RunSfm(options, inputs, context.progress);
  if (!summary.ok()) return summary.status();
  for (const std::string& warning : summary->warnings) std::cerr << "warning: " << warning << "\n";
  for (const sfm::UnregisteredImage& u : summary->unregistered) {
    std::cerr << "warning: " << u.file << " not registered: " << u.reason << "\n";
  }
  std::cerr.flush();
  return WriteSummaryArtifact(context.dir, "sfm.json", summary->ToJson());
}

}  // namespace citymesh::stages
