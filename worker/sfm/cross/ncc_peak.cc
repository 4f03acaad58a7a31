#include "worker/sfm/cross/ncc_peak.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

namespace citymesh::sfm::cross {
double ParabolaOffset(double left, double centre, double right) {
  const double denom = left - 2 * centre + right;
  if (std::abs(denom) < 1e-12) return 0;
  return std::clamp(0.5 * (left - right) / denom, -0.5, 0.5);
}

std::optional<NccPeak> FindNccPeak(const cv::Mat& score, const NccPeakOptions& options) {
  if (score.empty() || score.type() != CV_32F || score.cols < 3 || score.rows < 3) {
    return std::nullopt;
  }
  double best;
  cv::Point loc;
  cv::minMaxLoc(score, nullptr, &best, nullptr, &loc);
  if (best < options.min_ncc || loc.x == 0 || loc.y == 0 || loc.x == score.cols - 1 ||
      loc.y == score.rows - 1) {
    return std::nullopt;
  }
  const float left = score.at<float>(loc.y, loc.x - 1), right = score.at<float>(loc.y, loc.x + 1);
  const float up = score.at<float>(loc.y - 1, loc.x), down = score.at<float>(loc.y + 1, loc.x);
  if (left == kNotScored || right == kNotScored || up == kNotScored || down == kNotScored) {
    return std::nullopt;
  }
  cv::Mat others;
  if (options.rivals_are_local_maxima) {
    cv::Mat dilated;
    cv::dilate(score, dilated, cv::Mat());
    others = cv::Mat(score.size(), CV_32F, cv::Scalar(kNotScored));
    score.copyTo(others, score >= dilated);
  } else {
    others = score.clone();
  }
  cv::circle(others, loc, options.own_radius_px, cv::Scalar(kNotScored), cv::FILLED);
  double second;
  cv::minMaxLoc(others, nullptr, &second);
  if (second > best - options.uniqueness) return std::nullopt;
  return NccPeak{.position = {loc.x + ParabolaOffset(left, best, right),
                              loc.y + ParabolaOffset(up, best, down)},
                 .score = best};
}

}  // namespace citymesh::sfm::cross
