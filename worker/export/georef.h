// Georeference of the job's local frame: sfm/origin.json (block CRS = local + origin) and the
// placement of the local frame in ECEF (EPSG:4978) for the 3D Tiles root transform, with PROJ.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <filesystem>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace citymesh::exporter {

struct Origin {
  std::string crs = "LOCAL";  // "EPSG:nnnn" (anything PROJ accepts) or "LOCAL"
  Eigen::Vector3d origin_m = Eigen::Vector3d::Zero();
  bool georeferenced() const { return crs != "LOCAL"; }
};
// {"crs": "...", "origin": [x, y, z]}; errors name the file and the field.
absl::StatusOr<Origin> ReadOriginJson(const std::filesystem::path& path);

// Block CRS → ECEF (EPSG:4978) through PROJ, axis order normalised to easting/longitude first.
class CrsToEcef {
 public:
  static absl::StatusOr<CrsToEcef> Create(const std::string& crs);
  CrsToEcef(CrsToEcef&&) noexcept;
  CrsToEcef& operator=(CrsToEcef&&) noexcept;
  ~CrsToEcef();
  absl::StatusOr<Eigen::Vector3d> Transform(const Eigen::Vector3d& block_m) const;
  // ECEF → geodetic (WGS 84 longitude and latitude in degrees, ellipsoidal height in metres).
  static Eigen::Vector3d EcefToLonLatH(const Eigen::Vector3d& ecef_m);

 private:
  struct Impl;
  explicit CrsToEcef(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The affine map ecef = A · local + t closest (least squares over a 5×5×3 grid of points spanning
// `local_box`) to PROJ's exact block CRS → ECEF transform of origin + local. It is the east-north-
// up frame at the box centre times the projection's scale and grid convergence; what it cannot
// follow is the Earth's curvature (≈ d²/2R, 8 mm at 320 m from the centre), reported as
// max_error_m over the grid plus the box corners and edge midpoints.
struct EcefPlacement {
  Eigen::Matrix4d ecef_from_local = Eigen::Matrix4d::Identity();
  double max_error_m = 0;
  Eigen::Vector3d center_lon_lat_h = Eigen::Vector3d::Zero();  // degrees, degrees, metres
  double scale = 1;            // mean column norm of A (projection scale at the centre)
  double convergence_deg = 0;  // angle from local +y to true north, clockwise positive
  // Column-major 16 numbers, as 3D Tiles `transform` wants them.
  std::array<double, 16> ColumnMajor() const;
};
absl::StatusOr<EcefPlacement> ComputeEcefPlacement(const Origin& origin,
                                                   const Eigen::AlignedBox3d& local_box);

}  // namespace citymesh::exporter
