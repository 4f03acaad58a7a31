// Synthetic survey blocks with exact ground truth for the adjust tests and the timing run:
// random 3D points seen by an aerial 5-camera oblique rig (nadir + 4 obliques at 40°) flying a
// grid, or by a street-level 4-camera MMS rig (front, left, right, back) driving along a street
// between two façades. Observations are exact projections plus Gaussian noise (and optional
// gross outliers); the block's priors are the truth perturbed like GNSS/IMU (per rig station,
// with a correlated bias on the street) and its sensors the truth perturbed by ~1 %.
// Test support only: not linked into the worker.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <vector>

#include "api/block.h"
#include "worker/sfm/adjust/reconstruction.h"

namespace citymesh::sfm::testing {

struct SceneOptions {
  uint64_t seed = 1;
  double noise_px = 0.3;           // σ per axis of every image measurement
  double outlier_fraction = 0.0;   // tie-point observations moved by 20–60 px
  double intrinsics_error = 0.01;  // relative error of the calibration (focal, principal point)
  int points = 3000;
  int control_gcps = 6, check_gcps = 3;
  double gcp_sigma_m = 0.005;  // survey-grade GCPs (the coordinates themselves are exact)
  // Prior perturbation per station; the block's σ are set to these values.
  double center_sigma_m = 0.05;
  double rotation_sigma_deg = 0.01;
  // Street only: a bias common to the whole drive (metres per axis, random direction) and a
  // random walk per station on top of it, the typical GNSS error in a street canyon.
  double bias_m = 0.0;
  double random_walk_m = 0.0;
  // White noise per station on top; < 0 means center_sigma_m (the aerial case). A GNSS/INS
  // trajectory is smooth: on the street its error is the bias and the walk, not white noise.
  double white_noise_m = -1.0;
  // Per-camera noise on top of the station's error: lever arm / boresight imprecision.
  double camera_center_noise_m = 0.0;
  double camera_rotation_noise_deg = 0.0;
};

struct AerialOptions {
  SceneOptions scene;
  int stations_x = 4, stations_y = 4;
  double spacing_m = 15.0;
  double height_m = 60.0;
};

struct StreetOptions {
  SceneOptions scene = {.center_sigma_m = 2.0,
                        .rotation_sigma_deg = 0.1,
                        .bias_m = 2.0,
                        .random_walk_m = 0.05,
                        .white_noise_m = 0.02,
                        .camera_center_noise_m = 0.01,
                        .camera_rotation_noise_deg = 0.02};
  int stations = 25;
  double spacing_m = 2.0;
  double street_half_width_m = 8.0;
};

struct Scene {
  api::Block truth;  // true sensors, image poses and GCP coordinates (block CRS)
  api::Block block;  // what a survey delivers: perturbed priors and calibration, GCP obs
  std::vector<Eigen::Vector3d> points;           // true tie points, block CRS
  std::vector<std::vector<Observation>> tracks;  // per point, noisy measurements (≥ 2)
  size_t outliers = 0;                           // gross outliers injected
};

Scene MakeAerialScene(const AerialOptions& options);
Scene MakeStreetScene(const StreetOptions& options);

// The block as a Reconstruction in a local frame with the tracks triangulated from the priors.
Reconstruction StartReconstruction(const Scene& scene, double max_reprojection_error_px = 50.0);

struct PoseErrors {
  int images = 0;
  double center_rmse_m = 0, center_max_m = 0;
  double center_rmse_vertical_m = 0;
  Eigen::Vector3d mean_center_error_m = Eigen::Vector3d::Zero();  // a common shift shows here
  double rotation_rmse_deg = 0, rotation_max_deg = 0;
};
// Registered images of `platform` (all when nullopt) against the truth, in block coordinates.
PoseErrors ComparePoses(const Reconstruction& reconstruction, const api::Block& truth,
                        std::optional<api::Platform> platform = std::nullopt);

}  // namespace citymesh::sfm::testing
