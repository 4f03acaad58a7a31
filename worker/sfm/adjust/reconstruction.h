// The in-memory model the sfm stage adjusts (DESIGN.md §3 "sfm", §4): sensors with the interior
// orientation being estimated and its calibration prior, images with their exterior orientation
// and GNSS/IMU priors, tie points with their tracks, and GCPs.
//
// Everything is in a LOCAL frame: block CRS coordinates minus `origin` (DESIGN.md §4), so that
// the adjustment, the COLMAP model and float consumers keep millimetres at 800 000 m grids.
// `images[i]` is always `Block::images[i]`: PairMatches image indices index it directly, and an
// image that is not registered keeps its entry with `registered = false` and a `reason`.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "api/block.h"
#include "worker/sfm/model/camera.h"

namespace citymesh::sfm {

// One image measurement of a tie point.
struct Observation {
  int image = -1;        // index into Reconstruction::images (== Block::images)
  uint32_t feature = 0;  // index into the image's ImageFeatures keypoints
  Eigen::Vector2d uv_px = Eigen::Vector2d::Zero();  // block pixel convention (camera.h)
};

struct ReconSensor {
  api::Sensor sensor;      // as given in the block (id, platform, rig, size, calibration)
  Intrinsics intrinsics;   // current estimate, adjusted by the bundle adjustment
  Intrinsics calibration;  // the calibration prior (from the block), never changed
};

struct ReconImage {
  int block_image = -1;  // index into Block::images (== its index here)
  std::string file;      // Image::file
  int sensor = -1;       // index into Reconstruction::sensors
  api::Platform platform = api::Platform::kAerial;
  std::string rig;   // the sensor's rig name, "" when the sensor is not on a rig
  std::string time;  // capture time as given (rig stations group identical strings), or ""
  Pose pose;         // current estimate, local frame
  // GNSS/IMU prior, local frame; a σ ≤ 0 or non-finite means "no prior" for that component.
  Eigen::Vector3d prior_center = Eigen::Vector3d::Zero();
  Eigen::Vector3d prior_center_sigma_m = Eigen::Vector3d::Ones();
  Eigen::Matrix3d prior_world_from_cam = Eigen::Matrix3d::Identity();
  double prior_rotation_sigma_deg = 1.0;
  bool registered = true;
  std::string reason;  // why not registered ("too few features", "no verified pair", ...)
};

struct Point3D {
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();  // local frame, metres
  std::array<uint8_t, 3> rgb = {128, 128, 128};
  std::vector<Observation> track;  // at most one observation per image, registered images only
  double error_px = 0;             // mean reprojection error over the track
};

struct GcpImageObservation {
  int image = -1;  // index into Reconstruction::images
  Eigen::Vector2d uv_px = Eigen::Vector2d::Zero();
};

struct ReconGcp {
  std::string id;
  api::GcpRole role = api::GcpRole::kControl;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();  // surveyed, local frame
  Eigen::Vector3d sigma_m = Eigen::Vector3d::Ones();
  std::vector<GcpImageObservation> observations;
  // Position in the model: adjusted (control) or triangulated after the adjustment (check);
  // nullopt when not (yet) estimated.
  std::optional<Eigen::Vector3d> estimated;
};

struct Reconstruction {
  std::string crs;                                   // the block's CRS
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // block CRS = local + origin
  std::vector<ReconSensor> sensors;
  std::vector<ReconImage> images;
  std::vector<Point3D> points;
  std::vector<ReconGcp> gcps;

  const Intrinsics& IntrinsicsOf(int image) const {
    return sensors[images[image].sensor].intrinsics;
  }
  int NumRegistered() const;
  size_t NumObservations() const;  // tie-point observations
};

// A local origin for a block: the median image centre rounded to whole metres (so the origin is
// easy to read in origin.json and applying it loses nothing).
Eigen::Vector3d ChooseLocalOrigin(const api::Block& block);

// Sensors, images (initial pose = prior, all registered) and GCPs of a block, shifted by
// `origin`; no points. InvalidArgument naming the image / GCP observation whose sensor or image
// is unknown.
absl::StatusOr<Reconstruction> ReconstructionFromBlock(const api::Block& block,
                                                       const Eigen::Vector3d& origin);

// The block with adjusted sensors and image poses written back in block coordinates
// (centre = local + origin); unregistered images keep their initial pose.
api::Block AdjustedBlock(const Reconstruction& reconstruction, const api::Block& block);

// Reprojection residual (projected − measured, px) of a point in an image, nullopt when the
// point is behind the camera.
std::optional<Eigen::Vector2d> ReprojectionResidual(const Reconstruction& reconstruction, int image,
                                                    const Eigen::Vector2d& uv_px,
                                                    const Eigen::Vector3d& xyz);

struct ReprojectionStats {
  size_t observations = 0;
  double rmse_px = 0;  // sqrt(mean(|residual|²)) over observations, both axes together
  double max_px = 0;
  std::map<std::string, size_t> observations_by_platform;  // keys api::PlatformName
  std::map<std::string, double> rmse_px_by_platform;
  nlohmann::json ToJson() const;
};

// Over every tie-point observation in a registered image; points behind a camera count with
// their full error measured as 1e6 px so they cannot hide.
ReprojectionStats ComputeReprojectionStats(const Reconstruction& reconstruction);

// Recomputes Point3D::error_px of every point.
void UpdatePointErrors(Reconstruction& reconstruction);

// Registered images per platform name.
std::map<std::string, int> RegisteredByPlatform(const Reconstruction& reconstruction);

}  // namespace citymesh::sfm
