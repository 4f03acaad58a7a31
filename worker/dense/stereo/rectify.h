// Rectification of a reference and a source view with arbitrary poses, matching with SGM, and
// depth along the reference camera's z (issue 5 item 1, DESIGN.md §3 `dense`).
//
// Geometry (our own instead of cv::stereoRectify, so that the block's pixel convention and
// distortion model are used exactly and any baseline direction works): both rectified cameras
// share one rotation whose x axis points from the reference centre to the source centre and
// whose z axis is the mean viewing direction made orthogonal to it; a vertical baseline simply
// gives a rectified image turned by 90°. Both use one focal length, that of the output grid, so
// rectified disparity d = f · B / Z. The source camera's principal point is shifted by the
// smallest expected disparity, so SGM searches [0, D) and true d = d_sgm + min_disparity_px. The
// range comes from the sparse points both views see.
//
// Pixel coordinates follow the block convention ((0, 0) = top-left corner of the top-left
// pixel); the remap tables hold OpenCV coordinates (pixel centres at integers) of the source
// images.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "opencv2/core.hpp"
#include "worker/dense/stereo/sgm.h"
#include "worker/sfm/model/camera.h"

namespace citymesh::dense {

// A camera at the resolution of the image handed in: interior orientation with distortion and
// the exterior orientation, as in the COLMAP model.
struct StereoView {
  sfm::Intrinsics intrinsics;
  sfm::Pose pose;
};

// The undistorted pinhole camera of a depth grid, in the reference camera's axes and block
// pixel convention.
struct PinholeGrid {
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
};

// The intrinsics of the image resized to (round(width·scale), round(height·scale)); the
// distortion acts on normalised coordinates and stays. The effective scale per axis is the
// ratio of the rounded sizes, as cv::resize uses it.
sfm::Intrinsics ScaleIntrinsics(const sfm::Intrinsics& intrinsics, double scale);
// The pinhole grid of ScaleIntrinsics(intrinsics, scale) without its distortion.
PinholeGrid PinholeGridOf(const sfm::Intrinsics& intrinsics, double scale);

// Remap tables (CV_32F, OpenCV coordinates into the view's image) for the undistorted grid of
// the same camera: used for the colour and the mask of the depth grid.
void UndistortMaps(const StereoView& view, const PinholeGrid& grid, cv::Mat* map_x, cv::Mat* map_y);

struct RectifyOptions {
  int max_disparities = 256;  // cap on the search range D (memory is 3·W·H·D bytes in SGM)
  // The range is [d_lo·(1 − margin) − 8, d_hi·(1 + margin) + 8] around the 2nd..98th percentile
  // of the sparse points' disparities.
  double disparity_margin = 0.2;
  int min_points = 5;  // fewer shared sparse points → FailedPrecondition (no range)
  // Pairs whose baseline is within this angle of the reference viewing direction are refused:
  // near the epipole rectification stretches the image without bound and disparity → 0.
  double min_baseline_view_angle_deg = 30.0;
  // The rectified window is cropped to ±this angle from the rectified optical axis (oblique
  // views reach the rectified plane's horizon) and then, around the grid's centre ray, to at
  // most max_area_factor × the grid's pixel count. Grid pixels outside get no depth from the pair.
  double max_rectified_half_fov_deg = 60.0;
  double max_area_factor = 2.0;
  // SGM's volumes (3·W·H·D bytes of the rectified pair) above this → ResourceExhausted, so a
  // task's peak memory stays bounded whatever the poses (issue 5: ≤ 2 GB per dense task).
  double max_sgm_bytes = 1.4e9;
  // Ground pass (MatchPair with a ground plane): a second SGM on the source image warped by the
  // plane's disparity, searching ±ground_search_px around it, fills the pixels the first pass
  // left invalid. SGM's smoothness term assumes fronto-parallel surfaces; a street-level
  // camera's ground changes disparity by B / h per row (≈ 1.3 px on tiny7b's MMS side
  // cameras), so every vertical step pays P2 and the sidewalk stays empty. After the warp the
  // ground is flat in disparity.
  int ground_search_px = 32;
  absl::Status Check() const;  // names the field and the rule it breaks
};

struct Rectification {
  Eigen::Matrix3d rect_from_ref = Eigen::Matrix3d::Identity();  // ref camera axes → rectified
  Eigen::Matrix3d rect_from_src = Eigen::Matrix3d::Identity();
  double f = 0, cy = 0, cx_ref = 0, cx_src = 0;  // rectified cameras, block convention
  double baseline_m = 0;
  cv::Size size;
  int min_disparity_px = 0;  // true rectified disparity = SGM disparity + this
  int num_disparities = 0;
  bool range_clamped = false;  // the points' range exceeded max_disparities
  cv::Mat ref_map_x, ref_map_y, src_map_x, src_map_y;
};

// `ref` and `src` describe the images that will be remapped (see ScaleIntrinsics); `grid` is
// the depth grid of the reference. `points_world` are sparse points seen by both views.
absl::StatusOr<Rectification> ComputeRectification(
    const RectifyOptions& options, const StereoView& ref, const StereoView& src,
    const PinholeGrid& grid, const std::vector<Eigen::Vector3d>& points_world);

struct PairDepth {
  cv::Mat depth;  // CV_32F on the grid: metres along the reference camera's z; 0 = invalid
  cv::Mat sigma;  // CV_32F: σ of the depth (m) from σ_d, f and B; 0 = invalid
  cv::Mat disparity_sigma_px;  // CV_32F: SGM's σ_d at each grid pixel; 0 = invalid
  double baseline_m = 0;
  int num_disparities = 0;
  double valid_fraction = 0;  // of the grid's usable pixels
  double ground_fraction = 0;  // of the grid's usable pixels, depth from the ground pass
  double seconds = 0;
};

// Rectifies, runs SGM (its min/num_disparities are replaced by the rectification's) and maps
// the disparities back onto the reference grid: bilinear where the four neighbours agree within
// 1 px, nearest otherwise. Grey 8-bit images; masks empty or 8-bit with 255 = usable, of the
// image's size. A grid pixel whose reference pixel is masked never gets a depth. With
// `ground_plane` (n·X + k = 0 in the world frame, |n| = 1), the ground pass of RectifyOptions
// runs too.
absl::StatusOr<PairDepth> MatchPair(const RectifyOptions& rectify_options,
                                    const SgmOptions& sgm_options, const StereoView& ref,
                                    const cv::Mat& ref_image, const cv::Mat& ref_mask,
                                    const StereoView& src, const cv::Mat& src_image,
                                    const cv::Mat& src_mask, const PinholeGrid& grid,
                                    const std::vector<Eigen::Vector3d>& points_world,
                                    const std::optional<Eigen::Vector4d>& ground_plane =
                                        std::nullopt);

}  // namespace citymesh::dense
