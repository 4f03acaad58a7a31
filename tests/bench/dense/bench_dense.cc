// citymesh-bench-dense: prints one JSON line comparing our SGM with OpenCV's StereoSGBM on
// Middlebury Aloe (tests/bench/dense/middlebury.h). Exit code 1 on error.
#include <cstdio>
#include <iostream>

#include "CLI/CLI.hpp"
#include "opencv2/imgcodecs.hpp"
#include "tests/bench/dense/middlebury.h"

int main(int argc, char** argv) {
  CLI::App app{"Dense matching benchmark: our SGM vs OpenCV StereoSGBM on Middlebury Aloe"};
  citymesh::dense::bench::MiddleburyOptions options;
  std::string data = "../shared/data/middlebury-aloe";
  app.add_option("--data", data, "folder with aloeL.jpg, aloeR.jpg, aloeGT.png");
  app.add_option("--downsample", options.downsample, "1 = full size, 2 = half size");
  bool no_opencv = false;
  app.add_flag("--no-opencv", no_opencv, "skip the OpenCV baseline");
  // Tuning knobs of our matcher, so parameter studies need no rebuild.
  auto& s = options.sgm;
  app.add_option("--p1", s.p1);
  app.add_option("--p2", s.p2);
  app.add_option("--p2-gradient-scale", s.p2_gradient_scale);
  app.add_option("--gradient-weight", s.gradient_weight);
  app.add_option("--uniqueness", s.uniqueness_ratio);
  app.add_option("--paths", s.num_paths);
  app.add_option("--speckle-window", s.speckle_window_px);
  app.add_option("--median", s.median_size_px);
  app.add_option("--census-width", s.census_width);
  app.add_option("--census-height", s.census_height);
  app.add_option("--fill", s.fill_holes);
  app.add_option("--sigma-scale", s.sigma_scale);
  app.add_option("--sigma-floor", s.sigma_floor_px);
  int lr = 1;
  app.add_option("--lr-max-diff", lr);
  app.add_option("--prefilter", s.prefilter_sigma_px);
  // Any rectified pair without ground truth: prints the valid share, writes the disparity.
  std::string left_file, right_file, disparity_png;
  app.add_option("--left", left_file);
  app.add_option("--right", right_file);
  app.add_option("--num-disparities", s.num_disparities);
  app.add_option("--disparity-png", disparity_png);
  CLI11_PARSE(app, argc, argv);
  s.lr_max_diff_px = lr;
  if (!left_file.empty()) {
    const cv::Mat l = cv::imread(left_file, cv::IMREAD_GRAYSCALE);
    const cv::Mat r = cv::imread(right_file, cv::IMREAD_GRAYSCALE);
    cv::Mat lm = l > 0, rm = r > 0;  // black = outside the rectified image
    auto res = citymesh::dense::ComputeSgm(s, l, r, lm, rm);
    if (!res.ok()) {
      std::cerr << res.status() << "\n";
      return 1;
    }
    std::cout << "{\"valid_fraction\":" << res->valid_fraction << ",\"seconds\":" << res->seconds
              << "}" << std::endl;
    if (!disparity_png.empty()) {
      cv::Mat d8;
      res->disparity.convertTo(d8, CV_8U, 255.0 / s.num_disparities);
      cv::imwrite(disparity_png, d8);
    }
    return 0;
  }
  options.data_dir = data;
  options.run_opencv = !no_opencv;
  auto result = citymesh::dense::bench::RunMiddlebury(options);
  if (!result.ok()) {
    std::cerr << result.status() << "\n";
    return 1;
  }
  std::cout << result->dump() << std::endl;
  return 0;
}
