#include "tests/bench/dense/middlebury.h"

#include <chrono>
#include <cmath>
#include <string>

#include "absl/strings/str_cat.h"
#include "opencv2/calib3d.hpp"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace citymesh::dense::bench {
namespace {

struct Score {
  double bad1_all = 0, bad2_all = 0, bad2_valid = 0, density = 0;
};

// `disp` CV_32F, invalid < 0. `gt` CV_32F, unknown = 0.
Score Evaluate(const cv::Mat& disp, const cv::Mat& gt) {
  long known = 0, valid = 0, bad1 = 0, bad2 = 0, bad2_valid = 0;
  for (int y = 0; y < gt.rows; ++y) {
    for (int x = 0; x < gt.cols; ++x) {
      const float g = gt.at<float>(y, x);
      if (g <= 0) continue;
      ++known;
      const float d = disp.at<float>(y, x);
      if (!(d >= 0)) {
        ++bad1;
        ++bad2;
        continue;
      }
      ++valid;
      const double e = std::abs(d - g);
      if (e > 1.0) ++bad1;
      if (e > 2.0) {
        ++bad2;
        ++bad2_valid;
      }
    }
  }
  Score s;
  if (known == 0) return s;
  s.bad1_all = double(bad1) / known;
  s.bad2_all = double(bad2) / known;
  s.bad2_valid = valid > 0 ? double(bad2_valid) / valid : 1.0;
  s.density = double(valid) / known;
  return s;
}

nlohmann::json ToJson(const Score& s, double seconds) {
  auto r = [](double v) { return std::round(v * 10000) / 10000; };
  return {{"bad1_all", r(s.bad1_all)},
          {"bad2_all", r(s.bad2_all)},
          {"bad2_valid", r(s.bad2_valid)},
          {"density", r(s.density)},
          {"seconds", std::round(seconds * 100) / 100}};
}

}  // namespace

absl::StatusOr<nlohmann::json> RunMiddlebury(const MiddleburyOptions& options) {
  if (options.downsample != 1 && options.downsample != 2) {
    return absl::InvalidArgumentError("downsample: must be 1 or 2");
  }
  const auto dir = options.data_dir;
  cv::Mat left = cv::imread((dir / "aloeL.jpg").string(), cv::IMREAD_COLOR);
  cv::Mat right = cv::imread((dir / "aloeR.jpg").string(), cv::IMREAD_COLOR);
  cv::Mat gt8 = cv::imread((dir / "aloeGT.png").string(), cv::IMREAD_GRAYSCALE);
  if (left.empty() || right.empty() || gt8.empty()) {
    return absl::NotFoundError(
        absl::StrCat(dir.string(), ": cannot read aloeL.jpg, aloeR.jpg or aloeGT.png"));
  }
  cv::Mat gt;
  gt8.convertTo(gt, CV_32F);
  const int ds = options.downsample;
  if (ds == 2) {
    cv::resize(left, left, cv::Size(), 0.5, 0.5, cv::INTER_AREA);
    cv::resize(right, right, cv::Size(), 0.5, 0.5, cv::INTER_AREA);
    cv::resize(gt, gt, left.size(), 0, 0, cv::INTER_NEAREST);
    gt *= 0.5;
  }
  const int num_d = 256 / ds;
  nlohmann::json out = {{"bench", "dense/middlebury-aloe"},
                        {"data", dir.string()},
                        {"downsample", ds},
                        {"width", left.cols},
                        {"height", left.rows},
                        {"num_disparities", num_d}};

  // Ours.
  SgmOptions sgm = options.sgm;
  sgm.num_disparities = num_d;
  sgm.min_disparity_px = 0;
  cv::Mat lg, rg;
  cv::cvtColor(left, lg, cv::COLOR_BGR2GRAY);
  cv::cvtColor(right, rg, cv::COLOR_BGR2GRAY);
  absl::StatusOr<SgmResult> ours;
  try {
    ours = ComputeSgm(sgm, lg, rg);
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat("OpenCV: ", e.what()));
  }
  if (!ours.ok()) return ours.status();
  const cv::Mat& final_disp = sgm.fill_holes ? ours->filled_disparity : ours->disparity;
  const Score so = Evaluate(final_disp, gt);
  const Score su = Evaluate(ours->disparity, gt);
  nlohmann::json oj = ToJson(so, ours->seconds);
  oj["bad2_all_unfilled"] = std::round(su.bad2_all * 10000) / 10000;
  oj["density_unfilled"] = std::round(su.density * 10000) / 10000;
  oj["bad2_valid_unfilled"] = std::round(su.bad2_valid * 10000) / 10000;
  long covered = 0, valid = 0;
  for (int y = 0; y < gt.rows; ++y) {
    for (int x = 0; x < gt.cols; ++x) {
      const float g = gt.at<float>(y, x), d = ours->disparity.at<float>(y, x);
      if (g <= 0 || d < 0) continue;
      ++valid;
      if (std::abs(d - g) <= ours->sigma_px.at<float>(y, x)) ++covered;
    }
  }
  oj["sigma_coverage"] = valid > 0 ? std::round(10000.0 * covered / valid) / 10000 : 0.0;
  out["ours"] = oj;

  if (options.run_opencv) {
    const int block = 5, cn = left.channels();
    cv::Ptr<cv::StereoSGBM> sgbm =
        cv::StereoSGBM::create(0, num_d, block, 8 * cn * block * block, 32 * cn * block * block);
    sgbm->setMode(cv::StereoSGBM::MODE_HH);
    cv::Mat d16, dcv;
    const auto t0 = std::chrono::steady_clock::now();
    try {
      sgbm->compute(left, right, d16);
    } catch (const cv::Exception& e) {
      return absl::InternalError(absl::StrCat("OpenCV: ", e.what()));
    }
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    d16.convertTo(dcv, CV_32F, 1.0 / 16);
    // OpenCV marks invalid pixels with (minDisparity − 1) · 16, i.e. −1 here.
    const Score sc = Evaluate(dcv, gt);
    out["opencv"] = ToJson(sc, seconds);
    out["ratio_bad2_ours_over_opencv"] =
        sc.bad2_all > 0 ? std::round(so.bad2_all / sc.bad2_all * 10000) / 10000 : 0.0;
  }
  return out;
}

}  // namespace citymesh::dense::bench
