// Triangulation of tracks from the current poses: linear least-squares intersection of the rays
// (the point nearest to all of them) then Gauss–Newton refinement of the reprojection error,
// with rejection by reprojection error, intersection angle and depth. Also the re-triangulation
// after an adjustment and the removal of observations with large errors.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "worker/core/progress.h"
#include "worker/sfm/adjust/reconstruction.h"

namespace citymesh::sfm {

struct TriangulationOptions {
  // An observation farther than this from the projection of the point is an outlier. With
  // pose errors of GNSS (metres on the street) a first triangulation needs a generous value;
  // after the adjustment 2–4 px is usual.
  double max_reprojection_error_px = 4.0;
  // Largest angle between two rays of a track must reach this: below it depth is ill-posed.
  double min_angle_deg = 1.0;
  double min_depth_m = 0.05;  // in front of every camera by at least this
  // Outlying observations are removed one at a time (worst first) while ≥ 2 remain, instead of
  // rejecting the whole track.
  bool drop_outlier_observations = true;
  int refine_iterations = 10;  // Gauss–Newton steps; 0 keeps the linear point
  absl::Status Check() const;
};

enum class TriangulationOutcome {
  kOk,
  kTooFewViews,    // fewer than 2 observations in registered images
  kDegenerate,     // rays (nearly) parallel: the normal equations are singular
  kNegativeDepth,  // behind a camera
  kLargeError,     // reprojection error above the threshold
  kSmallAngle,     // intersection angle below min_angle_deg
};
const char* TriangulationOutcomeName(TriangulationOutcome outcome);

struct TriangulatedPoint {
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
  std::vector<Observation> inliers;  // the observations kept
  double mean_error_px = 0;
  double max_angle_deg = 0;
};

// One point from its observations (images must be registered; others are ignored).
TriangulationOutcome TriangulateObservations(const TriangulationOptions& options,
                                             const Reconstruction& reconstruction,
                                             const std::vector<Observation>& observations,
                                             TriangulatedPoint* point);

struct TriangulationSummary {
  size_t tracks = 0, triangulated = 0;
  size_t too_few_views = 0, degenerate = 0, negative_depth = 0, large_error = 0, small_angle = 0;
  size_t observations_dropped = 0;  // outlying observations removed from kept points
  std::vector<size_t> rejected;     // indices of the input tracks not triangulated (to retry)
  double seconds = 0;
  nlohmann::json ToJson() const;  // without `rejected`, which can be long
};

// Appends one Point3D per triangulated track to reconstruction.points (in track order).
absl::StatusOr<TriangulationSummary> TriangulateTracks(
    const TriangulationOptions& options, const std::vector<std::vector<Observation>>& tracks,
    Reconstruction& reconstruction, Progress& progress);

// Re-estimates every point from its track with the current poses (after an adjustment moved
// them); points that fail are removed. Counts as in TriangulateTracks (tracks = points before).
absl::StatusOr<TriangulationSummary> RetriangulatePoints(const TriangulationOptions& options,
                                                         Reconstruction& reconstruction);

struct FilterOptions {
  double max_reprojection_error_px = 4.0;
  double min_angle_deg = 0.5;  // points whose rays all but coincide go, whatever their error
  absl::Status Check() const;
};
struct FilterSummary {
  size_t observations_removed = 0, points_removed = 0;
  nlohmann::json ToJson() const;
};
// Removes observations with large reprojection errors, then points with < 2 observations or a
// too small intersection angle; updates error_px.
FilterSummary FilterObservations(const FilterOptions& options, Reconstruction& reconstruction);

struct GcpResidual {
  std::string id;
  int observations = 0;  // in registered images
  bool estimated = false;
  Eigen::Vector3d delta_m = Eigen::Vector3d::Zero();  // model − surveyed (dX dY dZ)
  // σ of the intersection itself (X Y Z, metres): the image measurements' σ propagated through
  // the rays with the cameras held (σ²·(JᵀJ)⁻¹ of the projections). Two nearly parallel nadir
  // rays give a σZ of several GSD, which then bounds what the residual can show about the model.
  Eigen::Vector3d sigma_m = Eigen::Vector3d::Zero();
};

struct GcpRmse {
  int points = 0;  // with a residual
  double rmse_3d_m = 0, rmse_horizontal_m = 0, rmse_vertical_m = 0;
  // The 3D RMSE the intersections' own σ alone would give (√ mean |σ|²): a residual RMSE near it
  // says the points cannot tell the model's error apart from their measurement.
  double expected_rmse_3d_m = 0;
};

// Triangulates every GCP of `role` from its observations in registered images with the current
// orientation (sets ReconGcp::estimated) and returns the residuals; used for check points after
// the adjustment and by georeferencing.
// `measurement_sigma_px` is the σ of one image measurement (BundleOptions::gcp_sigma_px), for
// GcpResidual::sigma_m.
std::vector<GcpResidual> TriangulateGcps(const TriangulationOptions& options,
                                         Reconstruction& reconstruction, api::GcpRole role,
                                         double measurement_sigma_px = 0.5);
GcpRmse ComputeGcpRmse(const std::vector<GcpResidual>& residuals);

}  // namespace citymesh::sfm
