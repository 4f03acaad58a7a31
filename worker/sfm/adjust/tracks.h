// Tracks: the (image, feature) measurements of one scene point, built from the verified pair
// matches by union-find. A track that reaches two different features of one image is
// inconsistent (a wrong match somewhere along the chain); it is dropped or pruned per options.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "worker/sfm/adjust/reconstruction.h"
#include "worker/sfm/model/features_io.h"
#include "worker/sfm/model/matches_io.h"

namespace citymesh::sfm {

struct TrackElement {
  int image = -1;  // index into Block::images
  uint32_t feature = 0;
  bool operator==(const TrackElement&) const = default;
};
using Track = std::vector<TrackElement>;  // sorted by image

enum class TrackConflictPolicy {
  kDropTrack,              // the whole track goes: safest when matches are plentiful
  kDropConflictingImages,  // only the images seen with ≥ 2 features go; the rest is kept
};

struct TrackOptions {
  int min_length = 2;  // images per track after conflict handling; ≥ 2
  TrackConflictPolicy conflict_policy = TrackConflictPolicy::kDropConflictingImages;
  // Pairs with fewer verified matches are ignored: a handful of matches surviving verification
  // is more often a repeated structure than a real overlap.
  int min_pair_matches = 0;
  absl::Status Check() const;
};

struct TrackSummary {
  size_t pairs_used = 0, pairs_ignored = 0;
  size_t matches = 0;
  size_t tracks = 0;               // kept
  size_t conflicting_tracks = 0;   // tracks that reached one image with two features
  size_t dropped_conflicting = 0;  // of those, dropped entirely
  size_t dropped_short = 0;        // shorter than min_length after conflict handling
  size_t elements = 0;             // observations in kept tracks
  double mean_length = 0;
  nlohmann::json ToJson() const;
};

// `num_images` bounds the image indices (InvalidArgument naming the pair otherwise). Tracks come
// out in a deterministic order (by their smallest element).
absl::StatusOr<std::vector<Track>> BuildTracks(const TrackOptions& options,
                                               const std::vector<PairMatches>& pairs,
                                               int num_images, TrackSummary* summary = nullptr);

// Pixel observations of tracks from the images' features (features[i] of Block::images[i]).
// InvalidArgument when a feature index is out of range.
absl::StatusOr<std::vector<std::vector<Observation>>> ObservationsFromTracks(
    const std::vector<Track>& tracks, const std::vector<ImageFeatures>& features);

}  // namespace citymesh::sfm
