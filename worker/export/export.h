// The export stage (DESIGN.md §3, issue [E] item 2): from the mesh stage's mesh.ply (+ LODs) and
// sfm/origin.json, writes into output_dir
//   model.glb            glTF 2.0, KHR_draco_mesh_compression (required), y-up, asset.extras =
//                        {local origin, crs, axes}, embedded textures when textured
//   tiles/tileset.json   3D Tiles 1.1, quadtree with LODs (REPLACE), glb content in
//   tiles/L/X_Y.glb,
//                        root transform local → ECEF (EPSG:4978) unless crs is LOCAL
//   model.obj/.mtl       local frame (z up), origin and CRS in comments, textures beside
#pragma once

#include <Eigen/Core>
#include <array>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"
#include "worker/export/glb.h"

namespace citymesh::exporter {

struct ExportOptions {
  // Largest 3D error of a decoded glb position (Draco quantisation + float32), metres. The
  // position quantisation bits follow from it and each mesh's extent.
  double max_position_error_m = 0.001;
  int draco_compression_level = 7;  // 0..10 (Draco's speed/size trade-off)
  int uv_quantization_bits = 14;    // 8..30
  int max_tile_depth = 5;           // quadtree levels below the root, 0..10
  int max_leaf_faces = 30000;       // split full-mesh tiles until at most this many faces
  bool write_tiles = true;
  // Tile content is bent by the difference between PROJ's exact block CRS → ECEF transform and
  // the affine root transform (Earth curvature, ≈ d²/2R), so that every tile vertex lands where
  // PROJ puts it; the root transform alone is exact only near the model's centre.
  bool tiles_exact_georeference = true;
  bool write_obj = true;
  absl::Status Check() const;  // names the field and the rule it breaks
};

struct ExportInputs {
  std::filesystem::path mesh;               // mesh.ply (local frame); ignored when `textured`
  std::vector<std::filesystem::path> lods;  // coarser meshes, finer first (mesh_lod1.ply, ...)
  std::filesystem::path origin_json;        // sfm/origin.json
  std::filesystem::path output_dir;
  // Optional per-vertex colours of `mesh` (e.g. from the fused cloud), one per vertex.
  std::vector<std::array<uint8_t, 3>> vertex_rgb;
  // Optional textured full mesh from the texture stage; replaces `mesh` when set.
  std::optional<ExportMesh> textured;
  // Optional textured LODs (finer first); replace `lods` for the tiles when non-empty, so that
  // coarse tiles are textured too.
  std::vector<ExportMesh> textured_lods;
};

struct ExportSummary {
  struct File {
    std::string path;  // relative to output_dir
    uint64_t bytes = 0;
  };
  std::string crs;
  Eigen::Vector3d origin_m = Eigen::Vector3d::Zero();
  uint64_t vertices = 0, faces = 0;
  bool textured = false, colored = false;
  std::vector<File> files;
  // model.glb
  uint64_t glb_bytes = 0;
  uint64_t glb_texture_bytes = 0;
  uint64_t raw_geometry_bytes = 0;  // same geometry as an uncompressed glb
  double compression_ratio = 0;     // (glb − textures) / raw geometry
  // glb / (raw geometry + the same JPEG textures): the ratio a user sees on the whole file.
  double compression_ratio_with_textures = 0;
  int position_bits = 0;
  double position_error_bound_m = 0;  // worst case of the quantisation + float32
  // tiles
  bool georeferenced = false;               // false: crs LOCAL, no root transform (identity)
  std::array<double, 16> root_transform{};  // column-major, ECEF from local
  double transform_max_error_m = 0;         // affine root transform vs PROJ over the model's box
  double tile_warp_max_m = 0;               // largest content shift of tiles_exact_georeference
  Eigen::Vector3d center_lon_lat_h = Eigen::Vector3d::Zero();
  int tiles = 0, content_tiles = 0, tile_depth = 0;
  uint64_t tiles_bytes = 0;
  std::vector<double> lod_geometric_error_m;
  double seconds = 0;
  nlohmann::json ToJson() const;
};

// The texture stage's output in `texture_dir` (texture/mesh.obj and texture/mesh_lod<k>.obj, see
// worker/texture/texture.h) into inputs->textured and inputs->textured_lods: the LODs only when
// there is one textured OBJ for each of inputs->lods, so tiles never mix textured and
// untextured levels. No mesh.obj: OK, nothing set (the untextured path).
absl::Status ReadTexturedMeshes(const std::filesystem::path& texture_dir, ExportInputs* inputs);

absl::StatusOr<ExportSummary> RunExport(const ExportOptions& options, const ExportInputs& inputs,
                                        Progress& progress);

}  // namespace citymesh::exporter
