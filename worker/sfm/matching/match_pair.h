// Matching of one image pair with known interior orientation (paper 2.3, "intra-platform"):
// RootSIFT nearest neighbours with ratio test and mutual check, geometric verification by the
// essential matrix on undistorted normalised coordinates (RANSAC, threshold in pixels), a
// homography check for pure rotations, guided matching along the verified epipolar geometry, and a
// final re-estimation so every returned match fits one model.
#pragma once

#include <string>

#include "absl/status/status.h"
#include "worker/sfm/model/camera.h"
#include "worker/sfm/model/features_io.h"
#include "worker/sfm/model/matches_io.h"

namespace citymesh::sfm {

struct PairMatchingOptions {
  // Lowe's ratio of the nearest to the second-nearest descriptor distance (COLMAP 0.8).
  double max_ratio = 0.8;
  // Descriptor distance bound in unit-norm RootSIFT space (the stored ×512 scale removed).
  double max_descriptor_distance = 0.7;
  bool cross_check = true;  // keep a match only if each feature is the other's nearest
  // Geometric verification: Sampson error threshold in pixels (converted to normalised units by
  // the mean focal length of the two cameras) and RANSAC confidence / iteration bound.
  // 1 px: on tiny7 2 px let more wrong matches through (terrestrial 94 % → 97 % correct at 1 px)
  // while keeping the verified pairs (234 → 227).
  double max_error_px = 1.0;
  double confidence = 0.999;
  int max_ransac_iterations = 10000;
  // Guided matching: every feature pair within guided_max_error_px of each other's epipolar line
  // (or, for a rotation, of the homography transfer) and in front of both cameras is a candidate;
  // the best candidate is kept with the ratio test among candidates and the mutual check.
  // Guided matching extrapolates the first model over the whole image, so a wrong model (from a
  // repeated texture, or inliers in one small patch) would gain many wrong matches: it runs only
  // when the first model has at least guided_min_inliers inliers, and candidates must also lie
  // in the depth range of those inliers (their 5–95 % depths widened by guided_depth_factor), which
  // cuts the epipolar line to a segment.
  bool guided_matching = true;
  double guided_max_error_px = 1.0;
  double guided_max_ratio = 0.8;
  int guided_min_inliers = 40;
  double guided_depth_factor = 1.5;
  // A pair with fewer verified matches, or an inlier fraction of the putative matches below
  // min_inlier_ratio, is dropped (returned with no matches).
  int min_inliers = 15;
  double min_inlier_ratio = 0.1;
  // Rotation check (COLMAP's "panoramic" case): when the homography explains at least this
  // fraction of the essential-matrix inliers and the median triangulation angle is below
  // min_triangulation_angle_deg, the pair is treated as a pure rotation and verified by the
  // homography (an essential matrix is undefined without baseline).
  double max_h_inlier_ratio = 0.8;
  double min_triangulation_angle_deg = 1.0;

  absl::Status Check() const;
};

// What the verification found, for summaries and tests.
enum class PairModel { kNone, kEssential, kRotation };

struct PairMatchReport {
  PairModel model = PairModel::kNone;
  int putative = 0;        // ratio + mutual matches
  int ransac_inliers = 0;  // of the first model, before guided matching
  int guided = 0;          // matches after guided matching (before the final re-estimation)
  double median_triangulation_angle_deg = 0;
  double rotation_error_deg = 0;  // of the accepted model against the prior (0 without a prior)
  int rejected_models = 0;        // models rejected by the prior
  std::string dropped;            // why the pair has no matches ("" when it has)
};

// The relative orientation the initial EO implies, x_b = R·x_a + t in camera axes, with how far
// the estimate may deviate. Repeated textures (shutters, window rows, bricks) give consistent
// wrong match sets that pass RANSAC; their model usually disagrees with the prior rotation.
struct RelativePosePrior {
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();
  double max_rotation_error_deg = 5.0;
  // Bound on the angle between estimated and prior baseline direction; ≤ 0 leaves it unchecked
  // (when the baseline is not large against the position uncertainty).
  double max_direction_error_deg = 0;
};

// Matches two images. With a prior, a model that disagrees with it is rejected and RANSAC is
// run once more on the putative matches it did not explain. The result's image_a / image_b / kind
// are left for the caller to set; `report` (optional) receives the details. Never throws: OpenCV
// failures drop the pair with the reason in report->dropped.
PairMatches MatchPair(const PairMatchingOptions& options, const ImageFeatures& features_a,
                      const ImageFeatures& features_b, const Intrinsics& intrinsics_a,
                      const Intrinsics& intrinsics_b, PairMatchReport* report = nullptr,
                      const RelativePosePrior* prior = nullptr);

// Symmetric epipolar distance in pixels (max of the distances of each point to the other's
// epipolar line, scaled by that camera's mean focal) of a pixel pair under a relative pose
// b_from_a: x_b = R · x_a + t. For tests and scoring against truth.
double EpipolarErrorPx(const Intrinsics& intrinsics_a, const Intrinsics& intrinsics_b,
                       const Eigen::Matrix3d& b_from_a_rotation,
                       const Eigen::Vector3d& b_from_a_translation, const Eigen::Vector2d& pixel_a,
                       const Eigen::Vector2d& pixel_b);

}  // namespace citymesh::sfm
