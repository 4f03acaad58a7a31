#include "worker/sfm/cross/dsm.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace citymesh::sfm::cross {

absl::StatusOr<Dsm> Dsm::Rasterize(const std::vector<Eigen::Vector3d>& points_m, double cell_m,
                                   double percentile, double margin_m) {
  if (points_m.size() < 3) {
    return absl::InvalidArgumentError(
        absl::StrCat("DSM: need at least 3 aerial points, got ", points_m.size()));
  }
  if (!(cell_m > 0)) return absl::InvalidArgumentError("DSM: cell_m must be > 0");
  Eigen::Vector2d lo = points_m[0].head<2>(), hi = lo;
  for (const auto& p : points_m) {
    lo = lo.cwiseMin(p.head<2>());
    hi = hi.cwiseMax(p.head<2>());
  }
  Dsm dsm;
  dsm.cell_m_ = cell_m;
  dsm.min_xy_m_ = lo - Eigen::Vector2d::Constant(margin_m);
  const Eigen::Vector2d extent = hi - lo + Eigen::Vector2d::Constant(2 * margin_m);
  dsm.nx_ = static_cast<int>(std::ceil(extent.x() / cell_m)) + 1;
  dsm.ny_ = static_cast<int>(std::ceil(extent.y() / cell_m)) + 1;
  if (static_cast<double>(dsm.nx_) * dsm.ny_ > 2e8) {
    return absl::InvalidArgumentError(
        absl::StrCat("DSM: ", dsm.nx_, " x ", dsm.ny_, " cells is too large; raise cell_m"));
  }
  const size_t cells = static_cast<size_t>(dsm.nx_) * dsm.ny_;
  std::vector<std::vector<float>> per_cell(cells);
  for (const auto& p : points_m) {
    const int ix = static_cast<int>((p.x() - dsm.min_xy_m_.x()) / cell_m);
    const int iy = static_cast<int>((p.y() - dsm.min_xy_m_.y()) / cell_m);
    per_cell[static_cast<size_t>(iy) * dsm.nx_ + ix].push_back(static_cast<float>(p.z()));
  }
  const float kEmpty = std::numeric_limits<float>::quiet_NaN();
  dsm.z_m_.assign(cells, kEmpty);
  for (size_t i = 0; i < cells; ++i) {
    auto& zs = per_cell[i];
    if (zs.empty()) continue;
    const size_t k = std::min(zs.size() - 1, static_cast<size_t>(percentile * (zs.size() - 1)));
    std::nth_element(zs.begin(), zs.begin() + k, zs.end());
    dsm.z_m_[i] = zs[k];
  }
  return dsm;
}

absl::StatusOr<Dsm> Dsm::Build(const std::vector<Eigen::Vector3d>& points_m, double cell_m,
                               double percentile, double margin_m) {
  absl::StatusOr<Dsm> dsm = Rasterize(points_m, cell_m, percentile, margin_m);
  if (!dsm.ok()) return dsm.status();
  dsm->FillFromNeighbours(Fill::kLowest);
  dsm->UpdateRange();
  return dsm;
}

void Dsm::FillFromNeighbours(Fill rule) {
  std::vector<float> around;
  for (bool changed = true; changed;) {
    changed = false;
    std::vector<float> next = z_m_;
    for (int y = 0; y < ny_; ++y) {
      for (int x = 0; x < nx_; ++x) {
        const size_t i = static_cast<size_t>(y) * nx_ + x;
        if (!std::isnan(z_m_[i])) continue;
        around.clear();
        for (int dy = -1; dy <= 1; ++dy) {
          for (int dx = -1; dx <= 1; ++dx) {
            const int xx = x + dx, yy = y + dy;
            if (xx < 0 || yy < 0 || xx >= nx_ || yy >= ny_) continue;
            const float z = z_m_[static_cast<size_t>(yy) * nx_ + xx];
            if (!std::isnan(z)) around.push_back(z);
          }
        }
        if (around.empty()) continue;
        if (rule == Fill::kLowest) {
          next[i] = *std::min_element(around.begin(), around.end());
        } else {
          std::nth_element(around.begin(), around.begin() + around.size() / 2, around.end());
          next[i] = around[around.size() / 2];
        }
        changed = true;
      }
    }
    z_m_.swap(next);
  }
}

void Dsm::UpdateRange() {
  min_z_ = std::numeric_limits<double>::infinity();
  max_z_ = -std::numeric_limits<double>::infinity();
  for (float z : z_m_) {
    min_z_ = std::min<double>(min_z_, z);
    max_z_ = std::max<double>(max_z_, z);
  }
}

absl::StatusOr<Dsm> Dsm::BuildRepaired(const std::vector<Eigen::Vector3d>& points_m,
                                       const std::vector<Eigen::Vector3d>& ground_points_m,
                                       double cell_m, double percentile,
                                       const RepairOptions& repair, double margin_m) {
  absl::StatusOr<Dsm> built = Rasterize(points_m, cell_m, percentile, margin_m);
  if (!built.ok()) return built.status();
  Dsm dsm = std::move(*built);
  const float kEmpty = std::numeric_limits<float>::quiet_NaN();
  // Spikes: above the median of the filled cells around by more than spike_m.
  if (repair.spike_m > 0) {
    std::vector<float> next = dsm.z_m_;
    std::vector<float> around;
    for (int y = 0; y < dsm.ny_; ++y) {
      for (int x = 0; x < dsm.nx_; ++x) {
        const float z = dsm.z_m_[static_cast<size_t>(y) * dsm.nx_ + x];
        if (std::isnan(z)) continue;
        around.clear();
        for (int dy = -2; dy <= 2; ++dy) {
          for (int dx = -2; dx <= 2; ++dx) {
            const int xx = x + dx, yy = y + dy;
            if (xx < 0 || yy < 0 || xx >= dsm.nx_ || yy >= dsm.ny_) continue;
            const float zz = dsm.z_m_[static_cast<size_t>(yy) * dsm.nx_ + xx];
            if (!std::isnan(zz)) around.push_back(zz);
          }
        }
        std::nth_element(around.begin(), around.begin() + around.size() / 2, around.end());
        // A cell alone in its window is one stray point: not a surface either.
        if (around.size() == 1 || z > around[around.size() / 2] + repair.spike_m) {
          next[static_cast<size_t>(y) * dsm.nx_ + x] = kEmpty;
        }
      }
    }
    dsm.z_m_.swap(next);
  }
  // The ground from the terrestrial points, on a coarse grid over the same area.
  if (!ground_points_m.empty() && repair.ground_cell_m > 0) {
    const int gx = static_cast<int>(std::ceil(dsm.nx_ * cell_m / repair.ground_cell_m)) + 1;
    const int gy = static_cast<int>(std::ceil(dsm.ny_ * cell_m / repair.ground_cell_m)) + 1;
    std::vector<std::vector<float>> per_cell(static_cast<size_t>(gx) * gy);
    for (const auto& p : ground_points_m) {
      const double fx = (p.x() - dsm.min_xy_m_.x()) / repair.ground_cell_m;
      const double fy = (p.y() - dsm.min_xy_m_.y()) / repair.ground_cell_m;
      if (fx < 0 || fy < 0 || fx >= gx || fy >= gy) continue;
      per_cell[static_cast<size_t>(fy) * gx + static_cast<size_t>(fx)].push_back(
          static_cast<float>(p.z()));
    }
    Dsm ground;
    ground.nx_ = gx;
    ground.ny_ = gy;
    ground.z_m_.assign(per_cell.size(), kEmpty);
    for (size_t i = 0; i < per_cell.size(); ++i) {
      auto& zs = per_cell[i];
      if (zs.size() < 3) continue;
      const size_t k = static_cast<size_t>(repair.ground_percentile * (zs.size() - 1));
      std::nth_element(zs.begin(), zs.begin() + k, zs.end());
      ground.z_m_[i] = zs[k];
    }
    {
      for (int y = 0; y < dsm.ny_; ++y) {
        for (int x = 0; x < dsm.nx_; ++x) {
          float& z = dsm.z_m_[static_cast<size_t>(y) * dsm.nx_ + x];
          const int cx = static_cast<int>((x + 0.5) * cell_m / repair.ground_cell_m);
          const int cy = static_cast<int>((y + 0.5) * cell_m / repair.ground_cell_m);
          const float g =
              ground.z_m_[static_cast<size_t>(std::min(cy, gy - 1)) * gx + std::min(cx, gx - 1)];
          // Empty cells take the ground; so does an aerial cell below it (a mismatch under the
          // street).
          if (!std::isnan(g) && (std::isnan(z) || z < g)) z = g;
        }
      }
    }
  }
  dsm.FillFromNeighbours(Fill::kMedian);
  dsm.UpdateRange();
  return dsm;
}

std::optional<double> Dsm::HeightAt(double x_m, double y_m) const {
  const double fx = (x_m - min_xy_m_.x()) / cell_m_, fy = (y_m - min_xy_m_.y()) / cell_m_;
  if (fx < 0 || fy < 0 || fx >= nx_ || fy >= ny_) return std::nullopt;
  return z_m_[static_cast<size_t>(fy) * nx_ + static_cast<size_t>(fx)];
}

bool Dsm::Below(const Eigen::Vector3d& p) const {
  const auto h = HeightAt(p.x(), p.y());
  return h && p.z() < *h;
}

std::optional<double> Dsm::FirstHit(const Eigen::Vector3d& origin_m, const Eigen::Vector3d& dir,
                                    double t_begin, double t_end, bool skip_inside) const {
  // A quarter cell step cannot jump over a cell, so no step is missed (corners aside).
  const double step = 0.25 * cell_m_;
  bool outside_seen = !skip_inside || !Below(origin_m + t_begin * dir);
  double t_prev = t_begin;
  for (double t = t_begin; t <= t_end; t += step) {
    const Eigen::Vector3d p = origin_m + t * dir;
    const double fx = (p.x() - min_xy_m_.x()) / cell_m_, fy = (p.y() - min_xy_m_.y()) / cell_m_;
    if (fx < 0 || fy < 0 || fx >= nx_ || fy >= ny_) return std::nullopt;
    // Above every cell and climbing: nothing more to hit.
    if (p.z() > max_z_ && dir.z() >= 0) return std::nullopt;
    const bool below = p.z() < z_m_[static_cast<size_t>(fy) * nx_ + static_cast<size_t>(fx)];
    if (!below) {
      outside_seen = true;
    } else if (outside_seen) {
      double a = t_prev, b = t;  // a outside, b below
      for (int i = 0; i < 12 && b - a > 0.005; ++i) {
        const double m = 0.5 * (a + b);
        (Below(origin_m + m * dir) ? b : a) = m;
      }
      return a;
    }
    t_prev = t;
  }
  return std::nullopt;
}

std::optional<Eigen::Vector3d> Dsm::CastRay(const Eigen::Vector3d& origin_m,
                                            const Eigen::Vector3d& dir, double max_range_m) const {
  const auto t = FirstHit(origin_m, dir, 0.0, max_range_m, /*skip_inside=*/true);
  if (!t) return std::nullopt;
  return origin_m + *t * dir;
}

bool Dsm::Visible(const Eigen::Vector3d& point_m, const Eigen::Vector3d& eye_m) const {
  const Eigen::Vector3d d = eye_m - point_m;
  const double length = d.norm();
  if (length <= 0) return true;
  const Eigen::Vector3d dir = d / length;
  // Start a little off the surface (CastRay's hits sit within 1 cm outside it) and lift the ray
  // by a tolerance, so that the noise of neighbouring ground cells does not hide a point.
  constexpr double kToleranceM = 0.3;
  const Eigen::Vector3d start = point_m + Eigen::Vector3d(0, 0, kToleranceM);
  const double t0 = 0.05 * cell_m_;
  if (Below(start + t0 * dir)) return false;
  return !FirstHit(start, dir, t0, length, /*skip_inside=*/false).has_value();
}

}  // namespace citymesh::sfm::cross
