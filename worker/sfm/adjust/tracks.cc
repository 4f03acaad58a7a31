#include "worker/sfm/adjust/tracks.h"

#include <algorithm>
#include <numeric>
#include <unordered_map>

#include "absl/strings/str_cat.h"

namespace citymesh::sfm {
namespace {

class UnionFind {
 public:
  int Add() {
    parent_.push_back(static_cast<int>(parent_.size()));
    return parent_.back();
  }
  int Find(int x) {
    while (parent_[x] != x) {
      parent_[x] = parent_[parent_[x]];  // path halving keeps chains short
      x = parent_[x];
    }
    return x;
  }
  void Union(int a, int b) {
    a = Find(a), b = Find(b);
    if (a != b) parent_[std::max(a, b)] = std::min(a, b);
  }

 private:
  std::vector<int> parent_;
};

uint64_t Key(int image, uint32_t feature) {
  return (static_cast<uint64_t>(static_cast<uint32_t>(image)) << 32) | feature;
}

}  // namespace

absl::Status TrackOptions::Check() const {
  if (min_length < 2) return absl::InvalidArgumentError("min_length: must be at least 2");
  if (min_pair_matches < 0) {
    return absl::InvalidArgumentError("min_pair_matches: must not be negative");
  }
  return absl::OkStatus();
}

nlohmann::json TrackSummary::ToJson() const {
  return {{"pairs_used", pairs_used},
          {"pairs_ignored", pairs_ignored},
          {"matches", matches},
          {"tracks", tracks},
          {"conflicting_tracks", conflicting_tracks},
          {"dropped_conflicting", dropped_conflicting},
          {"dropped_short", dropped_short},
          {"elements", elements},
          {"mean_length", mean_length}};
}

absl::StatusOr<std::vector<Track>> BuildTracks(const TrackOptions& options,
                                               const std::vector<PairMatches>& pairs,
                                               int num_images, TrackSummary* summary) {
  if (absl::Status status = options.Check(); !status.ok()) return status;
  TrackSummary local;
  TrackSummary& s = summary ? *summary : local;
  s = TrackSummary();

  UnionFind sets;
  std::unordered_map<uint64_t, int> node_of;
  std::vector<TrackElement> element_of;  // node → element
  auto node = [&](int image, uint32_t feature) {
    auto [it, inserted] = node_of.try_emplace(Key(image, feature), 0);
    if (inserted) {
      it->second = sets.Add();
      element_of.push_back({image, feature});
    }
    return it->second;
  };
  for (size_t p = 0; p < pairs.size(); ++p) {
    const PairMatches& pair = pairs[p];
    if (pair.image_a < 0 || pair.image_a >= num_images || pair.image_b < 0 ||
        pair.image_b >= num_images || pair.image_a == pair.image_b) {
      return absl::InvalidArgumentError(absl::StrCat("pair ", p, ": images ", pair.image_a, " and ",
                                                     pair.image_b, " invalid for a block of ",
                                                     num_images, " images"));
    }
    if (static_cast<int>(pair.matches.size()) < options.min_pair_matches) {
      ++s.pairs_ignored;
      continue;
    }
    ++s.pairs_used;
    for (const FeatureMatch& m : pair.matches) {
      ++s.matches;
      sets.Union(node(pair.image_a, m.feature_a), node(pair.image_b, m.feature_b));
    }
  }

  std::unordered_map<int, std::vector<TrackElement>> by_root;
  for (size_t n = 0; n < element_of.size(); ++n) {
    by_root[sets.Find(static_cast<int>(n))].push_back(element_of[n]);
  }
  std::vector<Track> tracks;
  for (auto& [root, elements] : by_root) {
    std::sort(elements.begin(), elements.end(), [](const TrackElement& a, const TrackElement& b) {
      return a.image != b.image ? a.image < b.image : a.feature < b.feature;
    });
    // Images appearing more than once are the conflicts.
    Track kept;
    bool conflict = false;
    for (size_t i = 0; i < elements.size();) {
      size_t j = i;
      while (j < elements.size() && elements[j].image == elements[i].image) ++j;
      if (j - i == 1) {
        kept.push_back(elements[i]);
      } else {
        conflict = true;
      }
      i = j;
    }
    if (conflict) {
      ++s.conflicting_tracks;
      if (options.conflict_policy == TrackConflictPolicy::kDropTrack) {
        ++s.dropped_conflicting;
        continue;
      }
    }
    if (static_cast<int>(kept.size()) < options.min_length) {
      ++s.dropped_short;
      continue;
    }
    tracks.push_back(std::move(kept));
  }
  std::sort(tracks.begin(), tracks.end(), [](const Track& a, const Track& b) {
    return a.front().image != b.front().image ? a.front().image < b.front().image
                                              : a.front().feature < b.front().feature;
  });
  s.tracks = tracks.size();
  for (const Track& t : tracks) s.elements += t.size();
  s.mean_length = tracks.empty() ? 0.0 : static_cast<double>(s.elements) / tracks.size();
  return tracks;
}

absl::StatusOr<std::vector<std::vector<Observation>>> ObservationsFromTracks(
    const std::vector<Track>& tracks, const std::vector<ImageFeatures>& features) {
  std::vector<std::vector<Observation>> out;
  out.reserve(tracks.size());
  for (size_t t = 0; t < tracks.size(); ++t) {
    std::vector<Observation> obs;
    obs.reserve(tracks[t].size());
    for (const TrackElement& e : tracks[t]) {
      if (e.image < 0 || e.image >= static_cast<int>(features.size()) ||
          e.feature >= features[e.image].size()) {
        return absl::InvalidArgumentError(absl::StrCat("track ", t, ": feature ", e.feature,
                                                       " of image ", e.image, " does not exist"));
      }
      obs.push_back({e.image, e.feature, features[e.image].xy(e.feature)});
    }
    out.push_back(std::move(obs));
  }
  return out;
}

}  // namespace citymesh::sfm
