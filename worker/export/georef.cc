#include "worker/export/georef.h"

#include <proj.h>

#include <cmath>
#include <fstream>
#include <numbers>
#include <vector>

#include "absl/strings/str_cat.h"
#include "nlohmann/json.hpp"

namespace citymesh::exporter {

absl::StatusOr<Origin> ReadOriginJson(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path.string()));
  nlohmann::json j = nlohmann::json::parse(in, nullptr, false);
  if (j.is_discarded() || !j.is_object()) {
    return absl::InvalidArgumentError(absl::StrCat(path.string(), ": not a JSON object"));
  }
  Origin o;
  if (!j.contains("crs") || !j["crs"].is_string() || j["crs"].get<std::string>().empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(path.string(), ": field 'crs' must be a non-empty string"));
  }
  o.crs = j["crs"].get<std::string>();
  const nlohmann::json& a = j.contains("origin") ? j["origin"] : nlohmann::json();
  if (!a.is_array() || a.size() != 3 || !a[0].is_number() || !a[1].is_number() ||
      !a[2].is_number()) {
    return absl::InvalidArgumentError(
        absl::StrCat(path.string(), ": field 'origin' must be an array of 3 numbers"));
  }
  o.origin_m = {a[0].get<double>(), a[1].get<double>(), a[2].get<double>()};
  if (!o.origin_m.allFinite()) {
    return absl::InvalidArgumentError(absl::StrCat(path.string(), ": field 'origin' not finite"));
  }
  return o;
}

struct CrsToEcef::Impl {
  PJ_CONTEXT* ctx = nullptr;
  PJ* pj = nullptr;
  ~Impl() {
    if (pj != nullptr) proj_destroy(pj);
    if (ctx != nullptr) proj_context_destroy(ctx);
  }
};

CrsToEcef::CrsToEcef(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
CrsToEcef::CrsToEcef(CrsToEcef&&) noexcept = default;
CrsToEcef& CrsToEcef::operator=(CrsToEcef&&) noexcept = default;
CrsToEcef::~CrsToEcef() = default;

absl::StatusOr<CrsToEcef> CrsToEcef::Create(const std::string& crs) {
  auto impl = std::make_unique<Impl>();
  impl->ctx = proj_context_create();
  proj_log_level(impl->ctx, PJ_LOG_NONE);
  PJ* raw = proj_create_crs_to_crs(impl->ctx, crs.c_str(), "EPSG:4978", nullptr);
  if (raw == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat("crs '", crs, "': PROJ cannot build a transformation to EPSG:4978 (",
                     proj_context_errno_string(impl->ctx, proj_context_errno(impl->ctx)), ")"));
  }
  impl->pj = proj_normalize_for_visualization(impl->ctx, raw);
  proj_destroy(raw);
  if (impl->pj == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat("crs '", crs, "': PROJ normalisation failed"));
  }
  return CrsToEcef(std::move(impl));
}

absl::StatusOr<Eigen::Vector3d> CrsToEcef::Transform(const Eigen::Vector3d& block_m) const {
  PJ_COORD c = proj_coord(block_m.x(), block_m.y(), block_m.z(), 0);
  proj_errno_reset(impl_->pj);
  PJ_COORD r = proj_trans(impl_->pj, PJ_FWD, c);
  if (proj_errno(impl_->pj) != 0 || !std::isfinite(r.xyz.x) || r.xyz.x == HUGE_VAL) {
    return absl::InvalidArgumentError(
        absl::StrCat("PROJ cannot transform (", block_m.x(), ", ", block_m.y(), ", ", block_m.z(),
                     "): ", proj_context_errno_string(impl_->ctx, proj_errno(impl_->pj))));
  }
  return Eigen::Vector3d(r.xyz.x, r.xyz.y, r.xyz.z);
}

Eigen::Vector3d CrsToEcef::EcefToLonLatH(const Eigen::Vector3d& p) {
  // Bowring's iteration on WGS 84; sub-millimetre after a few steps.
  const double a = 6378137.0, f = 1 / 298.257223563, e2 = f * (2 - f);
  const double lon = std::atan2(p.y(), p.x());
  const double r = std::hypot(p.x(), p.y());
  double lat = std::atan2(p.z(), r * (1 - e2)), h = 0;
  for (int i = 0; i < 8; ++i) {
    const double n = a / std::sqrt(1 - e2 * std::sin(lat) * std::sin(lat));
    h = r / std::cos(lat) - n;
    lat = std::atan2(p.z(), r * (1 - e2 * n / (n + h)));
  }
  constexpr double kDeg = 180.0 / std::numbers::pi;
  return {lon * kDeg, lat * kDeg, h};
}

std::array<double, 16> EcefPlacement::ColumnMajor() const {
  std::array<double, 16> out;
  for (int c = 0; c < 4; ++c) {
    for (int r = 0; r < 4; ++r) out[c * 4 + r] = ecef_from_local(r, c);
  }
  return out;
}

absl::StatusOr<EcefPlacement> ComputeEcefPlacement(const Origin& origin,
                                                   const Eigen::AlignedBox3d& local_box) {
  if (!origin.georeferenced()) {
    return absl::InvalidArgumentError("crs is LOCAL: the local frame has no ECEF placement");
  }
  if (local_box.isEmpty()) return absl::InvalidArgumentError("empty bounding box");
  absl::StatusOr<CrsToEcef> proj = CrsToEcef::Create(origin.crs);
  if (!proj.ok()) return proj.status();
  const Eigen::Vector3d center = local_box.center();
  // Half sizes of at least 1 m, so that a flat or tiny box still fixes all three axes.
  const Eigen::Vector3d half = (local_box.sizes() / 2).cwiseMax(1.0);
  absl::StatusOr<Eigen::Vector3d> ecef_center = proj->Transform(origin.origin_m + center);
  if (!ecef_center.ok()) return ecef_center.status();

  std::vector<Eigen::Vector3d> local, ecef;  // relative to center / ecef_center
  for (int i = -2; i <= 2; ++i) {
    for (int j = -2; j <= 2; ++j) {
      for (int k = -1; k <= 1; ++k) {
        const Eigen::Vector3d d(half.x() * i / 2, half.y() * j / 2, half.z() * k);
        absl::StatusOr<Eigen::Vector3d> e = proj->Transform(origin.origin_m + center + d);
        if (!e.ok()) return e.status();
        local.push_back(d);
        ecef.push_back(*e - *ecef_center);
      }
    }
  }
  // Least squares for [A | b]: ecef_rel = A · local_rel + b.
  Eigen::MatrixXd m(local.size(), 4), rhs(local.size(), 3);
  for (size_t n = 0; n < local.size(); ++n) {
    m.row(n) << local[n].transpose(), 1.0;
    rhs.row(n) = ecef[n].transpose();
  }
  const Eigen::MatrixXd x = m.colPivHouseholderQr().solve(rhs);  // 4×3
  const Eigen::Matrix3d a = x.topRows(3).transpose();
  const Eigen::Vector3d b = x.row(3).transpose();
  EcefPlacement out;
  out.ecef_from_local.topLeftCorner<3, 3>() = a;
  // ecef = ecef_center + b + A (local − center)
  out.ecef_from_local.topRightCorner<3, 1>() = *ecef_center + b - a * center;
  for (size_t n = 0; n < local.size(); ++n) {
    out.max_error_m = std::max(out.max_error_m, (a * local[n] + b - ecef[n]).norm());
  }
  out.center_lon_lat_h = CrsToEcef::EcefToLonLatH(*ecef_center);
  out.scale = (a.col(0).norm() + a.col(1).norm() + a.col(2).norm()) / 3;
  // North at the centre: the ENU frame's n axis; convergence is the angle of local +y from it.
  const double lon = out.center_lon_lat_h.x() * std::numbers::pi / 180;
  const double lat = out.center_lon_lat_h.y() * std::numbers::pi / 180;
  const Eigen::Vector3d east(-std::sin(lon), std::cos(lon), 0);
  const Eigen::Vector3d north(-std::sin(lat) * std::cos(lon), -std::sin(lat) * std::sin(lon),
                              std::cos(lat));
  const Eigen::Vector3d y = a.col(1);
  out.convergence_deg = std::atan2(y.dot(east), y.dot(north)) * 180 / std::numbers::pi;
  return out;
}

}  // namespace citymesh::exporter
