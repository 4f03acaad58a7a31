#include "worker/mesh/tiles.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "worker/evaluate/surface_distance.h"
#include "worker/mesh/mesh.h"

namespace citymesh::mesh {
namespace {

// How many tiles hold the point (half-open boxes: exactly one).
int TilesHolding(const std::vector<TileBox>& tiles, const Eigen::Vector3f& p) {
  int n = 0;
  for (const TileBox& t : tiles) n += t.Contains(p) ? 1 : 0;
  return n;
}

TEST(PlanTiles, AdaptiveSplitsDenseCellsUntilTheBudgetAndCoversEveryPoint) {
  // A 64 m × 64 m block, sparse, with a dense 8 m × 8 m corner (a street seen by many images).
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  std::vector<Eigen::Vector3f> points;
  for (int i = 0; i < 4000; ++i) points.emplace_back(64 * u(rng), 64 * u(rng), 10 * u(rng));
  for (int i = 0; i < 12000; ++i) points.emplace_back(8 * u(rng), 8 * u(rng), 10 * u(rng));
  points.emplace_back(64.f, 64.f, 0.f);  // on the box's upper corner

  const std::vector<TileBox> tiles = PlanTiles(points, {.max_points = 3000, .min_tile_m = 1.0});
  ASSERT_GT(tiles.size(), 4u);
  std::vector<int64_t> held(tiles.size(), 0);
  for (const auto& p : points) {
    ASSERT_EQ(TilesHolding(tiles, p), 1) << p.transpose();
    for (size_t t = 0; t < tiles.size(); ++t) held[t] += tiles[t].Contains(p) ? 1 : 0;
  }
  for (size_t t = 0; t < tiles.size(); ++t) {
    EXPECT_GT(held[t], 0) << "empty tile " << t;
    EXPECT_LE(held[t], 3000) << "tile " << t;
  }
  // Adaptive: the dense corner is cut finer than the sparse rest.
  double smallest = INFINITY, largest = 0;
  for (const TileBox& t : tiles) {
    if (!t.lo.allFinite() || !t.hi.allFinite()) continue;
    smallest = std::min(smallest, (t.hi - t.lo).maxCoeff());
    largest = std::max(largest, (t.hi - t.lo).maxCoeff());
  }
  EXPECT_LE(smallest, 4.0);
  // Outer sides are unbounded (nothing beyond the box is cut), inner ones are not.
  int unbounded_sides = 0, seams = 0;
  for (const TileBox& t : tiles) {
    for (int a = 0; a < 2; ++a) {
      unbounded_sides += std::isinf(t.lo[a]) + std::isinf(t.hi[a]);
    }
    seams += static_cast<int>(SeamPlanesOf(t).size());
  }
  EXPECT_GT(unbounded_sides, 0);
  EXPECT_GT(seams, 0);

  // Within the budget: one unbounded tile, no seams.
  const std::vector<TileBox> one = PlanTiles(points, {.max_points = 1'000'000});
  ASSERT_EQ(one.size(), 1u);
  EXPECT_TRUE(SeamPlanesOf(one[0]).empty());
  EXPECT_TRUE(PlanTiles({}, {}).empty());
}

TEST(PlanTiles, RegularGridDropsEmptyCells) {
  // Points in two opposite corners of a 10 m × 10 m box, 4 m tiles: 3 × 3 cells, 2 hold points.
  std::vector<Eigen::Vector3f> points = {{0.5f, 0.5f, 0.f}, {1.f, 1.f, 0.f}, {9.5f, 9.5f, 0.f},
                                         {10.f, 10.f, 0.f}};
  const std::vector<TileBox> tiles = PlanTiles(points, {.tile_size_m = 4.0});
  ASSERT_EQ(tiles.size(), 2u);
  for (const auto& p : points) EXPECT_EQ(TilesHolding(tiles, p), 1);
  EXPECT_TRUE(std::isinf(tiles[0].lo.x()));
  EXPECT_DOUBLE_EQ(tiles[0].hi.x(), 4.5);
  EXPECT_DOUBLE_EQ(tiles[1].lo.x(), 8.5);
  EXPECT_TRUE(std::isinf(tiles[1].hi.y()));

  // A stray point far off does not ask for a grid beyond 4096 cells a side.
  points.push_back({1e9f, 1e9f, 0.f});
  const std::vector<TileBox> capped = PlanTiles(points, {.tile_size_m = 4.0});
  ASSERT_EQ(capped.size(), 2u);
  for (const auto& p : points) EXPECT_EQ(TilesHolding(capped, p), 1);
}

// A bumpy 6 m × 6 m surface z = f(x, y) as a 0.1 m grid of triangles.
dense::TriangleMesh Terrain() {
  dense::TriangleMesh m;
  const int n = 60;
  for (int y = 0; y <= n; ++y) {
    for (int x = 0; x <= n; ++x) {
      const double px = 0.1 * x, py = 0.1 * y;
      m.vertices.emplace_back(px, py, 0.3 * std::sin(px) * std::cos(py));
    }
  }
  for (int y = 0; y < n; ++y) {
    for (int x = 0; x < n; ++x) {
      const uint32_t a = y * (n + 1) + x, b = a + 1, c = a + n + 1, d = c + 1;
      m.faces.push_back({a, b, d});
      m.faces.push_back({a, d, c});
    }
  }
  return m;
}

TEST(ClipMeshToTile, CutsExactlyAtTheSidesAndTheTilesAddUpToTheWhole) {
  const dense::TriangleMesh whole = Terrain();
  // Seams at x = 2.15 and y = 3.35, between the grid lines, so triangles are split.
  const double inf = INFINITY;
  const std::vector<TileBox> tiles = {{{-inf, -inf}, {2.15, 3.35}},
                                      {{2.15, -inf}, {inf, 3.35}},
                                      {{-inf, 3.35}, {2.15, inf}},
                                      {{2.15, 3.35}, {inf, inf}}};
  double area = 0;
  for (const TileBox& tile : tiles) {
    dense::TriangleMesh part = whole;
    ClipMeshToTile(part, tile);
    ASSERT_FALSE(part.faces.empty());
    for (const auto& v : part.vertices) {
      for (int a = 0; a < 2; ++a) {
        EXPECT_GE(v[a], tile.lo[a]);
        EXPECT_LE(v[a], tile.hi[a]);
      }
    }
    // The cut shares its new vertices: the part stays in one piece.
    int pieces = 0;
    FaceComponents(part, &pieces);
    EXPECT_EQ(pieces, 1);
    // Vertices on a seam are exactly on it, and on the true surface (the cut interpolates the
    // straight edge, whose error is tiny on a 0.1 m grid).
    int on_seam = 0;
    for (const auto& v : part.vertices) {
      if (v.x() == 2.15 || v.y() == 3.35) {
        ++on_seam;
        EXPECT_NEAR(v.z(), 0.3 * std::sin(v.x()) * std::cos(v.y()), 0.01);
      }
    }
    EXPECT_GT(on_seam, 8);
    area += evaluate::MeshArea(part);
  }
  EXPECT_NEAR(area, evaluate::MeshArea(whole), 1e-9 * evaluate::MeshArea(whole));
}

TEST(SimplifyMesh, KeepsTheSeamEdgesOfATile) {
  const dense::TriangleMesh whole = Terrain();
  const double inf = INFINITY;
  const TileBox tile{{-inf, -inf}, {2.15, 3.35}};
  dense::TriangleMesh part = whole;
  ClipMeshToTile(part, tile);
  std::vector<Eigen::Vector3d> seam_vertices;
  for (const auto& v : part.vertices) {
    if (v.x() == 2.15 || v.y() == 3.35) seam_vertices.push_back(v);
  }
  auto simplified = SimplifyMesh(part, static_cast<int64_t>(part.faces.size() / 8),
                                 SeamPlanesOf(tile));
  ASSERT_TRUE(simplified.ok()) << simplified.status();
  EXPECT_LT(simplified->faces.size(), part.faces.size() / 4);
  // Every seam vertex is still there, unmoved, so the neighbouring tile's level meets it.
  for (const auto& s : seam_vertices) {
    bool found = false;
    for (const auto& v : simplified->vertices) found = found || v == s;
    EXPECT_TRUE(found) << s.transpose();
  }
  // ... and no triangle lies flat in a seam plane (all three corners on the seam).
  for (const auto& f : simplified->faces) {
    int corners_on_seam = 0;
    for (uint32_t v : f) {
      const Eigen::Vector3d& p = simplified->vertices[v];
      corners_on_seam += (p.x() == 2.15 || p.y() == 3.35) ? 1 : 0;
    }
    EXPECT_LT(corners_on_seam, 3);
  }
  // Without the seams the same collapse moves or removes some of them.
  auto free = SimplifyMesh(part, static_cast<int64_t>(part.faces.size() / 8));
  ASSERT_TRUE(free.ok());
  int kept = 0;
  for (const auto& s : seam_vertices) {
    for (const auto& v : free->vertices) {
      if (v == s) {
        ++kept;
        break;
      }
    }
  }
  EXPECT_LT(kept, static_cast<int>(seam_vertices.size()));
}

}  // namespace
}  // namespace citymesh::mesh
