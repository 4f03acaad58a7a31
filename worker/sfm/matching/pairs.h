// Candidate image pairs from the initial exterior orientation (DESIGN.md §3 stage match, paper
// 2.3): no exhaustive matching. Every image gets a coarse "footprint": points along a grid of its
// view rays at plausible depths (aerial: between an assumed roof level and the ground height;
// terrestrial: 2–40 m, cut at the ground). Candidates are the images whose footprints are near
// (spatial grid on the footprint centres), scored by how many footprint points each camera sees of
// the other's, and each image keeps a bounded number of the best, so pairs grow linearly with the
// images.
#pragma once

#include <optional>
#include <vector>

#include "absl/status/status.h"
#include "api/block.h"
#include "worker/sfm/model/matches_io.h"

namespace citymesh::sfm {

struct PairSelectionOptions {
  // Pairs per image within the aerial / the terrestrial (MMS + backpack) block. An image exceeds
  // this only by the pairs added for images that would otherwise have fewer than
  // min_pairs_per_image, and by at most min_pairs_per_image.
  int max_aerial_pairs_per_image = 20;
  int max_terrestrial_pairs_per_image = 16;
  // Aerial images per terrestrial image (kCross), and terrestrial images per aerial image.
  int max_cross_pairs_per_terrestrial_image = 5;
  int max_cross_pairs_per_aerial_image = 40;
  int min_pairs_per_image = 4;
  // Overlap candidates examined per image (nearest footprint centres first); bounds the work per
  // image on dense blocks.
  int max_candidates_per_image = 80;
  double min_overlap = 0.05;  // score below which a pair is no candidate (0..1)
  // Within a block, pairs whose viewing directions differ by more than this are dropped: SIFT
  // does not match across such view changes, and opposite-facing street cameras see different
  // façades although their frusta cross.
  double max_view_angle_deg = 75.0;
  // Ground height in the block CRS. Unset: the median terrestrial camera height minus
  // terrestrial_rig_height_m, else the lower quartile of the GCP heights, else 100 m below the
  // lowest aerial camera.
  std::optional<double> ground_height_m;
  double terrestrial_rig_height_m = 2.3;
  // Aerial footprint points are taken at ground, ground + roof/2 and ground + roof height, so
  // oblique views of façades and roofs overlap as well as their ground footprints.
  double roof_height_m = 30.0;
  double terrestrial_min_depth_m = 2.0;
  double terrestrial_max_depth_m = 40.0;
  int rays_per_axis = 9;  // footprint rays on a rays_per_axis² grid over the image

  absl::Status Check() const;
};

struct CandidatePair {
  int image_a = 0, image_b = 0;  // indices into Block::images, image_a < image_b
  PairKind kind = PairKind::kAerial;
  // Within a block: mean of the fractions of each image's footprint points the other sees, times
  // (1 + cos view angle)/2. kCross: the fraction of the terrestrial footprint the aerial image
  // sees, times the same angle factor (obliques facing the façade score highest).
  double overlap = 0;
  bool operator==(const CandidatePair&) const = default;
};

// Pairs of every kind, sorted by (kind, image_a, image_b). Images of unknown sensors are skipped.
std::vector<CandidatePair> SelectPairs(const api::Block& block,
                                       const PairSelectionOptions& options);

// The ground height SelectPairs uses (options.ground_height_m or the estimate described there).
double GroundHeight(const api::Block& block, const PairSelectionOptions& options);

}  // namespace citymesh::sfm
