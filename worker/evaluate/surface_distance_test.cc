#include "worker/evaluate/surface_distance.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

namespace citymesh::evaluate {
namespace {

// The unit square in z = 0 as two triangles.
dense::TriangleMesh UnitSquare() {
  dense::TriangleMesh mesh;
  mesh.vertices = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}};
  mesh.faces = {{0, 1, 2}, {0, 2, 3}};
  return mesh;
}

TEST(PointToMeshDistances, ExactToATriangleItsEdgesAndCorners) {
  dense::TriangleMesh mesh;
  mesh.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
  mesh.faces = {{0, 1, 2}};
  const std::vector<Eigen::Vector3d> points = {
      {0.2, 0.2, 0.5},    // above the interior: the height
      {0.2, 0.2, -0.3},   // below: unsigned
      {0.5, -1.0, 0.0},   // beside the edge y = 0 in the plane
      {-3.0, -4.0, 0.0},  // nearest the corner (0, 0, 0)
      {1.0, 1.0, 0.0},    // nearest the hypotenuse midpoint (0.5, 0.5)
      {0.1, 0.1, 0.0},    // on the triangle
  };
  auto distances = PointToMeshDistances(points, mesh);
  ASSERT_TRUE(distances.ok()) << distances.status();
  ASSERT_EQ(distances->size(), points.size());
  EXPECT_NEAR((*distances)[0], 0.5, 1e-12);
  EXPECT_NEAR((*distances)[1], 0.3, 1e-12);
  EXPECT_NEAR((*distances)[2], 1.0, 1e-12);
  EXPECT_NEAR((*distances)[3], 5.0, 1e-12);
  EXPECT_NEAR((*distances)[4], std::sqrt(0.5), 1e-12);
  EXPECT_NEAR((*distances)[5], 0.0, 1e-12);
}

TEST(PointToMeshDistances, ManyPointsOverAPlaneInParallelKeepTheirOrder) {
  // Large coordinates as in a projected CRS: doubles keep the millimetres.
  const Eigen::Vector3d offset(839800.0, 819900.0, 5.0);
  dense::TriangleMesh mesh = UnitSquare();
  for (auto& v : mesh.vertices) v += offset;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  std::vector<Eigen::Vector3d> points;
  std::vector<double> heights;
  for (int i = 0; i < 20000; ++i) {
    const double h = uniform(rng) * 2.0 - 1.0;
    points.push_back(offset + Eigen::Vector3d(uniform(rng), uniform(rng), h));
    heights.push_back(std::abs(h));
  }
  auto distances = PointToMeshDistances(points, mesh);
  ASSERT_TRUE(distances.ok()) << distances.status();
  for (size_t i = 0; i < points.size(); ++i) {
    ASSERT_NEAR((*distances)[i], heights[i], 1e-6) << "point " << i;
  }
}

TEST(PointToMeshDistances, IndexIsReusableAndSkipsDegenerateFaces) {
  dense::TriangleMesh mesh = UnitSquare();
  mesh.vertices.push_back({5, 5, 5});
  mesh.faces.push_back({4, 4, 4});  // a point, not a triangle
  auto index = SurfaceDistanceIndex::Build(mesh);
  ASSERT_TRUE(index.ok()) << index.status();
  EXPECT_EQ((*index)->triangles(), 2);
  EXPECT_EQ((*index)->skipped_degenerate(), 1);
  auto first = (*index)->Distances({{0.5, 0.5, 2.0}});
  auto second = (*index)->Distances({{2.0, 0.5, 0.0}, {5, 5, 5}});
  ASSERT_TRUE(first.ok() && second.ok());
  EXPECT_NEAR((*first)[0], 2.0, 1e-12);
  EXPECT_NEAR((*second)[0], 1.0, 1e-12);
  EXPECT_NEAR((*second)[1], std::sqrt(16.0 + 16.0 + 25.0), 1e-12);  // to the corner (1, 1, 0)
}

TEST(PointToMeshDistances, ClearErrors) {
  dense::TriangleMesh empty;
  auto no_faces = PointToMeshDistances({{0, 0, 0}}, empty);
  EXPECT_EQ(no_faces.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(no_faces.status().message().find("no non-degenerate triangle"), std::string::npos);

  dense::TriangleMesh bad = UnitSquare();
  bad.faces.push_back({0, 1, 9});
  auto out_of_range = PointToMeshDistances({{0, 0, 0}}, bad);
  EXPECT_EQ(out_of_range.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(out_of_range.status().message().find("face 2"), std::string::npos);

  auto nan = PointToMeshDistances({{0, 0, 0}, {std::nan(""), 0, 0}}, UnitSquare());
  EXPECT_EQ(nan.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(nan.status().message().find("point 1"), std::string::npos);

  auto none = PointToMeshDistances({}, UnitSquare());
  ASSERT_TRUE(none.ok());
  EXPECT_TRUE(none->empty());
}

TEST(DistanceStats, KnownVector) {
  // 0.0, 0.1, ..., 1.0 plus a NaN and a 3.0.
  std::vector<double> d;
  for (int i = 0; i <= 10; ++i) d.push_back(i / 10.0);
  d.push_back(3.0);
  d.push_back(std::numeric_limits<double>::quiet_NaN());
  const DistanceStats s = ComputeDistanceStats(d);
  EXPECT_EQ(s.count, 12);
  EXPECT_NEAR(s.mean, (5.5 + 3.0) / 12.0, 1e-12);
  double squares = 9.0;
  for (int i = 0; i <= 10; ++i) squares += (i / 10.0) * (i / 10.0);
  EXPECT_NEAR(s.rmse, std::sqrt(squares / 12.0), 1e-12);
  EXPECT_NEAR(s.median, 0.55, 1e-12);           // between the 6th (0.5) and 7th (0.6) values
  EXPECT_NEAR(s.p90, 0.99, 1e-12);              // position 9.9 between 0.9 and 1.0
  EXPECT_NEAR(s.p95, 1.0 + 0.45 * 2.0, 1e-12);  // position 10.45 between 1.0 and 3.0
  EXPECT_DOUBLE_EQ(s.max, 3.0);
  ASSERT_EQ(s.histogram.size(), 20u);
  // 1.0 and 3.0 are at or beyond the 1 m limit; each 0.1 step lands in bin 2i (bin width 0.05),
  // within floating-point rounding of the bin border.
  EXPECT_EQ(s.above_histogram, 2);
  int64_t total = 0;
  for (int64_t c : s.histogram) total += c;
  EXPECT_EQ(total + s.above_histogram, s.count);
  EXPECT_EQ(s.histogram[0], 1);  // 0.0
  EXPECT_EQ(s.ToJson()["count"], 12);
  EXPECT_EQ(s.ToJson()["histogram"].size(), 20u);
}

TEST(DistanceStats, EmptyInput) {
  const DistanceStats s = ComputeDistanceStats({}, 0.5, 10);
  EXPECT_EQ(s.count, 0);
  EXPECT_EQ(s.mean, 0);
  EXPECT_EQ(s.histogram.size(), 10u);
  EXPECT_DOUBLE_EQ(s.histogram_max_m, 0.5);
}

TEST(MeshArea, WholeAndClippedByABox) {
  const dense::TriangleMesh square = UnitSquare();
  EXPECT_NEAR(MeshArea(square), 1.0, 1e-12);
  // Entirely inside.
  EXPECT_NEAR(MeshAreaInBox(square, {{-1, -1, -1}, {2, 2, 1}}), 1.0, 1e-12);
  // Half of it in x, a quarter of it in x and y; the diagonal edge is cut exactly.
  EXPECT_NEAR(MeshAreaInBox(square, {{-1, -1, -1}, {0.5, 2, 1}}), 0.5, 1e-12);
  EXPECT_NEAR(MeshAreaInBox(square, {{0.25, 0.25, -1}, {0.75, 0.75, 1}}), 0.25, 1e-12);
  // Outside, and a box that the plane misses in z.
  EXPECT_NEAR(MeshAreaInBox(square, {{2, 2, -1}, {3, 3, 1}}), 0.0, 1e-12);
  EXPECT_NEAR(MeshAreaInBox(square, {{0, 0, 0.1}, {1, 1, 1}}), 0.0, 1e-12);
  // A vertical wall x = 0, 0 ≤ y, z ≤ 2, clipped to z ≤ 0.5: 2 × 0.5.
  dense::TriangleMesh wall;
  wall.vertices = {{0, 0, 0}, {0, 2, 0}, {0, 2, 2}, {0, 0, 2}};
  wall.faces = {{0, 1, 2}, {0, 2, 3}};
  EXPECT_NEAR(MeshAreaInBox(wall, {{-1, -1, -1}, {1, 3, 0.5}}), 1.0, 1e-12);
}

}  // namespace
}  // namespace citymesh::evaluate
