// Joint aerial ↔ terrestrial matching guided by geometry (paper §2.3, after Hu & Wu 2017).
//
// Generic SIFT fails between aerial and street images (view change, 5–10× scale change). So for
// each terrestrial image and its best few aerial images, the aerial image is warped into the
// terrestrial camera's current pose through a coarse surface (a DSM of the sparse aerial cloud):
// a SYNTHETIC view that looks like the terrestrial image, sampled 2.5× finer than the aerial
// pixels. The real terrestrial image is brought to the aerial pixel size (and resampled to the
// synthetic one) and matched against it: SIFT + ratio + mutual check fix the coarse alignment
// (homography), guided NCC at corners finds the bulk, a displacement-smoothness filter and a
// fundamental RANSAC reject mismatches. Every synthetic pixel remembers the aerial pixel it
// shows, so a match is a true terrestrial ↔ aerial correspondence whatever the surface or pose
// error. The aerial point is refined by NCC against the terrestrial patch warped into the aerial
// geometry; each pair is checked by an essential-matrix RANSAC on the two cameras' rays, and all
// links of a terrestrial image by a RANSAC resection (aerial rays put on the DSM). The
// terrestrial point snaps to an existing keypoint (to join terrestrial tracks) or is appended;
// the aerial point is appended to the aerial image's keypoints (shared between links within
// aerial_merge_px, so links from several terrestrial images form one track).
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/block.h"
#include "worker/core/progress.h"
#include "worker/sfm/cross/dsm.h"
#include "worker/sfm/model/camera.h"
#include "worker/sfm/model/features_io.h"
#include "worker/sfm/model/matches_io.h"

namespace citymesh::sfm::cross {

struct CrossMatchOptions {
  // Surface: DSM cell size and the per-cell height percentile (1 = highest point, so a cell that
  // holds roof and façade points takes the roof and the façade becomes its edge). The median of
  // 1 m cells, because the aerial cloud is the dense one of the sfm stage (aerial_surface.h),
  // whose SGM noise and parked cars the highest point would keep; with the sparse tie points
  // alone the repair below has more to do. Measured on tiny seed 7, true terrestrial poses
  // (sfm-cross-probe): 0.5 m / highest 0 images linked, 1 m / median 1, repaired 3.
  double dsm_cell_m = 1.0;
  double dsm_percentile = 0.5;
  // Stray cells removed and the streets put at the terrestrial ground (Dsm::BuildRepaired);
  // off = Dsm::Build.
  bool repair_dsm = true;
  Dsm::RepairOptions dsm_repair = {.spike_m = 1.0, .ground_cell_m = 4.0, .ground_percentile = 0.2};
  // Rays beyond this range find no surface (far streets are too oblique to match anyway).
  double max_range_m = 120.0;

  // Aerial images per terrestrial image, the ones whose rays to the terrestrial image's surface
  // points are closest in direction to the terrestrial rays (when candidates are not given).
  int max_aerial_per_image = 4;
  // An aerial image must see at least this share of the terrestrial image's surface samples.
  double min_coverage = 0.15;

  // Synthetic views sample the aerial image this many times per aerial pixel; the terrestrial
  // image is reduced to the aerial pixel size and resampled to the same grid (never upscaled
  // beyond full resolution). Above 1 because SIFT and the NCC windows find too little on views
  // of ~100 aerial px.
  double synthetic_px_per_aerial_px = 2.5;

  // SIFT on the scaled terrestrial and synthetic images: OpenCV contrast threshold (low, the
  // images are small and soft) and Lowe's ratio.
  double sift_contrast_threshold = 0.01;
  int sift_max_features = 4000;
  double ratio = 0.85;
  // Guided matching: up to guided_max_corners corners of the scaled real image, NCC windows of
  // (2r+1)² synthetic px, searched ± guided_search_px around the SIFT-homography prediction
  // (half that when SIFT found one); a match needs guided_min_ncc and a margin of
  // guided_uniqueness over any other peak.
  int guided_max_corners = 800;
  // The terrestrial keypoints that are already in the terrestrial block's tie points
  // (CrossMatchInputs::tracked_keypoints) are guided-matched too, beside the corners: a link at
  // such a keypoint joins the whole track, so one aerial observation ties every terrestrial image
  // that sees the point, not only the one it was found in.
  bool seed_tracked_keypoints = true;
  int guided_radius_px = 7;
  int guided_search_px = 16;
  double guided_min_ncc = 0.5;
  double guided_uniqueness = 0.05;
  // Recall mode of the guided matching: uniqueness judged against the other LOCAL MAXIMA of the
  // NCC map (the main peak's shoulder counted as a rival before), search windows clipped to the
  // view instead of skipped near its border, only positions whose template lies on what the
  // aerial image shows scored (instead of ≥ 90 % of the window shown). sfm-cross-probe, true
  // terrestrial poses: small seed 7 (every 4th image) 19 → 41 of 98 linked, 1,004 → 3,004 links,
  // 99.4 → 99.3 % correct; tiny seed 7 3 → 9 of 87, 91 % correct. In the pipeline on tiny 15–17
  // linked instead of 2–6, on small 117 instead of 62 of 391 (backpack 0.18 → 0.11 m). Off by
  // default: the joint adjustment does not yet withstand the wrong links among the new ones —
  // on tiny they moved the aerial cameras from 0.025 to 0.029–0.035 m, the aerial dense points
  // from 0.63 to 0.9–1.4 GSD (median) and once the MMS block to 0.10 m; holding the aerial
  // block fixed in the joint step did not cure it.
  bool guided_recall_mode = false;
  // A match is dropped when its displacement (real → synthetic) differs by more than this from
  // the median of its 6 nearest matches' (synthetic px).
  double smoothness_px = 3.0;
  // Fundamental-matrix RANSAC between scaled terrestrial and synthetic pixels; loose, because a
  // surface error bends the warp smoothly.
  double fundamental_threshold_px = 2.0;

  // Refinement on the aerial image: NCC of a (2r+1)² aerial-pixel patch, searched ± search px
  // around the SIFT position; links under min_ncc are dropped.
  int ncc_radius_px = 5;
  int ncc_search_px = 2;
  double min_ncc = 0.5;
  // A link whose refinement fails (weak texture on one side, peak outside the window) keeps the
  // position from the synthetic view, which the guided NCC already checked.
  bool keep_unrefined = true;
  // Essential-matrix RANSAC between terrestrial and aerial rays, threshold in aerial pixels.
  double essential_threshold_px = 1.5;

  // Resection of each terrestrial image from its links (aerial rays put on the DSM): links
  // further than this from the best pose are dropped (px; loose, the DSM is coarse).
  double pose_threshold_px = 8.0;
  // A terrestrial point snaps to the nearest existing keypoint within this distance (full
  // resolution px) so the link joins the terrestrial tracks; otherwise a keypoint is appended.
  double snap_radius_px = 1.5;
  // Appended aerial keypoints closer than this (aerial px) are shared between links, so that
  // links from several terrestrial images form one track.
  double aerial_merge_px = 0.3;

  // A pair keeps its links only with at least this many; an image counts as linked with at
  // least min_links over all its pairs.
  int min_pair_links = 5;
  int min_links = 15;

  // Development: when set, each pair's scaled terrestrial image and synthetic view are written
  // side by side as pair_<terrestrial>_<aerial>.png into this existing folder.
  std::filesystem::path debug_dir;

  absl::Status Check() const;  // names the field and the rule it breaks
};

struct CrossMatchInputs {
  const api::Block& block;             // images, sensors (platform), masks
  std::filesystem::path dataset_dir;   // block.json's folder: images and masks are read from here
  std::vector<Intrinsics> intrinsics;  // per Block::sensors index (adjusted)
  std::vector<Pose> poses;             // per Block::images index, current estimate, local frame
  std::vector<bool> usable;            // per image: registered in its own block
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // local frame = block CRS − origin
  std::vector<Eigen::Vector3d> aerial_points;        // sparse aerial cloud, local frame, metres
  // The terrestrial block's tie points (local frame, off by that block's error): the ground of
  // the DSM's streets.
  std::vector<Eigen::Vector3d> terrestrial_points;
  // Per Block::images index, the keypoints in the terrestrial block's tie points (empty = none
  // known): extra seeds of the guided matching (CrossMatchOptions::seed_tracked_keypoints).
  std::vector<std::vector<uint32_t>> tracked_keypoints;
  // (terrestrial image, aerial image) pairs to try; empty = chosen by RunCrossMatch.
  std::vector<std::pair<int, int>> candidates;
};

struct CrossImageLinks {
  int image = 0;          // Block::images index of the terrestrial image
  int links = 0;          // kept links over all its aerial images
  int aerial_images = 0;  // aerial images with ≥ min_pair_links links
  int synthetic_views = 0;
  std::string reason;  // why it has no links, "" otherwise
};

struct CrossMatchSummary {
  int terrestrial_images = 0;  // usable terrestrial images tried
  int linked_images = 0;       // of those, with ≥ min_links links
  int synthetic_views = 0;     // rendered
  double median_links = 0;     // over terrestrial_images
  int total_links = 0;
  std::vector<CrossImageLinks> images;
  double seconds = 0;
  nlohmann::json ToJson() const;
};

// Appends kCross pairs (image_a = terrestrial, image_b = aerial) to `out`, and to `features` the
// aerial keypoints the links use (all-zero descriptor) and terrestrial keypoints where no existing
// one was near. InvalidArgument when the inputs' sizes disagree with the block; an image that
// cannot be read is a per-image reason, not an error.
absl::StatusOr<CrossMatchSummary> RunCrossMatch(const CrossMatchOptions& options,
                                                const CrossMatchInputs& inputs,
                                                std::vector<ImageFeatures>& features,
                                                std::vector<PairMatches>& out, Progress& progress);

}  // namespace citymesh::sfm::cross
