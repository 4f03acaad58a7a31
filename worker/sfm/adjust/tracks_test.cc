#include "worker/sfm/adjust/tracks.h"

#include <gtest/gtest.h>

namespace citymesh::sfm {
namespace {

PairMatches Pair(int a, int b, std::vector<FeatureMatch> matches) {
  PairMatches p;
  p.image_a = a, p.image_b = b;
  p.matches = std::move(matches);
  return p;
}

TEST(TracksTest, ChainsOfPairMatchesMergeIntoOneTrack) {
  // 0:5 – 1:7 – 2:9 – 3:1 and a separate 0:6 – 1:8.
  const std::vector<PairMatches> pairs = {Pair(0, 1, {{5, 7}, {6, 8}}), Pair(1, 2, {{7, 9}}),
                                          Pair(3, 2, {{1, 9}})};
  TrackSummary summary;
  const auto tracks = BuildTracks(TrackOptions(), pairs, 4, &summary);
  ASSERT_TRUE(tracks.ok()) << tracks.status();
  ASSERT_EQ(tracks->size(), 2u);
  EXPECT_EQ((*tracks)[0], (Track{{0, 5}, {1, 7}, {2, 9}, {3, 1}}));
  EXPECT_EQ((*tracks)[1], (Track{{0, 6}, {1, 8}}));
  EXPECT_EQ(summary.tracks, 2u);
  EXPECT_EQ(summary.elements, 6u);
  EXPECT_DOUBLE_EQ(summary.mean_length, 3.0);
  EXPECT_EQ(summary.conflicting_tracks, 0u);
}

TEST(TracksTest, ConflictingFeaturesInOneImageArePrunedOrDropped) {
  // 0:1 – 1:1 – 2:1 – 0:2: image 0 is reached with features 1 and 2 (a wrong match somewhere).
  const std::vector<PairMatches> pairs = {Pair(0, 1, {{1, 1}}), Pair(1, 2, {{1, 1}}),
                                          Pair(2, 0, {{1, 2}}), Pair(3, 4, {{0, 0}})};
  TrackOptions prune;
  TrackSummary summary;
  auto tracks = BuildTracks(prune, pairs, 5, &summary);
  ASSERT_TRUE(tracks.ok());
  ASSERT_EQ(tracks->size(), 2u);
  EXPECT_EQ((*tracks)[0], (Track{{1, 1}, {2, 1}}));  // image 0 removed, the rest kept
  EXPECT_EQ(summary.conflicting_tracks, 1u);
  EXPECT_EQ(summary.dropped_conflicting, 0u);

  TrackOptions drop;
  drop.conflict_policy = TrackConflictPolicy::kDropTrack;
  tracks = BuildTracks(drop, pairs, 5, &summary);
  ASSERT_TRUE(tracks.ok());
  ASSERT_EQ(tracks->size(), 1u);
  EXPECT_EQ((*tracks)[0], (Track{{3, 0}, {4, 0}}));
  EXPECT_EQ(summary.dropped_conflicting, 1u);
}

TEST(TracksTest, PruningBelowTheMinimumLengthDropsTheTrack) {
  // 0:1 – 1:1 – 0:2: after removing image 0 only one element remains.
  const std::vector<PairMatches> pairs = {Pair(0, 1, {{1, 1}}), Pair(1, 0, {{1, 2}})};
  TrackSummary summary;
  const auto tracks = BuildTracks(TrackOptions(), pairs, 2, &summary);
  ASSERT_TRUE(tracks.ok());
  EXPECT_TRUE(tracks->empty());
  EXPECT_EQ(summary.dropped_short, 1u);
}

TEST(TracksTest, MinimumLengthAndWeakPairs) {
  const std::vector<PairMatches> pairs = {Pair(0, 1, {{0, 0}, {1, 1}}), Pair(1, 2, {{0, 0}}),
                                          Pair(2, 3, {{5, 5}})};
  TrackOptions options;
  options.min_length = 3;
  auto tracks = BuildTracks(options, pairs, 4);
  ASSERT_TRUE(tracks.ok());
  ASSERT_EQ(tracks->size(), 1u);
  EXPECT_EQ((*tracks)[0].size(), 3u);

  options.min_length = 2;
  options.min_pair_matches = 2;  // only the first pair counts
  TrackSummary summary;
  tracks = BuildTracks(options, pairs, 4, &summary);
  ASSERT_TRUE(tracks.ok());
  EXPECT_EQ(tracks->size(), 2u);
  EXPECT_EQ(summary.pairs_ignored, 2u);
}

TEST(TracksTest, BadInputIsRejected) {
  EXPECT_FALSE(BuildTracks(TrackOptions(), {Pair(0, 4, {{0, 0}})}, 4).ok());
  EXPECT_FALSE(BuildTracks(TrackOptions(), {Pair(1, 1, {{0, 0}})}, 4).ok());
  TrackOptions options;
  options.min_length = 1;
  EXPECT_NE(options.Check().message().find("min_length"), std::string::npos);

  std::vector<ImageFeatures> features(2);
  features[0].keypoints = {{10.5f, 20.5f}};
  features[1].keypoints = {{1.f, 2.f}, {3.f, 4.f}};
  auto obs = ObservationsFromTracks({{{0, 0}, {1, 1}}}, features);
  ASSERT_TRUE(obs.ok());
  EXPECT_EQ((*obs)[0][1].uv_px, Eigen::Vector2d(3, 4));
  EXPECT_EQ((*obs)[0][1].feature, 1u);
  EXPECT_FALSE(ObservationsFromTracks({{{0, 0}, {1, 2}}}, features).ok());
}

}  // namespace
}  // namespace citymesh::sfm
