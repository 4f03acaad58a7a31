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
};
PlyMesh ReadPly(const std::filesystem::path& path);
// Wavefront OBJ: `v` and `f` records (polygons fan-triangulated, v/vt/vn and negative indices
// accepted); materials and textures are ignored (faces get procedural materials).
PlyMesh ReadObj(const std::filesystem::path& path);
// By extension: .ply or .obj.
PlyMesh ReadMesh(const std::filesystem::path& path);

}  // namespace citymesh::sim
