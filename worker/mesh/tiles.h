// Tiles of the mesh stage (issue [D] item 4, issue [J] item 1): the cloud is cut into tiles of
// the ground plane (x, y of the local frame) so that Poisson and edge collapse, whose memory
// grows with the points and faces they hold, only ever see one tile.
//
//   plan:   a quadtree over the cloud's ground box, a cell split while it holds more points than
//           the budget (adaptive, like a memory target), or a regular grid of a given side;
//   mesh:   each tile is meshed from its own points plus an overlap band of its neighbours', so
//           its surface near the tile's edges is the one the whole cloud would give;
//   clip:   the tile's surface is cut exactly at the tile's edges (triangles split, the new
//           vertices put on the edge plane), so neighbouring tiles meet along the same vertical
//           planes, and each piece of surface belongs to one tile;
//   levels of detail keep those cut edges fixed, so the tiles of a level meet where the full
//           mesh's tiles meet.
//
// Tile boxes are half-open, [lo, hi), and the outer sides of the outer tiles are unbounded, so
// every point belongs to exactly one tile and nothing beyond the cloud's box is cut.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "worker/dense/cloud/cloud.h"

namespace citymesh::mesh {

struct TileBox {
  // Ground-plane bounds; ±infinity on the outer sides of the plan.
  Eigen::Vector2d lo, hi;
  bool Contains(const Eigen::Vector3f& p) const {
    return p.x() >= lo.x() && p.x() < hi.x() && p.y() >= lo.y() && p.y() < hi.y();
  }
  // Inside the box grown by `margin` on every side.
  bool ContainsWithin(const Eigen::Vector3f& p, double margin) const {
    return p.x() >= lo.x() - margin && p.x() < hi.x() + margin && p.y() >= lo.y() - margin &&
           p.y() < hi.y() + margin;
  }
};

// A vertical plane coordinate[axis] = value (axis 0 = x, 1 = y) along which two tiles meet.
struct SeamPlane {
  int axis = 0;
  double value = 0;
};

struct TilePlanOptions {
  // > 0: a regular grid of squares of this side (metres), from the cloud's lower corner (at
  // most 4096 per side: beyond that the squares grow).
  // 0: adaptive, a quadtree cell is split in four while it holds more than max_points points.
  double tile_size_m = 0;
  int64_t max_points = 2'000'000;
  // The adaptive plan stops splitting at cells of this side (the overlap would dominate them).
  double min_tile_m = 1.0;
};

// Tiles covering every point (with at least one point each, empty cells dropped), ordered by
// their lower corner (y, then x). One unbounded tile when nothing needs splitting; none for an
// empty cloud.
std::vector<TileBox> PlanTiles(const std::vector<Eigen::Vector3f>& positions,
                               const TilePlanOptions& options);

// The finite sides of a tile: the planes it shares with its neighbours.
std::vector<SeamPlane> SeamPlanesOf(const TileBox& tile);

// Cuts the mesh to the tile's box (the vertical prism over it): triangles inside are kept,
// those outside dropped, those across a side split there, with new vertices exactly on the side
// and shared by the two triangles of a cut edge (so the clipped surface stays connected).
// Returns the number of input faces removed entirely; unused vertices are removed.
int64_t ClipMeshToTile(dense::TriangleMesh& mesh, const TileBox& tile);

}  // namespace citymesh::mesh
