// FindPlanes: voxel resampling, PCL RANSAC plane extraction, in-plane connected pieces, corners.
// The only translation unit of this library that includes PCL (compile time).
#include <pcl/ModelCoefficients.h>
#include <pcl/point_types.h>
#include <pcl/sample_consensus/method_types.h>
#include <pcl/sample_consensus/model_types.h>
#include <pcl/segmentation/sac_segmentation.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <map>
#include <tuple>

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
  if (!(axis_tolerance_deg >= 0 && axis_tolerance_deg < 45)) {
    return absl::InvalidArgumentError("axis_tolerance_deg: must be in [0, 45)");
  }
  return absl::OkStatus();
}

std::vector<Plane> FindPlanes(const PlaneOptions& options,
                              const std::vector<Eigen::Vector3d>& points,
                              const std::vector<Eigen::Vector3d>& toward_cameras,
                              std::vector<Eigen::Vector3d>* resampled_out) {
  // 1. Resample: centroid (and mean camera direction) per voxel.
  struct Cell {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero(), dir = Eigen::Vector3d::Zero();
    int n = 0;
  };
  std::map<std::tuple<int64_t, int64_t, int64_t>, Cell> cells;
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3d& p = points[i];
    const auto key =
        std::make_tuple(static_cast<int64_t>(std::floor(p.x() / options.sample_spacing_m)),
                        static_cast<int64_t>(std::floor(p.y() / options.sample_spacing_m)),
                        static_cast<int64_t>(std::floor(p.z() / options.sample_spacing_m)));
    Cell& c = cells[key];
    c.sum += p;
    if (i < toward_cameras.size()) c.dir += toward_cameras[i];
    ++c.n;
  }
  std::vector<Eigen::Vector3d> samples, dirs;
  for (const auto& [key, c] : cells) {
    samples.push_back(c.sum / c.n);
    dirs.push_back(c.dir.norm() > 0 ? Eigen::Vector3d(c.dir.normalized())
                                    : Eigen::Vector3d::Zero());
  }
  if (resampled_out != nullptr) *resampled_out = samples;

  // 2. The local orientation of every sample: the normal of its neighbours within one cell
  // (3×3×3 cells, PCA). A sample on a vertical plane is a façade candidate, one on a horizontal
  // plane a roof (or ground) candidate, one with fewer than 4 neighbours (a sparse cloud's) is a
  // candidate for both, and the others (edges, clutter, slopes) for neither: as candidates they
  // made 200 spurious façades on tiny7b. RANSAC then runs on each kind apart,
  // held to vertical or horizontal planes: on one cloud of a city block the ground and the roofs
  // won every round (on tiny7b's dense aerial surface 100 of 100 planes, no façade).
  std::map<std::tuple<int64_t, int64_t, int64_t>, int> sample_of;
  {
    int i = 0;
    for (const auto& [key, c] : cells) sample_of[key] = i++;
  }
  std::vector<int> facade_candidates, roof_candidates;
  {
    int i = 0;
    for (const auto& [key, c] : cells) {
      const auto [kx, ky, kz] = key;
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
  const double cos_tol = std::cos(options.axis_tolerance_deg * M_PI / 180);
  for (const bool want_facades : {true, false}) {
    std::vector<int> remaining = want_facades ? facade_candidates : roof_candidates;
    int found = 0;
    for (int round = 0; round < 4 * options.max_planes && found < options.max_planes &&
                        static_cast<int>(remaining.size()) >= options.min_points;
         ++round) {
      pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
      cloud->reserve(remaining.size());
      for (int i : remaining) {
        cloud->push_back(pcl::PointXYZ(static_cast<float>(samples[i].x()),
                                       static_cast<float>(samples[i].y()),
                                       static_cast<float>(samples[i].z())));
      }
      pcl::SACSegmentation<pcl::PointXYZ> seg;
      seg.setOptimizeCoefficients(true);
      // Façades: planes parallel to the vertical axis; roofs and ground: perpendicular to it.
      seg.setModelType(want_facades ? pcl::SACMODEL_PARALLEL_PLANE
                                    : pcl::SACMODEL_PERPENDICULAR_PLANE);
      seg.setAxis(Eigen::Vector3f::UnitZ());
      seg.setEpsAngle(options.axis_tolerance_deg * M_PI / 180);
      seg.setMethodType(pcl::SAC_RANSAC);
      seg.setDistanceThreshold(options.distance_threshold_m);
      seg.setMaxIterations(options.ransac_iterations);
      seg.setInputCloud(cloud);
      pcl::PointIndices inliers;
      pcl::ModelCoefficients coefficients;
      seg.segment(inliers, coefficients);
      if (static_cast<int>(inliers.indices.size()) < options.min_points ||
          coefficients.values.size() != 4) {
        break;
      }
      Eigen::Vector3d n(coefficients.values[0], coefficients.values[1], coefficients.values[2]);
      const double norm = n.norm();
      if (!(norm > 0)) break;
      n /= norm;
      double d = -coefficients.values[3] / norm;
      std::vector<int> members;
      for (int k : inliers.indices) members.push_back(remaining[k]);
      std::vector<char> taken(samples.size(), 0);
      for (int m : members) taken[m] = 1;
      std::vector<int> rest;
      for (int i : remaining) {
        if (!taken[i]) rest.push_back(i);
      }
      remaining.swap(rest);

      const bool facade = std::abs(n.z()) < std::sin(options.axis_tolerance_deg * M_PI / 180);
      const bool horizontal = std::abs(n.z()) > cos_tol;
      if (!facade && !horizontal) continue;  // a slanted fit across structures
      // Held exactly vertical (façades) or horizontal (roofs, ground), refitted to the inliers:
      // the normal a façade's 2D line through its inliers' ground plan, the offset their median.
      // RANSAC's free tilt within axis_tolerance_deg followed the noise of the dense aerial
      // surface (small7: façades 4-10° off, so beyond the 5° that counts as found).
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
