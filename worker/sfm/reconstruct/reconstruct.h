// The `sfm` stage (DESIGN.md §3, paper 2.3): from the features and the verified intra-block
// matches to one adjusted, georeferenced model of every platform.
//
//  1. aerial block alone: tracks, triangulation, bundle adjustment with the (good) GNSS/IMU
//     priors and the GCPs the aerial images see;
//  2. terrestrial block alone (MMS + backpack): the same with its (metres-off) priors: internally
//     consistent, absolutely where GNSS put it;
//  3. aerial↔terrestrial links by matching against synthetic views of the aerial block
//     (cross/cross.h) rendered through a DSM of its dense surface (aerial_surface.h), then each
//     connected part of the terrestrial block moved rigidly onto the aerial rays it is linked
//     to (align.h);
//  4. joint adjustment of everything: all tie points, priors weighted by their σ, GCPs, rig
//     constraint;
//  5. check points triangulated from their observations (never used above) and their residuals;
//     a similarity of the model to the control GCPs as a test of the priors' CRS.
// A block with one kind of platform runs steps 1 or 2 and 5. An image that cannot be registered
// is listed with its reason and left out; a platform with fewer than half its images registered,
// a control GCP measured in one image only, or priors that do not fit the GCPs fail the stage.
//
// Outputs (output_dir): sfm/cameras.txt, sfm/images.txt, sfm/points3D.txt (COLMAP text, local
// frame), sfm/origin.json, sfm/image_sigma.json (a-posteriori σ of every image's pose),
// sfm/steps/<step>.json (the poses after each step, block CRS, for ablations) and sfm.json.
#pragma once

#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"
#include "worker/sfm/adjust/bundle_adjustment.h"
#include "worker/sfm/adjust/georeference.h"
#include "worker/sfm/adjust/tracks.h"
#include "worker/sfm/adjust/triangulation.h"
#include "worker/sfm/cross/cross.h"
#include "worker/sfm/reconstruct/aerial_surface.h"
#include "worker/sfm/reconstruct/align.h"

namespace citymesh::sfm {

struct SfmOptions {
  // Images with fewer keypoints are not registered ("too few features").
  int min_features = 50;
  // After an adjustment, images with fewer tie-point observations are dropped.
  int min_image_observations = 12;
  // Fewer than this share of a platform's images registered fails the stage.
  double min_registered_fraction = 0.5;

  TrackOptions tracks;
  // First triangulation from the initial (GNSS) poses: generous, the adjustment tightens it.
  TriangulationOptions initial_triangulation = {.max_reprojection_error_px = 12.0,
                                                .min_angle_deg = 1.0};
  // Re-triangulation of every track after the step's first adjustment.
  TriangulationOptions retriangulation = {.max_reprojection_error_px = 4.0, .min_angle_deg = 1.0};
  // Re-triangulation and adjustment are repeated (up to this many rounds in all) while a round
  // adds at least retriangulation_min_gain (a share) to the observations the adjustment holds:
  // from poses degrees off, the first solve sees a few thousand observations and can end where
  // the re-triangulation accepts only part of the tracks. Herz-Jesus-P8 (bench_sfm.sh): rounds
  // of 16.5 k, 26.4 k, 27.1 k observations; centre / rotation RMSE 12.4 mm / 0.32° after round 1,
  // 3.74 mm / 0.195° after round 3 (COLMAP 3.71 mm / 0.127°); fountain-P11 3.85 → 3.56 mm.
  int retriangulation_rounds = 3;           // ≥ 1
  double retriangulation_min_gain = 0.02;   // ≥ 0
  BundleOptions bundle;  // rig_constraint switched on by default below

  // Step 3. On tiny seed 7 it links 2–6 of the 87 terrestrial images with 130–230 links in
  // about 20 s (15–17 with cross.guided_recall_mode; on small 117 instead of 62 of 391); the
  // joint adjustment then brings the MMS block from 0.056 m (terrestrial-only, held by its priors
  // and the GCPs it sees) to 0.042–0.046 m of the truth. Most images that stay unlinked face
  // façades no aerial image sees (the alley; on tiny the obliques miss the street altogether, on
  // small only one side of it is seen by an oblique).
  // Off: the blocks are tied only by their priors and the GCPs both see.
  bool cross_platform = true;
  // The surface the cross matching renders: the sparse aerial points plus, unless max_neighbors
  // is 0, the dense points of the aerial images (aerial_surface.h).
  AerialSurfaceOptions aerial_surface;
  cross::CrossMatchOptions cross;
  RayAlignmentOptions alignment;
  // A terrestrial part needs this many aerial links (with a terrestrial tie point) to be moved.
  int min_alignment_links = 12;

  // The similarity of the first adjusted block to the control GCPs (and the test of the priors'
  // CRS against the GCPs').
  GeoreferenceOptions georeference;

  SfmOptions() {
    bundle.rig_constraint = true;
    // As COLMAP's mapper: the principal point is barely observable in a survey block and trades
    // against the camera centre (1 px ≈ one GSD of centre shift at aerial range).
    bundle.refine_principal_point = false;
    // GCPs triangulated from a small aerial block carry decimetres of height noise, which
    // tilts a similarity by tenths of a degree; a CRS mix-up moves hundreds of metres.
    georeference.max_rotation_deg = 2.0;
    georeference.max_scale_deviation = 0.01;
  }
  absl::Status Check() const;  // names the field and the rule it breaks
};

struct SfmInputs {
  const api::Block* block = nullptr;
  std::filesystem::path dataset_dir;   // block.json's folder (images for the cross matching)
  std::filesystem::path features_dir;  // holds features/<image file>.sift
  std::filesystem::path matches_file;  // matches.bin of the match stage
  std::filesystem::path output_dir;
};

struct UnregisteredImage {
  std::string file;
  std::string platform;
  std::string reason;
};

struct SfmStepSummary {
  std::string name;  // "aerial", "terrestrial", "joint"
  int images = 0;
  TrackSummary tracks;
  TriangulationSummary initial_triangulation;  // from the poses the step starts from
  TriangulationSummary triangulation;          // of every track again, after the first solve
  // Observations each adjustment round ended with (round 1 = after the first re-triangulation).
  std::vector<int64_t> round_observations;
  BundleSummary bundle;
  nlohmann::json ToJson() const;
};

struct SfmSummary {
  int images = 0;
  std::map<std::string, int> images_by_platform, registered_by_platform;
  std::vector<UnregisteredImage> unregistered;
  int points = 0;
  size_t observations = 0;
  double reprojection_rmse_px = 0;
  std::map<std::string, double> reprojection_rmse_px_by_platform;
  int registered_by_rig = 0;           // rig cameras placed by a registered camera of their station
  int cross_links = 0;                 // aerial↔terrestrial tie points used in the joint step
  int terrestrial_images_linked = 0;   // with ≥ cross.min_links links
  int terrestrial_images_with_15 = 0;  // with ≥ 15 inlier tie points to aerial images after BA
  std::vector<SfmStepSummary> steps;
  nlohmann::json aerial_surface;             // AerialSurfaceSummary::ToJson(), null when skipped
  nlohmann::json cross;                      // cross::CrossMatchSummary::ToJson()
  std::vector<nlohmann::json> alignments;    // per moved terrestrial part
  nlohmann::json georeference;               // GeoreferenceSummary::ToJson(), null when skipped
  std::vector<GcpResidual> check_residuals;  // dX dY dZ of every check point
  GcpRmse check, control;
  std::vector<std::string> warnings;
  double seconds = 0;
  nlohmann::json ToJson() const;
};

absl::StatusOr<SfmSummary> RunSfm(const SfmOptions& options, const SfmInputs& inputs,
                                  Progress& progress);

}  // namespace citymesh::sfm
