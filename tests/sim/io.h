// File formats of the simulator: binary PLY (double coordinates in block CRS, DESIGN.md §4),
// SHA-256 of written files, atomic-enough file writes and JSON number rounding.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "tests/sim/geometry.h"
#include "tests/sim/lidar.h"
#include "tests/sim/scene.h"

namespace citymesh::sim {

std::string Sha256Hex(const void* data, size_t size);
void WriteFile(const std::filesystem::path& path, const void* data, size_t size);
void WriteText(const std::filesystem::path& path, const std::string& text);

// Rounds to a fixed number of decimals so JSON files are readable and stable.
double Round(double v, int decimals);

// Static scene as a binary PLY in block coordinates: double x y z; per face the material and
// region ids (names listed in header comments).
void WriteMeshPly(const std::filesystem::path& path, const Scene& scene);
void WriteLidarPly(const std::filesystem::path& path, const std::vector<LidarPoint>& points,
                   const Vec3& origin);

// A triangle mesh read from PLY (ascii or binary little endian; float or double vertices;
// optional per-face uchar "material").
struct PlyMesh {
  std::vector<Vec3> vertices;
  std::vector<std::array<uint32_t, 3>> faces;
  std::vector<int> face_material;  // -1 when absent
  // Textured faces (OBJ with map_Kd, glTF base colour textures); face_texture is empty or has
  // one entry per face, -1 for untextured faces. face_uv_px holds the corners' positions in
  // level-0 texels of that texture (x right, y down from the image top).
  std::vector<Texture> textures;
  std::vector<int32_t> face_texture;
  std::vector<std::array<Vec2, 3>> face_uv_px;
};
PlyMesh ReadPly(const std::filesystem::path& path);
// Wavefront OBJ: `v`, `vt` and `f` records (polygons fan-triangulated, v/vt/vn and negative
// indices accepted); `mtllib` + `usemtl` materials with a `map_Kd` image texture the faces that
// have texture coordinates, other faces get procedural materials.
PlyMesh ReadObj(const std::filesystem::path& path);
// glTF 2.0 (.gltf with external or data-URI buffers, or .glb): triangle primitives of the
// default scene's node tree with their transforms, the base colour texture of their material
// (TEXCOORD_n as the material says). glTF is y-up: positions are turned to z-up,
// (x, y, z)_gltf -> (x, -z, y). Draco-compressed files are refused with a message.
PlyMesh ReadGltf(const std::filesystem::path& path);
// By extension: .ply, .obj, .gltf or .glb.
PlyMesh ReadMesh(const std::filesystem::path& path);

}  // namespace citymesh::sim
