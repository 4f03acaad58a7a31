// 3D Tiles 1.1 tileset: a quadtree over the full mesh's XY extent with levels of detail.
//
// Level D (the leaves) holds the full mesh, level D−1 the next coarser LOD, and so on; levels
// above the coarsest LOD (other than the root, which always holds the coarsest) have no content
// and the geometric error of their parent, so a runtime refines through them at once. Triangles
// go to the tile that contains their centroid; a tile's bounding box (in the local frame, z up)
// is the union of its content's box and its children's boxes, so it contains both.
// Tile content is a Draco glb (glb.h) in the glTF frame; 3D Tiles turns glTF y-up into z-up, so
// the tile frame is the local frame, placed in ECEF by the root transform.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <filesystem>
#include <optional>
#include <vector>

#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"
#include "worker/export/glb.h"

namespace citymesh::exporter {

struct TilesetOptions {
  int max_depth = 5;              // quadtree levels below the root, at most
  int max_leaf_faces = 30000;     // full-mesh tiles are split until they hold at most this
  int max_error_samples = 20000;  // full-mesh vertices sampled to measure a LOD's deviation
  GlbOptions glb;
};

struct TilesetSummary {
  int tiles = 0;                    // in tileset.json, with or without content
  int content_tiles = 0;            // glb files written
  int depth = 0;                    // levels below the root
  uint64_t bytes = 0;               // tileset.json + glbs
  std::vector<double> lod_error_m;  // geometricError of each LOD (lods[0] = 0)
  double root_geometric_error_m = 0;
};

// Largest distance from (up to `max_samples`, evenly strided) vertices of `fine` to the surface of
// `coarse`: the geometric error of showing `coarse` instead of `fine`.
double MeasureDeviation(const ExportMesh& fine, const ExportMesh& coarse, int max_samples);

// Writes dir/tileset.json and dir/L/X_Y.glb. lods[0] is the full mesh, lods[i] coarser with i;
// `ecef_from_local` becomes the root transform (none for a LOCAL frame). `extras` goes into the
// tileset's asset.extras and each glb's.
absl::StatusOr<TilesetSummary> WriteTileset(const std::vector<const ExportMesh*>& lods,
                                            const std::optional<Eigen::Matrix4d>& ecef_from_local,
                                            const nlohmann::json& extras,
                                            const std::filesystem::path& dir,
                                            const TilesetOptions& options, Progress& progress);

// 3D Tiles box: centre, then the three half-axis vectors (12 numbers).
nlohmann::json BoxVolume(const Eigen::AlignedBox3d& box);

}  // namespace citymesh::exporter
