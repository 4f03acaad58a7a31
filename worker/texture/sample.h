// Pixel access in the block's pixel convention ((0, 0) = top-left corner of the top-left pixel,
// DESIGN.md §4): OpenCV's pixel (i, j) covers [j, j+1) × [i, i+1).
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <cmath>

#include "opencv2/core.hpp"

namespace citymesh::texture {

// Mask value of the pixel containing `p`: usable when 255 (as in the features and dense stages).
inline bool UsableAt(const cv::Mat& mask, const Eigen::Vector2d& p) {
  const int x = std::clamp(static_cast<int>(std::floor(p.x())), 0, mask.cols - 1);
  const int y = std::clamp(static_cast<int>(std::floor(p.y())), 0, mask.rows - 1);
  return mask.at<uint8_t>(y, x) == 255;
}

// Bilinear RGB in [0, 1] of a BGR 8-bit image at `p` (borders replicated).
inline Eigen::Vector3f SampleRgb(const cv::Mat& bgr, const Eigen::Vector2d& p) {
  const double x = p.x() - 0.5, y = p.y() - 0.5;  // pixel centres at integers
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  const float fx = static_cast<float>(x - x0), fy = static_cast<float>(y - y0);
  Eigen::Vector3f out = Eigen::Vector3f::Zero();
  for (int dy = 0; dy < 2; ++dy) {
    for (int dx = 0; dx < 2; ++dx) {
      const int xi = std::clamp(x0 + dx, 0, bgr.cols - 1);
      const int yi = std::clamp(y0 + dy, 0, bgr.rows - 1);
      const float w = (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy);
      const cv::Vec3b& c = bgr.at<cv::Vec3b>(yi, xi);
      out += w * Eigen::Vector3f(c[2], c[1], c[0]);
    }
  }
  return out / 255.f;
}

}  // namespace citymesh::texture
