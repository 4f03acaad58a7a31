// The mesh the export stage writes, and the glTF binary (glb) writer and reader.
//
// A glb is glTF 2.0 with its one mesh compressed by Draco (KHR_draco_mesh_compression, listed in
// extensionsUsed and extensionsRequired), written by Draco's GltfEncoder (Debian libdraco-dev
// 1.5.5). glTF is y-up, our local frame z-up: positions are written as (x, z, -y)
// (LocalToGltf), so a glTF viewer shows the model upright and a 3D Tiles runtime, which turns
// glTF y-up into z-up, gets the local frame back.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/dense/cloud/cloud.h"

namespace citymesh::exporter {

// An encoded image (JPEG or PNG bytes) as it is embedded in the glb and written beside the OBJ.
struct TextureImage {
  std::vector<uint8_t> encoded;
  std::string mime_type = "image/jpeg";  // or "image/png"
};

// A triangle mesh in the local frame (z up, metres), optionally coloured per vertex and textured
// per face corner. The texture stage fills corner_uv / face_texture / textures.
struct ExportMesh {
  std::vector<Eigen::Vector3d> vertices;
  std::vector<std::array<uint32_t, 3>> faces;
  std::vector<std::array<uint8_t, 3>> vertex_rgb;  // empty, or one per vertex (sRGB)
  // Texture coordinates per face corner in glTF's convention: (0, 0) is the top-left corner of
  // the image, u to the right, v down. Empty (untextured) or one triple per face.
  std::vector<std::array<Eigen::Vector2f, 3>> corner_uv;
  std::vector<uint32_t> face_texture;  // atlas index per face; empty = all in textures[0]
  std::vector<TextureImage> textures;  // atlases; at least one when corner_uv is set

  bool textured() const { return !corner_uv.empty(); }
  uint32_t TextureOf(size_t face) const { return face_texture.empty() ? 0 : face_texture[face]; }
  // Sizes agree, indices in range, positions finite; names the field at fault.
  absl::Status Check() const;
};

ExportMesh FromTriangleMesh(const dense::TriangleMesh& mesh);
// The faces `face_ids` of `mesh` with only the vertices and atlases they use (both renumbered),
// colours and UVs kept.
ExportMesh SubMesh(const ExportMesh& mesh, std::span<const uint32_t> face_ids);

inline Eigen::Vector3d LocalToGltf(const Eigen::Vector3d& p) { return {p.x(), p.z(), -p.y()}; }
inline Eigen::Vector3d GltfToLocal(const Eigen::Vector3d& p) { return {p.x(), -p.z(), p.y()}; }

// The fewest Draco position quantisation bits (≤ 30) whose worst-case 3D error over a mesh whose
// largest bounding-box side is `extent_m` and largest |coordinate| `max_abs_m` is at most
// `max_error_m`. The bound is √3·Δ/2 with Δ = extent / (2^bits − 1) (rounding to the nearest
// step on each axis) plus the float32 rounding of the decoded value (√3 · max_abs · 2^-24).
struct Quantisation {
  int bits = 0;
  double error_bound_m = 0;
};
absl::StatusOr<Quantisation> ChoosePositionBits(double extent_m, double max_abs_m,
                                                double max_error_m);

struct GlbOptions {
  double max_position_error_m = 0.001;  // bounds the Draco position quantisation error
  int compression_level = 7;            // Draco 0 (fastest) … 10 (smallest)
  int uv_quantization_bits = 14;        // 1/16384 of an 8192² atlas ≈ half a texel
  nlohmann::json asset_extras = nlohmann::json::object();  // written to asset.extras
  std::string generator = "citymesh export";
};

struct GlbStats {
  Quantisation position;
  uint64_t glb_bytes = 0;
  uint64_t texture_bytes = 0;       // embedded images
  uint64_t raw_geometry_bytes = 0;  // the same geometry uncompressed (float32 attributes,
                                    // uint32 indices, after Draco's per-corner deduplication)
  uint64_t points = 0;              // glTF vertices (distinct position/uv/colour corners)
  uint64_t faces = 0;
};

// Encodes `mesh` as a Draco-compressed glb into `out`.
absl::StatusOr<GlbStats> EncodeGlb(const ExportMesh& mesh, const GlbOptions& options,
                                   std::vector<uint8_t>* out);

// A glb read back: JSON, the decoded Draco geometry of all primitives concatenated (positions
// in the glTF frame), and the embedded images. For tests and tools.
struct DecodedGlb {
  nlohmann::json json;
  std::vector<Eigen::Vector3f> positions;
  std::vector<std::array<uint32_t, 3>> faces;
  std::vector<Eigen::Vector2f> uv;             // per position, empty when absent
  std::vector<std::array<uint8_t, 3>> colors;  // per position, empty when absent
  std::vector<int> face_primitive;             // primitive index per face
  std::vector<int> primitive_material;         // material index per primitive (-1 none)
  std::vector<std::vector<uint8_t>> images;    // images[i] = bytes of json.images[i]
};
absl::StatusOr<DecodedGlb> DecodeGlb(std::span<const uint8_t> glb);

// Reads / writes whole files; errors name the path.
absl::StatusOr<std::vector<uint8_t>> ReadFileBytes(const std::string& path);
absl::Status WriteFileBytes(const std::string& path, std::span<const uint8_t> bytes);

}  // namespace citymesh::exporter
