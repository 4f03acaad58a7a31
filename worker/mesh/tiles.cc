#include "worker/mesh/tiles.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <utility>

#include "worker/mesh/mesh.h"

namespace citymesh::mesh {
namespace {

constexpr double kInfinity = std::numeric_limits<double>::infinity();

// Splits a quadtree cell while it holds more points than allowed (adaptive plan).
void SplitCell(const std::vector<Eigen::Vector3f>& positions, const Eigen::Vector2d& lo,
               const Eigen::Vector2d& hi, std::vector<uint32_t> ids,
               const TilePlanOptions& options, int level, std::vector<TileBox>& out) {
  if (ids.empty()) return;
  const double side = (hi - lo).maxCoeff();
  constexpr int kMaxLevel = 16;
  if (static_cast<int64_t>(ids.size()) <= options.max_points || side / 2 < options.min_tile_m ||
      level >= kMaxLevel) {
    out.push_back({lo, hi});
    return;
  }
  const Eigen::Vector2d mid = (lo + hi) / 2;
  std::vector<uint32_t> quarter[4];
  for (uint32_t id : ids) {
    const Eigen::Vector3f& p = positions[id];
    quarter[(p.x() >= mid.x() ? 1 : 0) + (p.y() >= mid.y() ? 2 : 0)].push_back(id);
  }
  ids.clear();
  ids.shrink_to_fit();
  for (int q = 0; q < 4; ++q) {
    const Eigen::Vector2d q_lo((q & 1) ? mid.x() : lo.x(), (q & 2) ? mid.y() : lo.y());
    const Eigen::Vector2d q_hi((q & 1) ? hi.x() : mid.x(), (q & 2) ? hi.y() : mid.y());
    SplitCell(positions, q_lo, q_hi, std::move(quarter[q]), options, level + 1, out);
  }
}

// The vertex where the edge (a, b) crosses the plane, created once per edge.
class EdgeCutter {
 public:
  EdgeCutter(dense::TriangleMesh& mesh, int axis, double value)
      : mesh_(mesh), axis_(axis), value_(value) {}
  uint32_t Cut(uint32_t a, uint32_t b) {
    const auto key = std::minmax(a, b);
    auto [it, inserted] = cuts_.try_emplace({key.first, key.second}, 0u);
    if (inserted) {
      // Interpolated from the lower index, so both faces of the edge get the same point.
      const Eigen::Vector3d& p = mesh_.vertices[key.first];
      const Eigen::Vector3d& q = mesh_.vertices[key.second];
      const double t = (value_ - p[axis_]) / (q[axis_] - p[axis_]);
      Eigen::Vector3d cut = p + t * (q - p);
      cut[axis_] = value_;  // exactly on the plane, where the neighbouring tile cuts too
      it->second = static_cast<uint32_t>(mesh_.vertices.size());
      mesh_.vertices.push_back(cut);
    }
    return it->second;
  }

 private:
  dense::TriangleMesh& mesh_;
  int axis_;
  double value_;
  std::map<std::pair<uint32_t, uint32_t>, uint32_t> cuts_;
};

// Keeps the part of the surface where sign · (coordinate[axis] − value) ≥ 0. Returns the faces
// dropped whole.
int64_t ClipAtPlane(dense::TriangleMesh& mesh, int axis, double value, double sign) {
  EdgeCutter cutter(mesh, axis, value);
  std::vector<std::array<uint32_t, 3>> kept;
  kept.reserve(mesh.faces.size());
  int64_t dropped = 0;
  for (const auto& face : mesh.faces) {
    double d[3];
    int inside = 0;
    for (int k = 0; k < 3; ++k) {
      d[k] = sign * (mesh.vertices[face[k]][axis] - value);
      if (d[k] >= 0) ++inside;
    }
    if (inside == 3) {
      kept.push_back(face);
      continue;
    }
    if (inside == 0) {
      ++dropped;
      continue;
    }
    // Sutherland–Hodgman on one triangle: the corners inside, and a cut where an edge crosses
    // strictly (a corner on the plane is inside and needs no cut). Walking in order keeps the
    // orientation.
    uint32_t polygon[4];
    int n = 0;
    for (int k = 0; k < 3; ++k) {
      const int j = (k + 1) % 3;
      if (d[k] >= 0) polygon[n++] = face[k];
      if ((d[k] > 0 && d[j] < 0) || (d[k] < 0 && d[j] > 0)) {
        polygon[n++] = cutter.Cut(face[k], face[j]);
      }
    }
    for (int k = 1; k + 1 < n; ++k) kept.push_back({polygon[0], polygon[k], polygon[k + 1]});
    if (n < 3) ++dropped;  // only touched the plane
  }
  mesh.faces = std::move(kept);
  return dropped;
}

}  // namespace

std::vector<TileBox> PlanTiles(const std::vector<Eigen::Vector3f>& positions,
                               const TilePlanOptions& options) {
  std::vector<TileBox> tiles;
  if (positions.empty()) return tiles;
  Eigen::Vector2d lo(kInfinity, kInfinity), hi(-kInfinity, -kInfinity);
  for (const auto& p : positions) {
    lo = lo.cwiseMin(p.head<2>().cast<double>());
    hi = hi.cwiseMax(p.head<2>().cast<double>());
  }
  if (options.tile_size_m > 0) {
    // At most kMaxCells per side: a stray point kilometres off must not ask for millions of
    // cells (or overflow the index); the tiles grow instead.
    constexpr double kMaxCells = 4096;
    const double size = std::max(options.tile_size_m, (hi - lo).maxCoeff() / kMaxCells);
    const int nx = std::max(1, static_cast<int>(std::ceil((hi.x() - lo.x()) / size)));
    const int ny = std::max(1, static_cast<int>(std::ceil((hi.y() - lo.y()) / size)));
    std::vector<int64_t> count(static_cast<size_t>(nx) * ny, 0);
    for (const auto& p : positions) {
      const int ix = std::clamp(static_cast<int>((p.x() - lo.x()) / size), 0, nx - 1);
      const int iy = std::clamp(static_cast<int>((p.y() - lo.y()) / size), 0, ny - 1);
      ++count[static_cast<size_t>(iy) * nx + ix];
    }
    for (int iy = 0; iy < ny; ++iy) {
      for (int ix = 0; ix < nx; ++ix) {
        if (count[static_cast<size_t>(iy) * nx + ix] == 0) continue;
        tiles.push_back({{lo.x() + ix * size, lo.y() + iy * size},
                         {lo.x() + (ix + 1) * size, lo.y() + (iy + 1) * size}});
      }
    }
  } else {
    std::vector<uint32_t> ids(positions.size());
    for (size_t i = 0; i < ids.size(); ++i) ids[i] = static_cast<uint32_t>(i);
    // A square root cell, so the tiles are squares whatever the block's shape.
    const double side = std::max((hi - lo).maxCoeff(), 1e-9);
    SplitCell(positions, lo, lo + Eigen::Vector2d(side, side), std::move(ids), options, 0, tiles);
  }
  // Outer sides unbounded: nothing beyond the cloud's box is cut, and the points on the box's
  // upper sides (hi is inclusive there) belong to a tile. Exact comparisons: the outer sides
  // are copies of lo and of the cells' upper bounds at the box's edge.
  double max_x = -kInfinity, max_y = -kInfinity;
  for (const TileBox& t : tiles) {
    max_x = std::max(max_x, t.hi.x());
    max_y = std::max(max_y, t.hi.y());
  }
  for (TileBox& t : tiles) {
    if (t.lo.x() == lo.x()) t.lo.x() = -kInfinity;
    if (t.lo.y() == lo.y()) t.lo.y() = -kInfinity;
    if (t.hi.x() == max_x) t.hi.x() = kInfinity;
    if (t.hi.y() == max_y) t.hi.y() = kInfinity;
  }
  std::sort(tiles.begin(), tiles.end(), [](const TileBox& a, const TileBox& b) {
    return a.lo.y() != b.lo.y() ? a.lo.y() < b.lo.y() : a.lo.x() < b.lo.x();
  });
  return tiles;
}

std::vector<SeamPlane> SeamPlanesOf(const TileBox& tile) {
  std::vector<SeamPlane> planes;
  for (int axis = 0; axis < 2; ++axis) {
    if (std::isfinite(tile.lo[axis])) planes.push_back({axis, tile.lo[axis]});
    if (std::isfinite(tile.hi[axis])) planes.push_back({axis, tile.hi[axis]});
  }
  return planes;
}

int64_t ClipMeshToTile(dense::TriangleMesh& mesh, const TileBox& tile) {
  int64_t dropped = 0;
  for (int axis = 0; axis < 2; ++axis) {
    if (std::isfinite(tile.lo[axis])) dropped += ClipAtPlane(mesh, axis, tile.lo[axis], +1.0);
    if (std::isfinite(tile.hi[axis])) dropped += ClipAtPlane(mesh, axis, tile.hi[axis], -1.0);
  }
  CompactVertices(mesh);
  return dropped;
}

}  // namespace citymesh::mesh
