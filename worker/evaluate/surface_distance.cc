// The one translation unit that instantiates CGAL's AABB tree for the evaluate module, so the
// heavy templates compile once.
#include "worker/evaluate/surface_distance.h"

#include <CGAL/AABB_traits.h>
#include <CGAL/AABB_tree.h>
#include <CGAL/AABB_triangle_primitive.h>
#include <CGAL/Simple_cartesian.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <atomic>
#include <cmath>
#include <exception>
#include <string>

#include "absl/strings/str_cat.h"

namespace citymesh::evaluate {
namespace {

// Simple_cartesian<double>: distances need no exact predicates, and it is the fastest kernel.
using Kernel = CGAL::Simple_cartesian<double>;
using Triangles = std::vector<Kernel::Triangle_3>;
using Primitive = CGAL::AABB_triangle_primitive<Kernel, Triangles::const_iterator>;
using Tree = CGAL::AABB_tree<CGAL::AABB_traits<Kernel, Primitive>>;

Kernel::Point_3 ToCgal(const Eigen::Vector3d& p) { return {p.x(), p.y(), p.z()}; }

double Percentile(const std::vector<double>& sorted, double q) {
  if (sorted.empty()) return 0;
  const double position = q * static_cast<double>(sorted.size() - 1);
  const size_t lower = static_cast<size_t>(std::floor(position));
  const size_t upper = std::min(lower + 1, sorted.size() - 1);
  const double t = position - static_cast<double>(lower);
  return sorted[lower] + t * (sorted[upper] - sorted[lower]);
}

double PolygonArea(const std::vector<Eigen::Vector3d>& polygon) {
  if (polygon.size() < 3) return 0;
  Eigen::Vector3d twice_area = Eigen::Vector3d::Zero();
  for (size_t i = 1; i + 1 < polygon.size(); ++i) {
    twice_area += (polygon[i] - polygon[0]).cross(polygon[i + 1] - polygon[0]);
  }
  return 0.5 * twice_area.norm();
}

// Keeps the part of a convex polygon where sign · (p[axis] − bound) ≤ 0.
std::vector<Eigen::Vector3d> ClipByPlane(const std::vector<Eigen::Vector3d>& polygon, int axis,
                                         double bound, double sign) {
  std::vector<Eigen::Vector3d> out;
  out.reserve(polygon.size() + 2);
  for (size_t i = 0; i < polygon.size(); ++i) {
    const Eigen::Vector3d& a = polygon[i];
    const Eigen::Vector3d& b = polygon[(i + 1) % polygon.size()];
    const double da = sign * (a[axis] - bound);
    const double db = sign * (b[axis] - bound);
    if (da <= 0) out.push_back(a);
    if ((da < 0 && db > 0) || (da > 0 && db < 0)) {
      out.push_back(a + (b - a) * (da / (da - db)));
    }
  }
  return out;
}

bool FaceValid(const dense::TriangleMesh& mesh, const std::array<uint32_t, 3>& face) {
  return face[0] < mesh.vertices.size() && face[1] < mesh.vertices.size() &&
         face[2] < mesh.vertices.size();
}

}  // namespace

struct SurfaceDistanceIndex::Impl {
  Triangles triangles;  // the tree holds iterators into this vector: never resized after Build
  Tree tree;
  int64_t skipped_degenerate = 0;
};

SurfaceDistanceIndex::SurfaceDistanceIndex(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
SurfaceDistanceIndex::~SurfaceDistanceIndex() = default;

int64_t SurfaceDistanceIndex::triangles() const {
  return static_cast<int64_t>(impl_->triangles.size());
}
int64_t SurfaceDistanceIndex::skipped_degenerate() const { return impl_->skipped_degenerate; }

absl::StatusOr<std::unique_ptr<SurfaceDistanceIndex>> SurfaceDistanceIndex::Build(
    const dense::TriangleMesh& mesh) {
  auto impl = std::make_unique<Impl>();
  impl->triangles.reserve(mesh.faces.size());
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    const auto& face = mesh.faces[f];
    if (!FaceValid(mesh, face)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "mesh face ", f, " indexes a vertex beyond the ", mesh.vertices.size(), " vertices"));
    }
    Kernel::Triangle_3 triangle(ToCgal(mesh.vertices[face[0]]), ToCgal(mesh.vertices[face[1]]),
                                ToCgal(mesh.vertices[face[2]]));
    if (triangle.is_degenerate()) {
      ++impl->skipped_degenerate;
      continue;
    }
    impl->triangles.push_back(triangle);
  }
  if (impl->triangles.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("mesh has no non-degenerate triangle (",
                                                   mesh.faces.size(),
                                                   " faces), nothing to measure to"));
  }
  try {
    impl->tree.insert(impl->triangles.cbegin(), impl->triangles.cend());
    // Built here, before any query, so concurrent queries only read the tree.
    impl->tree.build();
    impl->tree.accelerate_distance_queries();
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("building the AABB tree failed: ", e.what()));
  }
  return std::unique_ptr<SurfaceDistanceIndex>(new SurfaceDistanceIndex(std::move(impl)));
}

absl::StatusOr<std::vector<double>> SurfaceDistanceIndex::Distances(
    const std::vector<Eigen::Vector3d>& points) const {
  for (size_t i = 0; i < points.size(); ++i) {
    if (!points[i].allFinite()) {
      return absl::InvalidArgumentError(absl::StrCat("point ", i, " is not finite"));
    }
  }
  std::vector<double> distances(points.size(), 0.0);
  if (points.empty()) return distances;
  std::atomic<bool> failed{false};
  std::string failure;
  tbb::parallel_for(tbb::blocked_range<size_t>(0, points.size(), 256),
                    [&](const tbb::blocked_range<size_t>& range) {
                      try {
                        for (size_t i = range.begin(); i != range.end(); ++i) {
                          distances[i] = std::sqrt(impl_->tree.squared_distance(ToCgal(points[i])));
                        }
                      } catch (const std::exception& e) {
                        if (!failed.exchange(true)) failure = e.what();
                      }
                    });
  if (failed) return absl::InternalError(absl::StrCat("distance query failed: ", failure));
  return distances;
}

absl::StatusOr<std::vector<double>> PointToMeshDistances(const std::vector<Eigen::Vector3d>& points,
                                                         const dense::TriangleMesh& mesh) {
  auto index = SurfaceDistanceIndex::Build(mesh);
  if (!index.ok()) return index.status();
  return (*index)->Distances(points);
}

DistanceStats ComputeDistanceStats(const std::vector<double>& distances, double histogram_max_m,
                                   int histogram_bins) {
  DistanceStats stats;
  stats.histogram_max_m = histogram_max_m > 0 ? histogram_max_m : 1.0;
  stats.histogram.assign(std::max(histogram_bins, 1), 0);
  std::vector<double> sorted;
  sorted.reserve(distances.size());
  for (double d : distances) {
    if (std::isfinite(d) && d >= 0) sorted.push_back(d);
  }
  if (sorted.empty()) return stats;
  std::sort(sorted.begin(), sorted.end());
  stats.count = static_cast<int64_t>(sorted.size());
  double sum = 0, sum_squares = 0;
  const double bin_width = stats.histogram_max_m / static_cast<double>(stats.histogram.size());
  for (double d : sorted) {
    sum += d;
    sum_squares += d * d;
    if (d >= stats.histogram_max_m) {
      ++stats.above_histogram;
    } else {
      const size_t bin = std::min(static_cast<size_t>(d / bin_width), stats.histogram.size() - 1);
      ++stats.histogram[bin];
    }
  }
  stats.mean = sum / static_cast<double>(stats.count);
  stats.rmse = std::sqrt(sum_squares / static_cast<double>(stats.count));
  stats.median = Percentile(sorted, 0.5);
  stats.p90 = Percentile(sorted, 0.9);
  stats.p95 = Percentile(sorted, 0.95);
  stats.max = sorted.back();
  return stats;
}

nlohmann::json DistanceStats::ToJson() const {
  return {{"count", count},         {"mean_m", mean},
          {"median_m", median},     {"rmse_m", rmse},
          {"p90_m", p90},           {"p95_m", p95},
          {"max_m", max},           {"histogram_max_m", histogram_max_m},
          {"histogram", histogram}, {"above_histogram", above_histogram}};
}

double MeshArea(const dense::TriangleMesh& mesh) {
  double area = 0;
  for (const auto& face : mesh.faces) {
    if (!FaceValid(mesh, face)) continue;
    const Eigen::Vector3d& a = mesh.vertices[face[0]];
    area += 0.5 * (mesh.vertices[face[1]] - a).cross(mesh.vertices[face[2]] - a).norm();
  }
  return area;
}

std::vector<Eigen::Vector3d> ClipTriangleToBox(const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                               const Eigen::Vector3d& c, const AxisBox& box) {
  const Eigen::Vector3d lo = a.cwiseMin(b).cwiseMin(c);
  const Eigen::Vector3d hi = a.cwiseMax(b).cwiseMax(c);
  if ((hi.array() < box.min.array()).any() || (lo.array() > box.max.array()).any()) return {};
  std::vector<Eigen::Vector3d> polygon = {a, b, c};
  if ((lo.array() >= box.min.array()).all() && (hi.array() <= box.max.array()).all()) {
    return polygon;
  }
  for (int axis = 0; axis < 3 && polygon.size() >= 3; ++axis) {
    polygon = ClipByPlane(polygon, axis, box.max[axis], 1.0);
    if (polygon.size() >= 3) polygon = ClipByPlane(polygon, axis, box.min[axis], -1.0);
  }
  if (polygon.size() < 3) polygon.clear();
  return polygon;
}

double MeshAreaInBox(const dense::TriangleMesh& mesh, const AxisBox& box) {
  double area = 0;
  for (const auto& face : mesh.faces) {
    if (!FaceValid(mesh, face)) continue;
    area += PolygonArea(ClipTriangleToBox(mesh.vertices[face[0]], mesh.vertices[face[1]],
                                          mesh.vertices[face[2]], box));
  }
  return area;
}

}  // namespace citymesh::evaluate
