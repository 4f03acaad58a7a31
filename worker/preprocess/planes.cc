// FindPlanes: voxel resampling, local normals, RANSAC of vertical and horizontal planes,
// in-plane connected pieces, corners.
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <random>

#include "worker/dense/cloud/cloud.h"
#include "worker/preprocess/preprocess.h"

namespace citymesh::preprocess {
namespace {

// Percentile of a copy (robust extent: a few stray inliers do not stretch the rectangle).
double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

// In-plane axes: u horizontal for façades (along the wall), x for horizontal planes.
std::pair<Eigen::Vector3d, Eigen::Vector3d> PlaneAxes(const Eigen::Vector3d& n) {
  Eigen::Vector3d u = Eigen::Vector3d::UnitZ().cross(n);
  if (u.norm() < 0.3) u = Eigen::Vector3d::UnitX() - n * n.x();
  u.normalize();
  return {u, n.cross(u).normalized()};
}

// RANSAC for a plane held vertical (façades: two samples and the vertical axis span it) or
// horizontal (roofs, ground: one sample). The second sample is drawn among the points within
// `neighbourhood_m` of the first, so small façades of a large block are found as readily as
// large ones. Iterations stop at `max_iterations` or when the best inlier share makes a better
// model unlikely (99 %). Debian's PCL has vertical / horizontal plane models
// (SACMODEL_PARALLEL_PLANE, SACMODEL_PERPENDICULAR_PLANE), but it allocates them with another
// Eigen alignment than a caller frees them with (AddressSanitizer: bad free in
// ~SACSegmentation); its free plane model, used before, tilted façades by 4-10° on the dense
// aerial surface and let 1 m points of ground and wall into one plane.
struct HeldPlaneFit {
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  double d = 0;
  std::vector<int> inliers;
};

HeldPlaneFit FitHeldPlane(const std::vector<Eigen::Vector3d>& points, bool vertical,
                          double threshold_m, int max_iterations, double neighbourhood_m,
                          std::mt19937& rng) {
  HeldPlaneFit best;
  const int n = static_cast<int>(points.size());
  if (n < 3) return best;
  std::uniform_int_distribution<int> pick(0, n - 1);
  // Neighbours for the second sample: the points of the first's grid cell and the 8 around it.
  std::map<std::pair<int64_t, int64_t>, std::vector<int>> cells;
  auto cell_of = [&](const Eigen::Vector3d& p) {
    return std::make_pair(static_cast<int64_t>(std::floor(p.x() / neighbourhood_m)),
                          static_cast<int64_t>(std::floor(p.y() / neighbourhood_m)));
  };
  if (vertical) {
    for (int i = 0; i < n; ++i) cells[cell_of(points[i])].push_back(i);
  }
  int best_count = 0;
  double needed = max_iterations;
  for (int it = 0; it < max_iterations && it < needed; ++it) {
    const Eigen::Vector3d& a = points[pick(rng)];
    Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
    if (vertical) {
      const auto [cx, cy] = cell_of(a);
      std::vector<const std::vector<int>*> around;
      size_t total = 0;
      for (int dx = -1; dx <= 1; ++dx) {
        for (int dy = -1; dy <= 1; ++dy) {
          auto found = cells.find({cx + dx, cy + dy});
          if (found != cells.end()) around.push_back(&found->second), total += found->second.size();
        }
      }
      size_t k = std::uniform_int_distribution<size_t>(0, total - 1)(rng);
      int j = 0;
      for (const std::vector<int>* list : around) {
        if (k < list->size()) {
          j = (*list)[k];
          break;
        }
        k -= list->size();
      }
      const Eigen::Vector3d along(points[j].x() - a.x(), points[j].y() - a.y(), 0);
      if (along.norm() < 0.5) continue;  // too close to fix a direction
      normal = Eigen::Vector3d(-along.y(), along.x(), 0).normalized();
    }
    const double d = normal.dot(a);
    int count = 0;
    for (const Eigen::Vector3d& p : points) count += std::abs(normal.dot(p) - d) <= threshold_m;
    if (count > best_count) {
      best_count = count;
      best.normal = normal;
      best.d = d;
      const double w = static_cast<double>(count) / n;
      const double w_s = vertical ? w * w : w;
      needed = w_s >= 1 ? 0 : std::log(0.01) / std::log(1 - std::max(w_s, 1e-12));
    }
  }
  // Refined on its inliers (least squares, held to the kind) and the inliers counted again: a
  // plane through two samples is tilted by their noise and misses the far ends of a wall.
  for (int round = 0; round < 3; ++round) {
    best.inliers.clear();
    for (int i = 0; i < n; ++i) {
      if (std::abs(best.normal.dot(points[i]) - best.d) <= threshold_m) best.inliers.push_back(i);
    }
    if (best.inliers.size() < 3 || round == 2) break;
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (int i : best.inliers) mean += points[i];
    mean /= best.inliers.size();
    if (vertical) {
      Eigen::Matrix2d cov = Eigen::Matrix2d::Zero();
      for (int i : best.inliers) {
        const Eigen::Vector2d q = (points[i] - mean).head<2>();
        cov += q * q.transpose();
      }
      const Eigen::Vector2d line_normal =
          Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(cov).eigenvectors().col(0);
      best.normal = Eigen::Vector3d(line_normal.x(), line_normal.y(), 0).normalized();
    }
    best.d = best.normal.dot(mean);
  }
  return best;
}

}  // namespace

absl::Status PlaneOptions::Check() const {
  if (!(sample_spacing_m > 0)) return absl::InvalidArgumentError("sample_spacing_m: must be > 0");
  if (!(distance_threshold_m > 0)) {
    return absl::InvalidArgumentError("distance_threshold_m: must be > 0");
  }
  if (ransac_iterations < 1) return absl::InvalidArgumentError("ransac_iterations: must be >= 1");
  if (min_points < 3) return absl::InvalidArgumentError("min_points: must be >= 3");
  if (!(connect_cell_m > 0)) return absl::InvalidArgumentError("connect_cell_m: must be > 0");
  if (max_planes < 1) return absl::InvalidArgumentError("max_planes: must be >= 1");
  if (!(normal_split_deg > 0 && normal_split_deg < 45)) {
    return absl::InvalidArgumentError("normal_split_deg: must be in (0, 45)");
  }
  return absl::OkStatus();
}

std::vector<Plane> FindPlanes(const PlaneOptions& options,
                              const std::vector<Eigen::Vector3d>& points,
                              const std::vector<Eigen::Vector3d>& toward_cameras,
                              std::vector<Eigen::Vector3d>* resampled_out) {
  // 1. Resample: centroid (and mean camera direction) per voxel.
  const dense::VoxelMeans voxels =
      dense::ThinToVoxels(points, toward_cameras, options.sample_spacing_m);
  const std::vector<Eigen::Vector3d>& samples = voxels.points;
  const std::vector<Eigen::Vector3d>& dirs = voxels.directions;
  if (resampled_out != nullptr) *resampled_out = samples;

  // 2. The local orientation of every sample: the normal of its neighbours within one cell
  // (3×3×3 cells, PCA). A sample on a vertical plane is a façade candidate, one on a horizontal
  // plane a roof (or ground) candidate, one with fewer than 4 neighbours (a sparse cloud's) is a
  // candidate for both, and the others (edges, clutter, slopes) for neither: as candidates they
  // made 200 spurious façades on tiny7b. RANSAC then runs on each kind apart,
  // held to vertical or horizontal planes: on one cloud of a city block the ground and the roofs
  // won every round (on tiny7b's dense aerial surface 100 of 100 planes, no façade).
  std::map<std::array<int64_t, 3>, int> sample_of;
  for (size_t i = 0; i < voxels.cells.size(); ++i) sample_of[voxels.cells[i]] = static_cast<int>(i);
  std::vector<int> facade_candidates, roof_candidates;
  {
    int i = 0;
    for (const auto& [kx, ky, kz] : voxels.cells) {
      std::vector<int> nb;
      for (int dx = -1; dx <= 1; ++dx) {
        for (int dy = -1; dy <= 1; ++dy) {
          for (int dz = -1; dz <= 1; ++dz) {
            auto it = sample_of.find({kx + dx, ky + dy, kz + dz});
            if (it != sample_of.end()) nb.push_back(it->second);
          }
        }
      }
      bool vertical = true, horizontal = true;  // isolated: both
      if (nb.size() >= 4) {
        vertical = horizontal = false;
        Eigen::Vector3d mean = Eigen::Vector3d::Zero();
        for (int k : nb) mean += samples[k];
        mean /= nb.size();
        Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
        for (int k : nb) cov += (samples[k] - mean) * (samples[k] - mean).transpose();
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
        const Eigen::Vector3d normal = eig.eigenvectors().col(0);
        // Planar: the smallest spread well below the middle one.
        if (eig.eigenvalues()(0) < 0.25 * eig.eigenvalues()(1)) {
          vertical = std::abs(normal.z()) < std::sin(options.normal_split_deg * M_PI / 180);
          horizontal = std::abs(normal.z()) > std::cos(options.normal_split_deg * M_PI / 180);
        }
      }
      if (vertical) facade_candidates.push_back(i);
      if (horizontal) roof_candidates.push_back(i);
      ++i;
    }
  }

  // 3. Iterative RANSAC on the points of one kind not yet explained.
  std::vector<Plane> planes;
  std::mt19937 rng(7);  // deterministic: the same cloud gives the same planes
  for (const bool want_facades : {true, false}) {
    std::vector<int> remaining = want_facades ? facade_candidates : roof_candidates;
    int found = 0;
    for (int round = 0; round < 4 * options.max_planes && found < options.max_planes &&
                        static_cast<int>(remaining.size()) >= options.min_points;
         ++round) {
      std::vector<Eigen::Vector3d> points_left;
      points_left.reserve(remaining.size());
      for (int i : remaining) points_left.push_back(samples[i]);
      const HeldPlaneFit fit =
          FitHeldPlane(points_left, want_facades, options.distance_threshold_m,
                       options.ransac_iterations, options.connect_cell_m * 4, rng);
      if (static_cast<int>(fit.inliers.size()) < options.min_points) break;
      Eigen::Vector3d n = fit.normal;
      double d = fit.d;
      std::vector<int> members;
      for (int k : fit.inliers) members.push_back(remaining[k]);
      std::vector<char> taken(samples.size(), 0);
      for (int m : members) taken[m] = 1;
      std::vector<int> rest;
      for (int i : remaining) {
        if (!taken[i]) rest.push_back(i);
      }
      remaining.swap(rest);

      const bool facade = want_facades;
      // Refitted to the final inliers, still exactly vertical or horizontal: a façade's normal
      // from the 2D line through its inliers' ground plan, the offset their median.
      if (facade) {
        Eigen::Vector2d mean = Eigen::Vector2d::Zero();
        for (int m : members) mean += samples[m].head<2>();
        mean /= members.size();
        Eigen::Matrix2d cov = Eigen::Matrix2d::Zero();
        for (int m : members) {
          const Eigen::Vector2d q = samples[m].head<2>() - mean;
          cov += q * q.transpose();
        }
        const Eigen::Vector2d line_normal =
            Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(cov).eigenvectors().col(0);
        Eigen::Vector3d vertical(line_normal.x(), line_normal.y(), 0);
        if (vertical.dot(n) < 0) vertical = -vertical;
        n = vertical.normalized();
      } else {
        n = Eigen::Vector3d(0, 0, n.z() < 0 ? -1 : 1);
      }
      {
        std::vector<double> offsets;
        for (int m : members) offsets.push_back(n.dot(samples[m]));
        d = Percentile(offsets, 0.5);
      }
      // Orientation: façades towards the cameras that see their points, horizontal planes up.
      if (facade) {
        Eigen::Vector3d toward = Eigen::Vector3d::Zero();
        for (int m : members) toward += dirs[m];
        if (toward.dot(n) < 0) n = -n, d = -d;
      } else if (n.z() < 0) {
        n = -n, d = -d;
      }
      const auto [u, v] = PlaneAxes(n);
      // 3. Connected pieces on a grid in the plane (two coplanar walls of different buildings
      // are different planes).
      std::map<std::pair<int64_t, int64_t>, std::vector<int>> grid;
      for (int m : members) {
        grid[{static_cast<int64_t>(std::floor(samples[m].dot(u) / options.connect_cell_m)),
              static_cast<int64_t>(std::floor(samples[m].dot(v) / options.connect_cell_m))}]
            .push_back(m);
      }
      std::map<std::pair<int64_t, int64_t>, int> label;
      for (const auto& [key, list] : grid) {
        if (label.count(key)) continue;
        std::vector<std::pair<int64_t, int64_t>> stack = {key};
        const int id = static_cast<int>(label.size());
        label[key] = id;
        std::vector<int> piece;
        while (!stack.empty()) {
          const auto c = stack.back();
          stack.pop_back();
          const auto& pts = grid.at(c);
          piece.insert(piece.end(), pts.begin(), pts.end());
          for (int du = -1; du <= 1; ++du) {
            for (int dv = -1; dv <= 1; ++dv) {
              const std::pair<int64_t, int64_t> nb{c.first + du, c.second + dv};
              if (grid.count(nb) && !label.count(nb)) {
                label[nb] = id;
                stack.push_back(nb);
              }
            }
          }
        }
        if (static_cast<int>(piece.size()) < options.min_points) continue;
        Plane plane;
        plane.normal = n;
        plane.d = d;
        plane.facade = facade;
        std::vector<double> us, vs;
        for (int m : piece) {
          plane.points.push_back(samples[m]);
          us.push_back(samples[m].dot(u));
          vs.push_back(samples[m].dot(v));
        }
        const double u0 = Percentile(us, 0.02), u1 = Percentile(us, 0.98);
        const double v0 = Percentile(vs, 0.02), v1 = Percentile(vs, 0.98);
        auto at = [&](double a, double b) -> Eigen::Vector3d { return a * u + b * v + d * n; };
        plane.corners = {at(u0, v0), at(u1, v0), at(u1, v1), at(u0, v1)};
        plane.centre = at(0.5 * (u0 + u1), 0.5 * (v0 + v1));
        planes.push_back(std::move(plane));
        if (++found >= options.max_planes) break;
      }
    }
  }
  return planes;
}

}  // namespace citymesh::preprocess
