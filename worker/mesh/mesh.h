// The `mesh` stage (DESIGN.md §3, paper 2.4, issue [D] item 3): screened Poisson reconstruction of
// the fused cloud, trimming of the surface the points do not support, and levels of detail.
//
//   dense.ply ──Poisson (depth from the point spacing)──> closed surface
//             ──trim: faces far from the points / with too few points near them──>
//             ──drop small disconnected pieces──> mesh.ply
//             ──CGAL edge collapse──> mesh_lod1.ply, mesh_lod2.ply, ...
//
// Poisson fits an indicator function over its whole octree, so an open scene (streets, a block cut
// out of a city) comes back with invented surface: PCL's version runs it on from every open border
// (wall tops, the block's edge) to the octree's box, which stray points far off (false matches in
// the sky) make large — a "bubble" round the scene. Trimming removes it, which is what keeps the
// mesh area inside a block close to the true area (issue [D]: ≤ 1.3×).
//
// All meshes are in the job's local frame (the cloud's frame) and written as float PLY; the
// cloud's PLY comments (origin, CRS) are carried over.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"
#include "worker/dense/cloud/cloud.h"
#include "worker/mesh/tiles.h"

namespace citymesh::mesh {

struct MeshOptions {
  // --- Poisson (PCL's screened Poisson, Kazhdan's PoissonRecon 4) ---
  // Octree depth; 0 = chosen so that the finest cell is about `cell_spacing_ratio` × the median
  // point spacing over the cloud's bounding box, clamped to [min_depth, max_depth].
  int depth = 0;
  int min_depth = 5;
  // Caps time and memory of the automatic depth: DESIGN.md §7 measured 1 M points at depth 11 in
  // 89 s and 1.9 GB; each extra level multiplies the cells by up to 4 on a surface.
  int max_depth = 11;
  double cell_spacing_ratio = 1.0;  // > 0
  // Weight of the point-interpolation (screening) term: higher follows the points more closely.
  double point_weight = 4.0;  // ≥ 0
  // Minimum points per octree leaf; higher smooths noisy clouds.
  double samples_per_node = 1.5;  // ≥ 1
  int threads = 0;                // Poisson's OpenMP threads; 0 = all cores

  // --- Trimming ---
  bool trim = true;  // off only to look at (or test) the raw Poisson surface
  // The local spacing of a point is the mean distance to its `spacing_neighbors` nearest
  // neighbours, capped at `max_spacing_ratio` × the median spacing so a lone outlier does not
  // license a large patch of surface around itself.
  int spacing_neighbors = 6;       // ≥ 1
  double max_spacing_ratio = 8.0;  // ≥ 1
  // A face is kept when its centroid has at least `trim_support_points` input points within
  // trim_distance_factor × the local spacing of its nearest point. With 1 this is the distance
  // rule alone; more also removes surface held up by a stray point or two. (PCL's PoissonRecon 4
  // does not return the per-vertex sample density that newer PoissonRecon trims by; this count of
  // nearby points stands in for it.) Past an open border the rule leaves a rim about
  // trim_distance_factor × spacing wide.
  double trim_distance_factor = 2.0;  // > 0
  int trim_support_points = 3;        // ≥ 1
  // After trimming, connected pieces (faces sharing vertices) with fewer faces are dropped:
  // islands Poisson grew around outliers, and fragments of the invented surface.
  int min_component_faces = 100;  // ≥ 0

  // --- Tiles (tiles.h) ---
  // Poisson's octree and CGAL's edge collapse need memory in proportion to the points and faces
  // they hold, so a large cloud is meshed tile by tile: a quadtree over the ground plane whose
  // cells are split while they hold more than max_tile_points points (cells stay ≥ 4 m), or,
  // with tile_size_m > 0, a regular grid of squares of that side. Each tile is meshed from its
  // points and those within tile_overlap_m around it, trimmed, and cut at its edges; the levels
  // of detail keep the cut edges. So a task's peak memory follows max_tile_points, not the
  // block. A cloud within the budget is one tile: the stage as without tiles.
  int64_t max_tile_points = 2'000'000;  // ≥ 1000
  double tile_size_m = 0;               // ≥ 0; 0 = the adaptive quadtree
  // The band of neighbouring points each tile is meshed with, so that its surface at the cut is
  // the one the whole cloud gives; 0 = tile_overlap_spacings × the median point spacing.
  double tile_overlap_m = 0;          // ≥ 0
  double tile_overlap_spacings = 20;  // > 0

  // --- Levels of detail ---
  // Face count of LOD i+1 as a fraction of the full mesh, strictly decreasing in (0, 1). CGAL's
  // edge collapse (Lindstrom–Turk cost and placement, which weights borders to stay in place).
  std::vector<double> lod_face_fractions = {0.25, 0.06};

  absl::Status Check() const;  // names the field and the rule it breaks
};

struct MeshInputs {
  std::filesystem::path cloud_file;  // dense.ply (DenseCloud); points need oriented normals
  std::filesystem::path output_dir;  // receives mesh.ply and mesh_lod<i>.ply; created if missing
};

struct MeshLodSummary {
  std::string file;  // name inside output_dir
  double face_fraction = 0;
  int64_t faces = 0;
  int64_t vertices = 0;
  double area_m2 = 0;
  double seconds = 0;
};

struct MeshTileSummary {
  TileBox box;                  // ±infinity on the plan's outer sides (null in JSON)
  int64_t points = 0;           // inside the tile
  int64_t meshed_points = 0;    // with the overlap band
  int poisson_depth = 0;
  double cell_m = 0;            // Poisson's finest cell
  int64_t poisson_faces = 0;
  int64_t faces = 0;            // after trimming and the cut, in mesh.ply
  double seconds = 0;
};

struct MeshSummary {
  int64_t input_points = 0;
  int64_t points_without_normal = 0;  // not used by Poisson
  double median_spacing_m = 0;        // of the local spacing (see MeshOptions)
  int poisson_depth = 0;  // the deepest tile's
  int64_t poisson_faces = 0;  // summed over the tiles, like the counts below
  int64_t poisson_vertices = 0;
  // PoissonRecon prints a line per non-manifold spot it meets ("Vertex pair not in list"); they
  // are kept off stdout (the stage's progress channel) and counted here.
  int64_t poisson_messages = 0;
  int64_t faces_removed_by_distance = 0;  // no input point within the distance
  int64_t faces_removed_by_support = 0;   // a point within it, but fewer than trim_support_points
  int64_t faces_removed_by_component = 0;
  int64_t faces_removed_by_tile_cut = 0;  // outside their tile (meshed in the overlap band)
  // Summed over the tiles; the trimming counts include faces in the overlap bands, which each
  // tile meshes again.
  std::vector<MeshTileSummary> tiles;
  double tile_overlap_m = 0;  // used (0 for one tile)
  int64_t faces = 0;  // of mesh.ply
  int64_t vertices = 0;
  int components = 0;  // connected pieces of mesh.ply (a piece across a tile seam counts twice)
  double area_m2 = 0;
  std::vector<MeshLodSummary> lods;
  double seconds_read = 0, seconds_spacing = 0, seconds_poisson = 0, seconds_trim = 0,
         seconds_write = 0, seconds_simplify = 0, seconds_total = 0;
  nlohmann::json ToJson() const;
};

// FailedPrecondition / NotFound for a missing, unreadable or empty cloud or one without normals;
// InvalidArgument for bad options; Internal for a failure inside PCL or CGAL (exceptions are
// caught here).
absl::StatusOr<MeshSummary> RunMesh(const MeshOptions& options, const MeshInputs& inputs,
                                    Progress& progress);

// --- Building blocks, exposed for the texture/export stages and for tests ---

// The automatic depth: ceil(log2(1.1 · extent / (cell_spacing_ratio · spacing))), clamped to
// [min_depth, max_depth] (1.1 is Poisson's bounding-box scale).
int ChoosePoissonDepth(double extent_m, double median_spacing_m, const MeshOptions& options);

// Connected pieces of a mesh (faces joined through shared vertices): component id per face.
std::vector<int> FaceComponents(const dense::TriangleMesh& mesh, int* component_count);

// Removes unreferenced vertices and renumbers the faces.
void CompactVertices(dense::TriangleMesh& mesh);

// Edge collapse to about `target_faces` faces (CGAL Surface_mesh_simplification). Non-manifold
// spots are split first so CGAL gets a valid surface mesh. Edges lying on one of `fixed_planes`
// (a tile's seams, see tiles.h) and their vertices stay as they are. InvalidArgument for an
// empty mesh or target_faces < 1; Internal when CGAL throws.
absl::StatusOr<dense::TriangleMesh> SimplifyMesh(const dense::TriangleMesh& mesh,
                                                 int64_t target_faces,
                                                 const std::vector<SeamPlane>& fixed_planes = {});

}  // namespace citymesh::mesh
