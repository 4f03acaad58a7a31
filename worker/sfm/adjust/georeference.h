// Georeferencing: the 3D similarity (Umeyama) taking model coordinates to the control GCPs'
// coordinates, found by an exhaustive/RANSAC search over GCP triplets so that one mis-measured
// GCP cannot bend it, then applied to the reconstruction. When the model is already in the
// priors' frame (GNSS EO in the block CRS), the similarity must be close to the identity:
// otherwise the EO and the GCPs are in different CRSs and the stage says so, naming the GCPs.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "worker/core/progress.h"
#include "worker/sfm/adjust/reconstruction.h"
#include "worker/sfm/adjust/triangulation.h"

namespace citymesh::sfm {

// x_target = scale · rotation · x_model + translation.
struct Similarity3 {
  double scale = 1.0;
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();
  Eigen::Vector3d Apply(const Eigen::Vector3d& x) const {
    return scale * rotation * x + translation;
  }
  Similarity3 Inverse() const;
};

struct GeoreferenceOptions {
  int min_control_points = 3;  // triangulable control GCPs needed; ≥ 3
  // How control GCPs are triangulated in the model (every observation counts, no angle limit:
  // the similarity test below judges the result). Generous: before the adjustment the poses are
  // only GNSS-grade, decimetres of relative error on a street are tens of pixels.
  TriangulationOptions gcp_triangulation = {
      .max_reprojection_error_px = 100.0, .min_angle_deg = 0.0, .drop_outlier_observations = false};
  // A GCP fits when |residual| ≤ inlier_sigmas · σ, with σ = sqrt(σ_gcp² + model_sigma_m²) per
  // axis combined as a norm: the model's own uncertainty at the GCP matters as much as the
  // survey's.
  double model_sigma_m = 0.05;
  double inlier_sigmas = 5.0;
  int ransac_iterations = 1000;  // random triplets when there are more than 12 GCPs
  uint64_t seed = 1;
  // Outlying control GCPs are an error (the default: a wrong GCP is a survey problem to fix),
  // or are only reported and left out of the similarity.
  bool allow_outlier_gcps = false;
  // The model is in the frame of the GNSS/IMU priors: the similarity must then be near the
  // identity. GNSS in street canyons is metres off and a GNSS-only street block, with its GCPs
  // nearly on a line, can need a degree or two and a percent of scale; a datum or CRS mix-up
  // moves the GCPs by tens to thousands of metres, units (feet) change the scale by 3×.
  bool check_prior_frame = true;
  double max_scale_deviation = 0.05;
  double max_rotation_deg = 5.0;
  double max_shift_m = 25.0;  // largest |S(x) − x| over the control GCPs
  absl::Status Check() const;
};

struct GeoreferenceGcp {
  std::string id;
  int observations = 0;
  bool triangulated = false;
  bool inlier = false;
  Eigen::Vector3d model_xyz = Eigen::Vector3d::Zero();   // triangulated, model frame
  Eigen::Vector3d residual_m = Eigen::Vector3d::Zero();  // S(model) − surveyed
  double residual_sigmas = 0;                            // |residual| / σ
  double shift_m = 0;                                    // |S(model) − model|
};

struct GeoreferenceSummary {
  Similarity3 model_to_target;
  int control_points = 0, used = 0;  // control GCPs in the block / in the similarity
  double rmse_m = 0;                 // over the used GCPs
  double rotation_deg = 0, max_shift_m = 0;
  std::vector<GeoreferenceGcp> gcps;
  nlohmann::json ToJson() const;
};

// Triangulates the control GCPs in the current model and estimates the similarity.
// FailedPrecondition naming the GCPs when fewer than min_control_points are triangulable; when
// the GCPs do not fit (outliers not allowed, or the similarity too far from the identity with
// check_prior_frame): "priors in a CRS that does not fit the GCPs: ..." naming the worst GCPs.
absl::StatusOr<GeoreferenceSummary> ComputeGeoreference(const GeoreferenceOptions& options,
                                                        Reconstruction& reconstruction,
                                                        Progress& progress);

// Moves poses, points and GCP estimates by the similarity (the priors stay: they are
// measurements in the target frame).
void ApplySimilarity(const Similarity3& similarity, Reconstruction& reconstruction);

// ComputeGeoreference then ApplySimilarity.
absl::StatusOr<GeoreferenceSummary> RunGeoreference(const GeoreferenceOptions& options,
                                                    Reconstruction& reconstruction,
                                                    Progress& progress);

}  // namespace citymesh::sfm
