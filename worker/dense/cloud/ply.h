// A small PLY reader and writer for the clouds and meshes of the dense part (DESIGN.md §4:
// "binary PLY clouds with normal, platform and σ, PLY meshes"). It reads what our own stages and
// the simulator write and what CloudCompare, MeshLab, PDAL and Open3D write: ascii and binary
// little-endian files, any scalar vertex properties (by name), and a face element with one list
// property of vertex indices. Values are converted to double on reading, so a caller asks for
// "x" without caring whether the file holds float (local frame) or double (block CRS).
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace citymesh::dense {

enum class PlyType { kInt8, kUint8, kInt16, kUint16, kInt32, kUint32, kFloat32, kFloat64 };

// One vertex property to write: its name, stored type and one value per vertex.
struct PlyColumn {
  std::string name;
  PlyType type = PlyType::kFloat32;
  std::vector<double> values;
};

struct PlyTable {
  std::vector<std::string> comments;
  // Vertex properties by name, every vector with one value per vertex.
  std::map<std::string, std::vector<double>> vertex;
  std::map<std::string, PlyType> vertex_type;  // as stored in the file
  std::vector<std::array<uint32_t, 3>> faces;  // triangles; polygons are fan-triangulated
  size_t num_vertices = 0;

  bool Has(const std::string& name) const { return vertex.count(name) > 0; }
};

// InvalidArgument naming the file and what is wrong (unknown format, a face index out of range,
// a truncated body...); NotFound when the file does not exist.
absl::StatusOr<PlyTable> ReadPly(const std::filesystem::path& path);

// Writes binary little-endian PLY: the columns as vertex properties in the given order, then the
// faces (uchar count, uint vertex_indices) when there are any. Written to a temporary name and
// renamed, so a reader never sees half a file. InvalidArgument when the columns differ in length.
absl::Status WritePly(const std::filesystem::path& path, const std::vector<PlyColumn>& columns,
                      const std::vector<std::array<uint32_t, 3>>& faces = {},
                      const std::vector<std::string>& comments = {});

}  // namespace citymesh::dense
