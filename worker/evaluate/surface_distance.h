// Distances between point sets and triangle meshes, and mesh area inside a box: the measurements
// behind the report's cloud-to-mesh figures (DESIGN.md §3 evaluate, paper 3.2) and the mesh
// stage's tests (issue [D]: "mean unsigned distance from the reference LiDAR to the mesh", "mesh
// area inside the block ≤ 1.3× the true area").
//
// Distances are unsigned and exact to the nearest triangle (CGAL AABB tree, double precision), so
// points and meshes may be in the local frame or in block CRS coordinates, as long as both are in
// the same one.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/dense/cloud/cloud.h"

namespace citymesh::evaluate {

// A search structure over one mesh, for callers that query it many times (per report region)
// without rebuilding the tree. Thread-safe once built; queries run on TBB's threads.
class SurfaceDistanceIndex {
 public:
  // InvalidArgument when the mesh has no non-degenerate triangle, or a face indexes a vertex
  // that does not exist. Degenerate (zero-area) faces are skipped: their points lie on edges of
  // the faces around them.
  static absl::StatusOr<std::unique_ptr<SurfaceDistanceIndex>> Build(
      const dense::TriangleMesh& mesh);
  ~SurfaceDistanceIndex();

  // Unsigned distance from each point to the nearest triangle, in the points' order.
  // InvalidArgument naming the index of the first non-finite point.
  absl::StatusOr<std::vector<double>> Distances(const std::vector<Eigen::Vector3d>& points) const;

  int64_t triangles() const;
  int64_t skipped_degenerate() const;

 private:
  struct Impl;
  explicit SurfaceDistanceIndex(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// One-shot form of SurfaceDistanceIndex: builds the tree and queries every point.
absl::StatusOr<std::vector<double>> PointToMeshDistances(const std::vector<Eigen::Vector3d>& points,
                                                         const dense::TriangleMesh& mesh);

struct DistanceStats {
  int64_t count = 0;  // finite distances used; NaN and negative values are skipped
  double mean = 0;
  double median = 0;
  double rmse = 0;  // sqrt(mean d²)
  double p90 = 0;   // percentiles interpolate linearly between order statistics
  double p95 = 0;
  double max = 0;
  // `histogram[i]` counts d in [i·w, (i+1)·w) with w = histogram_max_m / bins; distances at or
  // beyond histogram_max_m go to `above_histogram`, so the counts always add up to `count`.
  double histogram_max_m = 1.0;
  std::vector<int64_t> histogram;
  int64_t above_histogram = 0;
  nlohmann::json ToJson() const;
};

// All fields 0 (and the histogram zeros) for an empty input. `histogram_bins` < 1 is taken as 1
// and a non-positive `histogram_max_m` as 1 m.
DistanceStats ComputeDistanceStats(const std::vector<double>& distances,
                                   double histogram_max_m = 1.0, int histogram_bins = 20);

struct AxisBox {
  Eigen::Vector3d min = Eigen::Vector3d::Zero();
  Eigen::Vector3d max = Eigen::Vector3d::Zero();
};

// Total area of the mesh's triangles, m² (faces with an out-of-range index are skipped).
double MeshArea(const dense::TriangleMesh& mesh);

// Area of the part of the mesh inside the box: each triangle is clipped exactly against the six
// planes (Sutherland–Hodgman), so a face straddling the border counts only its inner part.
double MeshAreaInBox(const dense::TriangleMesh& mesh, const AxisBox& box);

// The part of triangle abc inside the box, as a convex polygon (empty when outside), e.g. to crop
// a true mesh to a block before measuring against it.
std::vector<Eigen::Vector3d> ClipTriangleToBox(const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                               const Eigen::Vector3d& c, const AxisBox& box);

}  // namespace citymesh::evaluate
