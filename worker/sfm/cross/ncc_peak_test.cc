#include "worker/sfm/cross/ncc_peak.h"

#include <gtest/gtest.h>

#include <array>
#include <cmath>

namespace citymesh::sfm::cross {
namespace {

// A score map with Gaussian bumps (centre x, y, height, σ) on a floor of 0.
cv::Mat Bumps(std::initializer_list<std::array<double, 4>> bumps, int size = 33) {
  cv::Mat score(size, size, CV_32F, cv::Scalar(0));
  for (int y = 0; y < size; ++y) {
    for (int x = 0; x < size; ++x) {
      double v = 0;
      for (const auto& [cx, cy, h, s] : bumps) {
        v = std::max(v, h * std::exp(-((x - cx) * (x - cx) + (y - cy) * (y - cy)) / (2 * s * s)));
      }
      score.at<float>(y, x) = static_cast<float>(v);
    }
  }
  return score;
}

TEST(FindNccPeak, AcceptsABroadSinglePeakAtSubPixel) {
  // σ 7 px, as broad as the NCC of the soft, 2.5× oversampled synthetic views gets: 2.2 px from
  // the top the score is still 0.865, within 0.05 of it. The rule before counted every position
  // outside 2 px as a rival and rejected this peak.
  const cv::Mat score = Bumps({{{16.3, 12.0, 0.9, 7.0}}});
  const auto peak = FindNccPeak(score, {});
  ASSERT_TRUE(peak.has_value());
  EXPECT_NEAR(peak->position.x, 16.3, 0.15);
  EXPECT_NEAR(peak->position.y, 12.0, 0.15);
  EXPECT_NEAR(peak->score, 0.9, 0.01);
  NccPeakOptions strict;
  strict.rivals_are_local_maxima = false;
  EXPECT_FALSE(FindNccPeak(score, strict).has_value()) << "the stricter rule rejects it";
}

TEST(FindNccPeak, RejectsARepeatedPattern) {
  const cv::Mat score = Bumps({{{8, 16, 0.9, 1.5}}, {{24, 16, 0.88, 1.5}}});
  EXPECT_FALSE(FindNccPeak(score, {}).has_value());
  // A clearly weaker second peak is fine.
  const cv::Mat weaker = Bumps({{{8, 16, 0.9, 1.5}}, {{24, 16, 0.7, 1.5}}});
  const auto peak = FindNccPeak(weaker, {});
  ASSERT_TRUE(peak.has_value());
  EXPECT_NEAR(peak->position.x, 8, 0.1);
}

TEST(FindNccPeak, RejectsWeakBorderAndUnscoredNeighbours) {
  EXPECT_FALSE(FindNccPeak(Bumps({{{16, 16, 0.4, 2}}}), {}).has_value()) << "under min_ncc";
  EXPECT_FALSE(FindNccPeak(Bumps({{{0, 16, 0.9, 2}}}), {}).has_value()) << "on the border";
  cv::Mat score = Bumps({{{16, 16, 0.9, 2}}});
  score.colRange(17, 33).setTo(kNotScored);
  EXPECT_FALSE(FindNccPeak(score, {}).has_value()) << "no sub-pixel fit beside unscored";
  cv::Mat far = Bumps({{{10, 16, 0.9, 2}}});
  far.colRange(20, 33).setTo(kNotScored);
  EXPECT_TRUE(FindNccPeak(far, {}).has_value()) << "unscored positions are not peaks";
  EXPECT_FALSE(FindNccPeak(cv::Mat(), {}).has_value());
}

}  // namespace
}  // namespace citymesh::sfm::cross
