// The `match` stage (DESIGN.md §3, paper 2.3): candidate pairs from the initial EO (pairs.h),
// matched within the aerial and within the terrestrial block (match_pair.h), in parallel over
// pairs. Writes output_dir/matches.bin (model/matches_io.h) and output_dir/match_pairs.json (every
// candidate pair with its kind and overlap score, for the cross-platform matcher and for users).
// Aerial↔terrestrial pairs are only tried with plain matching when try_cross_pairs is set, to
// measure what generic matching achieves there (the paper: little); their matches go to
// matches.bin only with keep_cross_matches.
#pragma once

#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"
#include "worker/sfm/matching/match_pair.h"
#include "worker/sfm/matching/pairs.h"

namespace citymesh::sfm {

struct MatchOptions {
  PairSelectionOptions pairs;
  PairMatchingOptions matching;
  // Check every verified model against the relative orientation of the initial EO
  // (RelativePosePrior): rotation within max(prior_min_rotation_deg, prior_sigmas × the combined
  // rotation σ of the two images); baseline direction within atan(prior_sigmas × combined centre σ
  // / baseline) + prior_min_direction_deg, checked only when the baseline exceeds prior_sigmas ×
  // the combined centre σ.
  // Off by default: on tiny7 it rejected more good pairs than bad ones (planar and zero-baseline
  // rig pairs give a model whose rotation is off although the matches are right).
  bool use_pose_prior = false;
  double prior_sigmas = 3.0;
  double prior_min_rotation_deg = 1.0;
  double prior_min_direction_deg = 3.0;
  bool try_cross_pairs = false;
  bool keep_cross_matches = false;
  int max_parallel_pairs = 0;   // 0 = TBB's choice
  int max_listed_images = 200;  // bound of the lists in the summary (counts stay exact)

  absl::Status Check() const;
};

struct MatchInputs {
  const api::Block* block = nullptr;
  // Holds features/<image file>.sift for every image (the features stage's output folder).
  std::filesystem::path features_dir;
  std::filesystem::path output_dir;
};

struct KindSummary {
  int candidate_pairs = 0;
  int matched_pairs = 0;         // pairs tried
  int verified_pairs = 0;        // with ≥ min_inliers verified matches
  int rotation_pairs = 0;        // verified by the homography (pure rotation)
  int prior_rejected_pairs = 0;  // dropped: every model disagreed with the initial EO
  int inliers_median = 0;        // over verified pairs
  int64_t inliers = 0;
  // Pairs tried and left without matches, by the verification's reason (PairMatchReport::dropped,
  // e.g. "too few putative matches"), so a block whose pairs fail shows at which step.
  std::map<std::string, int> dropped_by_reason;
};

struct MatchSummary {
  int images = 0;
  std::map<std::string, KindSummary> per_kind;  // "aerial" / "terrestrial" / "cross"
  // Images with no verified pair within their own block (aerial–aerial or terrestrial–
  // terrestrial), by file; at most max_listed_images, the count exact.
  int images_without_pair = 0;
  std::vector<std::string> images_without_pair_files;
  double seconds = 0;
  nlohmann::json ToJson() const;
};

absl::StatusOr<MatchSummary> RunMatch(const MatchOptions& options, const MatchInputs& inputs,
                                      Progress& progress);

}  // namespace citymesh::sfm
