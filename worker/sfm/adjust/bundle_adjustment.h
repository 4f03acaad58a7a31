// Bundle adjustment of a Reconstruction with Ceres (DESIGN.md §3 "sfm", issue 4 item 6).
//
// Unknowns: every registered image's exterior orientation (cam_from_world unit quaternion and
// centre, local frame) — or, with the rig constraint, one pose per rig station plus one
// rig_from_cam extrinsic per camera of the rig shared by all stations —, the interior
// orientation per sensor (fx fy cx cy k1 k2 k3 p1 p2), every tie point and every control GCP.
//
// Residuals, each whitened by its σ so that they are comparable:
//   tie point     (project(X) − uv) / observation_sigma_px, under a robust loss
//   GCP image obs (project(X_gcp) − uv) / gcp_sigma_px (no robust loss: measured by an operator)
//   control GCP   (X_gcp − X_surveyed) / σ per axis
//   GNSS centre   (C − C_prior) / σ per axis
//   IMU attitude  log(R_prior⁻¹ R) / σ_rad (three components)
//   calibration   (k − k_calibration) / σ per parameter group
// Check GCPs are NEVER in the problem: after it they are triangulated from their image
// observations with the adjusted orientation and compared with their surveyed coordinates.
//
// Gauge (datum): with GNSS centre priors in ≥ 3 images or ≥ 3 control GCPs the priors define
// position, rotation and scale. Otherwise (a relative block) the first registered image (or rig
// station) is held fixed and, for the scale, the coordinate of the farthest image's centre along
// which it is farthest from the first one; the model keeps the scale of its initial poses.
#pragma once

#include <Eigen/Core>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "worker/core/progress.h"
#include "worker/sfm/adjust/reconstruction.h"
#include "worker/sfm/adjust/triangulation.h"

namespace citymesh::sfm {

enum class BundleLinearSolver {
  kAuto,            // by the number of pose blocks, thresholds below
  kDenseSchur,      // small blocks: dense reduced camera system
  kSparseSchur,     // medium: sparse Cholesky (SuiteSparse CHOLMOD in Debian's Ceres)
  kIterativeSchur,  // large: conjugate gradients with the SCHUR_JACOBI preconditioner
};
const char* BundleLinearSolverName(BundleLinearSolver solver);

enum class RobustLoss { kNone, kHuber, kCauchy };

struct BundleOptions {
  // --- tie points
  double observation_sigma_px =
      0.5;  // σ of a keypoint (SIFT: ~0.5 px); weights tie points against the priors
  RobustLoss loss = RobustLoss::kCauchy;
  double loss_scale_px = 2.0;  // residuals beyond this count less and less (in pixels)
  // Between passes observations with a larger error are removed and the problem is solved again;
  // 0 solves once.
  double filter_max_error_px = 4.0;
  int passes = 2;  // solve → filter → solve ...; at least 1

  // --- interior orientation per sensor
  bool refine_intrinsics = true;  // false holds every sensor's calibration fixed
  bool refine_focal = true, refine_principal_point = true;
  bool refine_radial = true, refine_tangential = true;
  // Calibration prior σ per group; 0 means no prior on that group. A block's sensors carry a
  // calibrated interior orientation (DESIGN §1), whose focal length is known to a fraction of a
  // pixel: with a loose focal prior (100 px) street-level geometry let it run away — on tiny7
  // the backpack's forward camera (f = 290 px, looking along the alley) ended at 35 px and
  // fx − fy drifted 270 px; with 0.5 px every sensor stayed within 2 px, the aerial / MMS
  // centre RMSE fell from 22–26 / 44–46 mm to 18 / 36 mm (MMS rotation 0.096° → 0.111°), cross
  // links 298–338 → 596, and two runs were identical (before, they differed). The
  // distortion priors stay loose: holding k1..p2 to 0.002 / 0.0002 too removed nearly every
  // aerial–terrestrial link on tiny7 (7 links; not understood yet). A 1 % "factory" calibration
  // needs focal_sigma_px of a few percent of the focal length.
  double focal_sigma_px = 0.5;
  double principal_point_sigma_px = 50.0;
  double radial_sigma = 0.05;       // k1 k2 k3
  double tangential_sigma = 0.005;  // p1 p2

  // --- GNSS/IMU priors (σ from each image of the block)
  bool use_pose_priors = true;
  // Floors for the block's σ so that a σ of 0 ("exact") does not become an infinite weight.
  double min_center_sigma_m = 0.001;
  double min_rotation_sigma_deg = 0.0001;

  // --- GCPs
  bool use_control_points = true;
  double gcp_sigma_px = 0.5;  // σ of an operator's GCP measurement in an image
  // How check points are triangulated after the adjustment (no angle threshold: a check point
  // seen only in nearly parallel images still gets a (poor) residual rather than none).
  TriangulationOptions check_triangulation = {
      .max_reprojection_error_px = 20.0, .min_angle_deg = 0.0, .drop_outlier_observations = false};

  // --- rig constraint: images with the same sensor rig name and identical time string form a
  // station sharing one pose; each camera of the rig has one rig_from_cam (relative to the rig's
  // first sensor) estimated for all stations, started from and held by a prior at the median
  // relative pose of the images' GNSS/IMU priors (the rig calibration the manifest carries):
  // without it, a camera seen by few tie points (the backpack's front camera) lets its extrinsic
  // absorb the GNSS error and ends metres from its station. The σ are those of a system
  // calibration (lever arms to mm, boresight to 0.01°; the simulator's rigs are exact to 0.1 mm /
  // 0.002°). Looser, the extrinsics absorb what the tie points cannot tell apart: on tiny seed 7
  // with 1 cm / 0.05° the MMS cameras' relative rotations ended 0.04–0.13° from the truth and the
  // MMS rotation RMSE was 0.111° (centres 36 mm); with 2 mm / 0.01° 0.004–0.03° and 0.087° (30 mm).
  bool rig_constraint = false;
  double rig_extrinsic_sigma_m = 0.002;
  double rig_extrinsic_sigma_deg = 0.01;

  // --- solver
  BundleLinearSolver linear_solver = BundleLinearSolver::kAuto;
  int dense_schur_max_poses = 100;  // kAuto: DENSE_SCHUR up to this many pose blocks
  // kAuto: SPARSE_SCHUR up to this, ITERATIVE_SCHUR beyond. Measured on a 1000-image aerial
  // block (1.05 M observations, 5 shared sensors, loaded 2-core machine): SPARSE_SCHUR 216 s,
  // DENSE_SCHUR 136 s, ITERATIVE_SCHUR 95 s, same solution: the per-sensor intrinsics couple
  // every camera, so the reduced camera system is nearly dense at that size.
  int sparse_schur_max_poses = 500;
  int max_iterations = 100;  // per pass
  int num_threads = 2;
  double function_tolerance = 1e-9;  // relative cost change that ends a pass
  double gradient_tolerance = 1e-12;
  double parameter_tolerance = 1e-10;

  absl::Status Check() const;
};

struct BundleSummary {
  int images = 0, adjusted_images = 0, rig_stations = 0, rig_cameras = 0;
  std::map<std::string, int> registered_by_platform;
  int points = 0;
  size_t observations = 0, gcp_observations = 0;
  int control_points = 0, check_points = 0, center_priors = 0, rotation_priors = 0;
  std::string gauge;  // how the datum was defined

  // Ceres, over all passes.
  std::string linear_solver;  // the one used, e.g. "SPARSE_SCHUR"
  std::string termination;    // of the last pass, e.g. "CONVERGENCE"
  std::string brief_report;   // of the last pass
  double initial_cost = 0, final_cost = 0;
  int iterations = 0, passes = 0;
  double solver_seconds = 0, seconds = 0;

  ReprojectionStats before, after;  // tie points, px
  FilterSummary filtered;           // removed between passes

  std::vector<GcpResidual> control_residuals, check_residuals;
  GcpRmse control, check;  // check: the accuracy figure of the block
  std::vector<std::string> warnings;

  nlohmann::json ToJson() const;
};

// Adjusts `reconstruction` in place (poses, intrinsics, points, control GCP estimates) and fills
// the check points' estimates. InvalidArgument for bad options; FailedPrecondition when nothing
// can be adjusted (no registered image); Internal when Ceres fails.
absl::StatusOr<BundleSummary> RunBundleAdjustment(const BundleOptions& options,
                                                  Reconstruction& reconstruction,
                                                  Progress& progress);

}  // namespace citymesh::sfm
