// Plane-sweep semi-global matching for pairs of arbitrary pose, without rectification (issue 5
// item 1): the matcher of the `dense` stage where rectification fails, i.e. when the baseline
// runs near the viewing axis (MMS front and rear cameras moving along the street: the epipole is
// inside the image and a rectified image would be stretched without bound).
//
//   labels       L depth hypotheses on the reference's undistorted grid, uniform in inverse depth
//                over the range of the sparse points seen by the reference (2nd..98th percentile,
//                widened by depth_margin); L chosen so that one label moves the source pixel by
//                at most label_step_px anywhere in the grid, capped by max_labels and memory.
//   cost         census (SgmOptions' window and prefilter) of the reference against the census of
//                the undistorted source sampled at the point's projection through the plane-
//                induced homography of the fronto-parallel plane of each label (nearest sample;
//                the source is first resampled to about the reference's ground sampling);
//                hypotheses behind the source, outside it or on masked source pixels cost the
//                maximum.
//   aggregation  SGM paths over the labels (sgm.h, AggregateSgmCost), the SGM penalties.
//   selection    winner-takes-all, V-fit sub-label offset, uniqueness ratio, reverse check
//                (the source pixel the winner lands on, its own winner over the reference pixels
//                that project onto it must agree within reverse_max_diff_labels), speckle and
//                median filter on the label map, as SGM does on disparities.
//   σ            σ_label from the cost curvature (SGM's model), at least sigma_floor_px of
//                source motion, converted to depth through the inverse-depth step:
//                σ_z = z² · Δq · σ_label; pixels above max_sigma_gsd are dropped.
//
// Memory: uint8 cost + uint16 aggregate, 3 · W · H · L bytes, bounded by max_sweep_bytes.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "opencv2/core.hpp"
#include "worker/dense/stereo/rectify.h"
#include "worker/dense/stereo/sgm.h"

namespace citymesh::dense {

struct SweepOptions {
  int min_labels = 32;   // multiples of 8
  int max_labels = 256;  // cap on L (memory 3·W·H·L bytes)
  // Largest source-image motion (pixels) between two neighbouring labels over the grid.
  double label_step_px = 1.0;
  // The inverse-depth range of the sparse points is widened by this fraction on each side.
  double depth_margin = 0.25;
  int min_points = 5;  // fewer sparse points in the reference's view → FailedPrecondition
  // Reverse check tolerance in labels; negative disables it.
  int reverse_max_diff_labels = 1;
  // Near the epipole a label moves the source pixel by a fraction of a pixel, so depth is
  // ill-conditioned there: σ_label is raised to at least sgm.sigma_floor_px / (source pixels per
  // label) and pixels with σ_z above max_sigma_gsd × their GSD (z / f of the grid) get no depth:
  // such depths (far content of forward pairs) lose to any lateral pair in the fusion anyway.
  // 15 ≈ the 4 % relative bound first tried (f ≈ 300-400 px on tiny7); 3 removed almost all
  // sweep depths, also on the synthetic pairs whose median error is 0.4 % (σ is conservative).
  double max_sigma_gsd = 15.0;
  double max_sweep_bytes = 1.4e9;
  absl::Status Check() const;  // names the field and the rule it breaks
};

// `ref`, `src` and the images/masks as for MatchPair (rectify.h); `points_world` are sparse
// points that bound the reference's depths (those both views see, or the reference's own).
// sgm_options supplies census window, prefilter, penalties, uniqueness, speckle and σ model;
// its disparity range is not used.
absl::StatusOr<PairDepth> SweepPair(const SweepOptions& sweep_options,
                                    const SgmOptions& sgm_options, const StereoView& ref,
                                    const cv::Mat& ref_image, const cv::Mat& ref_mask,
                                    const StereoView& src, const cv::Mat& src_image,
                                    const cv::Mat& src_mask, const PinholeGrid& grid,
                                    const std::vector<Eigen::Vector3d>& points_world);

}  // namespace citymesh::dense
