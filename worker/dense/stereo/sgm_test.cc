#include "worker/dense/stereo/sgm.h"

#include <cmath>
#include <vector>

#include "gtest/gtest.h"
#include "opencv2/imgproc.hpp"
#include "worker/sfm/features/test_texture.h"

namespace citymesh::dense {
namespace {

using sfm::testing::Texture;

// Fronto-parallel background at disparity 10 and a foreground box at 25: the right image is
// built from the same textures, so the left ground truth is exact.
struct Pair {
  cv::Mat left, right, gt;  // gt CV_32F
};
Pair TwoLayers() {
  const int w = 320, h = 240;
  const cv::Mat bg = Texture(w + 40, h, 1), fg = Texture(w + 40, h, 2);
  const cv::Rect box(140, 70, 90, 100);  // in the left image
  Pair p{cv::Mat(h, w, CV_8U), cv::Mat(h, w, CV_8U), cv::Mat(h, w, CV_32F)};
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const bool in_fg = box.contains({x, y});
      p.left.at<uint8_t>(y, x) = in_fg ? fg.at<uint8_t>(y, x) : bg.at<uint8_t>(y, x);
      p.gt.at<float>(y, x) = in_fg ? 25.f : 10.f;
      // Right pixel xr sees the foreground where xr + 25 falls in the box.
      const bool r_fg = box.contains({x + 25, y});
      p.right.at<uint8_t>(y, x) = r_fg ? fg.at<uint8_t>(y, x + 25) : bg.at<uint8_t>(y, x + 10);
    }
  }
  return p;
}

TEST(Sgm, RecoversTwoLayerDisparities) {
  const Pair p = TwoLayers();
  SgmOptions options;
  options.num_disparities = 48;
  absl::StatusOr<SgmResult> r = ComputeSgm(options, p.left, p.right);
  ASSERT_TRUE(r.ok()) << r.status();
  int checked = 0, good = 0, valid = 0;
  for (int y = 5; y < p.left.rows - 5; ++y) {
    for (int x = 40; x < p.left.cols - 5; ++x) {
      // Skip the band left of the box that the foreground hides in the right image, and the
      // edges of the box (±3 px) where the census window straddles both layers.
      if (y >= 67 && y < 173 && x >= 112 && x < 233) {
        if (!(x >= 143 && x < 227 && y >= 73 && y < 167)) continue;
      }
      ++checked;
      const float d = r->disparity.at<float>(y, x);
      if (d >= 0) {
        ++valid;
        if (std::abs(d - p.gt.at<float>(y, x)) < 0.5) ++good;
      }
    }
  }
  EXPECT_GT(double(valid) / checked, 0.9);
  EXPECT_GT(double(good) / checked, 0.88);
  // σ is positive exactly where the disparity is valid.
  for (int y = 0; y < p.left.rows; ++y) {
    for (int x = 0; x < p.left.cols; ++x) {
      EXPECT_EQ(r->disparity.at<float>(y, x) >= 0, r->sigma_px.at<float>(y, x) > 0);
    }
  }
  // The filled map has no holes outside the image's left border band.
  int holes = 0;
  for (int y = 0; y < p.left.rows; ++y) {
    for (int x = 30; x < p.left.cols; ++x) holes += r->filled_disparity.at<float>(y, x) < 0;
  }
  EXPECT_EQ(holes, 0);
  // The occluded band left of the box is filled with the background (10), not the box (25).
  int background = 0, occluded = 0;
  for (int y = 90; y < 150; ++y) {
    for (int x = 118; x < 136; ++x) {
      ++occluded;
      background += std::abs(r->filled_disparity.at<float>(y, x) - 10.f) < 1.5f;
    }
  }
  EXPECT_GT(double(background) / occluded, 0.8);
}

TEST(Sgm, SubPixelShift) {
  const cv::Mat tex = Texture(300, 200, 3, {2.0, 5.0});
  cv::Mat right;
  const double shift = 7.3;
  // right(x) = left(x + shift): a left pixel x matches x − d with d = shift.
  const cv::Mat m = (cv::Mat_<double>(2, 3) << 1, 0, shift, 0, 1, 0);
  cv::warpAffine(tex, right, m, tex.size(), cv::INTER_CUBIC | cv::WARP_INVERSE_MAP,
                 cv::BORDER_REFLECT);
  SgmOptions options;
  options.num_disparities = 16;
  absl::StatusOr<SgmResult> r = ComputeSgm(options, tex, right);
  ASSERT_TRUE(r.ok()) << r.status();
  std::vector<double> errors;
  for (int y = 10; y < tex.rows - 10; ++y) {
    for (int x = 30; x < tex.cols - 10; ++x) {
      const float d = r->disparity.at<float>(y, x);
      if (d >= 0) errors.push_back(std::abs(d - shift));
    }
  }
  ASSERT_GT(errors.size(), 0.9 * (tex.rows - 20) * (tex.cols - 40));
  std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
  EXPECT_LT(errors[errors.size() / 2], 0.15);
}

TEST(Sgm, MaskedPixelsGetNoDisparity) {
  const Pair p = TwoLayers();
  cv::Mat mask(p.left.size(), CV_8U, cv::Scalar(255));
  const cv::Rect masked(60, 40, 50, 60);
  mask(masked).setTo(0);
  mask.at<uint8_t>(200, 300) = 254;  // anything but 255 is masked
  SgmOptions options;
  options.num_disparities = 48;
  absl::StatusOr<SgmResult> r = ComputeSgm(options, p.left, p.right, mask);
  ASSERT_TRUE(r.ok()) << r.status();
  for (int y = masked.y; y < masked.y + masked.height; ++y) {
    for (int x = masked.x; x < masked.x + masked.width; ++x) {
      ASSERT_LT(r->disparity.at<float>(y, x), 0) << x << "," << y;
      ASSERT_LT(r->filled_disparity.at<float>(y, x), 0) << x << "," << y;
      ASSERT_EQ(r->sigma_px.at<float>(y, x), 0);
    }
  }
  EXPECT_LT(r->disparity.at<float>(200, 300), 0);
  // The rest still matches.
  EXPECT_NEAR(r->disparity.at<float>(200, 200), 10.f, 0.5f);
  EXPECT_GT(r->valid_fraction, 0.8);
}

TEST(Sgm, CheckNamesTheField) {
  SgmOptions o;
  o.p2 = o.p1;
  EXPECT_NE(o.Check().message().find("p2"), std::string::npos);
  o = SgmOptions();
  o.num_disparities = 30;
  EXPECT_NE(o.Check().message().find("num_disparities"), std::string::npos);
  o = SgmOptions();
  o.census_width = 4;
  EXPECT_NE(o.Check().message().find("census_width"), std::string::npos);
  o = SgmOptions();
  o.num_paths = 6;
  EXPECT_NE(o.Check().message().find("num_paths"), std::string::npos);
  EXPECT_TRUE(SgmOptions().Check().ok());
  // ComputeSgm refuses bad options and mismatched inputs.
  const cv::Mat a(50, 60, CV_8U, cv::Scalar(0)), b(50, 61, CV_8U, cv::Scalar(0));
  o.num_paths = 6;
  EXPECT_FALSE(ComputeSgm(o, a, a).ok());
  EXPECT_FALSE(ComputeSgm(SgmOptions(), a, b).ok());
}

}  // namespace
}  // namespace citymesh::dense
