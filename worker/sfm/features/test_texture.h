// Test helper shared by the SfM tests: band-limited random texture (noise blurred at several
// scales and summed), so that SIFT finds blobs everywhere and matches are unambiguous.
#pragma once

#include <initializer_list>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

namespace citymesh::sfm::testing {

inline cv::Mat Texture(int width, int height, int seed,
                       std::initializer_list<double> sigmas = {1.5, 4.0, 10.0}) {
  cv::RNG rng(seed);
  cv::Mat sum(height, width, CV_32F, cv::Scalar(0));
  for (double sigma : sigmas) {
    cv::Mat noise(height, width, CV_32F);
    rng.fill(noise, cv::RNG::NORMAL, 0, 1);
    cv::GaussianBlur(noise, noise, cv::Size(), sigma);
    cv::normalize(noise, noise, 0, 1, cv::NORM_MINMAX);
    sum += noise;
  }
  cv::Mat out;
  cv::normalize(sum, sum, 0, 255, cv::NORM_MINMAX);
  sum.convertTo(out, CV_8U);
  return out;
}

}  // namespace citymesh::sfm::testing
