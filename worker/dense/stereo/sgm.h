// Semi-global matching (Hirschmüller, PAMI 2008) on a rectified pair, the matcher of the `dense`
// stage (DESIGN.md §3, paper 2.3):
//   cost        census transform (census_width × census_height window) Hamming distance, plus an
//               optional absolute-difference term on the horizontal gradient
//   aggregation 8 (or 4) scan-line paths with penalties P1 (±1 px step) and P2 (larger steps), P2
//               reduced where the left image has a strong intensity edge (depth edges follow them)
//   selection   winner-takes-all, sub-pixel parabola, uniqueness ratio, left-right consistency,
//               speckle removal
//   filling     optional fill of the invalidated pixels (background-preferring along scan lines)
//               for benchmarks that count holes as errors; the `dense` stage does not use the
//               filled values for depth, since they are guesses.
// Disparity convention: a left pixel at column x matches the right pixel at column x − d,
// d ∈ [min_disparity_px, min_disparity_px + num_disparities).
//
// Memory: the matching cost is uint8 and the aggregated cost uint16, both W·H·D, so one pair
// needs 3·W·H·D bytes (1600 × 1200 × 128 disparities: 0.74 GB; Middlebury Aloe 1282 × 1110 × 256:
// 1.1 GB), plus O(W·D) per path and thread.
#pragma once

#include <cstdint>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "opencv2/core.hpp"

namespace citymesh::dense {

struct SgmOptions {
  int min_disparity_px = 0;  // first disparity searched, >= 0 (rectify.h shifts the range)
  // Size of the disparity search range D; a multiple of 8. Bounds memory as 3·W·H·D bytes.
  int num_disparities = 128;
  // Gaussian blur (σ, pixels) of both images before the census: in flat, noisy areas (asphalt,
  // JPEG blocks) the census bits flip with the noise; 0 = off. 0.8 measured better than 0 on
  // Middlebury Aloe (bad-2 unfilled 20.8 % vs 24.1 %) and on simulated aerial pairs.
  double prefilter_sigma_px = 0.8;
  // Census window (odd sizes). 9 × 7 = 62 comparisons fit one 64-bit word per pixel.
  int census_width = 9;
  int census_height = 7;
  // Weight of |∂x I_left − ∂x I_right| (Sobel, clamped to 0..gradient_clamp) added to the census
  // Hamming distance; 0 disables the term.
  double gradient_weight = 0.0;
  int gradient_clamp = 30;
  // Smoothness penalties in cost units (one census bit = 1). P2 is divided by
  // (1 + |I(p) − I(p−r)| / p2_gradient_scale) along each path but never below p1 + 1, so
  // disparity jumps are cheaper across intensity edges; p2_gradient_scale = 0 keeps P2 fixed.
  int p1 = 10;
  int p2 = 120;
  double p2_gradient_scale = 8.0;
  // σ_d model (see SgmResult::sigma_px). sigma_scale is calibrated on Middlebury Aloe
  // (tests/bench/dense, "sigma_coverage") so that about 68 % of the valid pixels' errors
  // against the ground truth are within σ_d.
  double sigma_scale = 2.2;
  double sigma_floor_px = 0.25;
  int num_paths = 8;  // 8 (all directions) or 4 (horizontal and vertical only; ~2× faster)
  // A winner is kept only when every cost outside ±1 of it exceeds the best by this fraction.
  double uniqueness_ratio = 0.05;
  // Left-right check: |d_left(x) − d_right(x − d_left(x))| must be at most this (pixels);
  // negative disables the check.
  int lr_max_diff_px = 1;
  // Connected regions of at most speckle_window_px pixels whose disparities vary by at most
  // speckle_range_px are removed (isolated blobs are mismatches); 0 disables.
  int speckle_window_px = 200;
  double speckle_range_px = 2.0;
  int median_size_px = 3;  // median filter on the valid disparities (1 = off; 3 or 5)
  // Fill invalid pixels in `filled_disparity` (see the file comment).
  bool fill_holes = true;
  // Threads for the cost and aggregation loops; 0 = OpenCV's choice.
  int threads = 0;

  absl::Status Check() const;  // names the field and the rule it breaks
};

struct SgmResult {
  // CV_32F, size of the left image: sub-pixel disparity, or −1 where invalid (masked, failed the
  // uniqueness or left-right check, speckle, or out of range).
  cv::Mat disparity;
  // CV_32F: `disparity` with the invalid pixels filled (only when fill_holes; else empty).
  cv::Mat filled_disparity;
  // CV_32F: disparity uncertainty in pixels from the curvature of the aggregated cost at the
  // winner (a sharp minimum is a confident match): σ_d = max(sigma_floor_px, sigma_scale /
  // sqrt(curvature / num_paths)); 0 where invalid.
  cv::Mat sigma_px;
  double valid_fraction = 0;  // share of unmasked left pixels with a valid disparity
  double seconds = 0;
};

// `left` and `right` are 8-bit grey of the same size (any size ≥ the census window).
// `left_mask` / `right_mask` are empty (all valid) or 8-bit of that size with 255 = usable:
// a masked left pixel never gets a disparity, and a left pixel whose match falls on a masked
// right pixel is invalid (cost set to the maximum; the path still passes through).
absl::StatusOr<SgmResult> ComputeSgm(const SgmOptions& options, const cv::Mat& left,
                                     const cv::Mat& right, const cv::Mat& left_mask = cv::Mat(),
                                     const cv::Mat& right_mask = cv::Mat());

// Building blocks shared with the plane sweep (sweep.h).
// 64-bit census codes (CV_64F cells holding the bit pattern) of an 8-bit image with a
// cw × ch window (cw·ch − 1 ≤ 64), borders replicated.
cv::Mat CensusTransform(const cv::Mat& image, int cw, int ch);
// SGM path aggregation of a given uint8 cost volume laid out as cost[(y·W + x)·num_labels + l]
// (W × H of `guide`, the 8-bit reference image whose steps reduce P2): returns S = Σ_r L_r in
// the same layout, using options.p1, p2, p2_gradient_scale and num_paths.
std::vector<uint16_t> AggregateSgmCost(const SgmOptions& options, const cv::Mat& guide,
                                       const uint8_t* cost, int num_labels);

}  // namespace citymesh::dense
