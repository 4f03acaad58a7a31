// The dense point cloud that the fuse stage writes and the mesh stage reads (DESIGN.md §4 result
// `dense.ply`), and the triangle mesh of the mesh stage (`mesh.ply`), with their PLY files.
//
// Both are in the job's LOCAL frame (block CRS = local + sfm/origin.json), so float coordinates
// keep millimetres. A point carries what the paper's fusion needs downstream: the normal (Poisson
// needs oriented normals), the colour, the platform that measured it and σ, the standard
// deviation of its depth in metres (the redundancy test keeps the smaller σ).
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/block.h"

namespace citymesh::dense {

struct CloudPoint {
  Eigen::Vector3f position = Eigen::Vector3f::Zero();  // local frame, metres
  Eigen::Vector3f normal = Eigen::Vector3f::Zero();    // unit, towards the cameras; 0 = unknown
  std::array<uint8_t, 3> rgb = {128, 128, 128};
  api::Platform platform = api::Platform::kAerial;
  float sigma_m = 0;  // σ of the depth measurement; 0 = unknown
};

struct DenseCloud {
  std::vector<CloudPoint> points;
  std::vector<std::string> comments;  // written as PLY comments
};

// Binary little-endian PLY: float x y z nx ny nz, uchar red green blue platform (0 aerial,
// 1 mms, 2 backpack), float sigma.
absl::Status WriteCloudPly(const std::filesystem::path& path, const DenseCloud& cloud);
// Needs x y z; normal, colour, platform and sigma are read when present (any numeric type), so
// clouds from other tools load too. A platform value outside 0..2 is an error naming the file.
absl::StatusOr<DenseCloud> ReadCloudPly(const std::filesystem::path& path);

// Points thinned to one per cell of a spacing_m grid from the origin: per occupied cell its
// index, the mean position and the normalised mean direction of its points (zero when they
// cancel; directions may be shorter than points, the rest count as zero). Cells in index order.
struct VoxelMeans {
  std::vector<std::array<int64_t, 3>> cells;
  std::vector<Eigen::Vector3d> points, directions;
};
VoxelMeans ThinToVoxels(const std::vector<Eigen::Vector3d>& points,
                        const std::vector<Eigen::Vector3d>& directions, double spacing_m);

struct TriangleMesh {
  std::vector<Eigen::Vector3d> vertices;  // local frame unless a comment says otherwise
  std::vector<std::array<uint32_t, 3>> faces;
  std::vector<std::string> comments;
};

// Binary PLY with float x y z (local frame) or, with `double_precision`, double x y z (for block
// CRS coordinates, DESIGN.md §4), and a triangle face list.
absl::Status WriteMeshPly(const std::filesystem::path& path, const TriangleMesh& mesh,
                          bool double_precision = false);
absl::StatusOr<TriangleMesh> ReadMeshPly(const std::filesystem::path& path);

// Writes the float mesh PLY of WriteMeshPly piece by piece, so the whole mesh is never in memory
// (the mesh stage's tiles): vertices and faces go to two temporary files beside `path`, which
// Finish() joins under the header. A writer destroyed unfinished removes its temporaries and
// leaves `path` untouched.
class MeshPlyStreamWriter {
 public:
  explicit MeshPlyStreamWriter(std::filesystem::path path);
  ~MeshPlyStreamWriter();
  MeshPlyStreamWriter(const MeshPlyStreamWriter&) = delete;
  MeshPlyStreamWriter& operator=(const MeshPlyStreamWriter&) = delete;

  // Appends `part` (its face indices refer to its own vertices). InvalidArgument for a face
  // beyond its vertices; Internal when a temporary file cannot be written.
  absl::Status Append(const TriangleMesh& part);
  // Writes `path` (atomically, by rename) with these comments.
  absl::Status Finish(const std::vector<std::string>& comments);
  int64_t vertices() const { return vertices_; }
  int64_t faces() const { return faces_; }

 private:
  void RemoveTemporaries();
  std::filesystem::path path_, vertex_file_, face_file_;
  int64_t vertices_ = 0, faces_ = 0;
  bool failed_ = false, finished_ = false;
};

}  // namespace citymesh::dense
