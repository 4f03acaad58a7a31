// Fuzz target: the PLY readers — worker/dense/cloud/ply.* (ReadPly, under every cloud and mesh
// the worker reads), ReadCloudPly and ReadMeshPly (worker/dense/cloud/cloud.*), and the
// evaluate stage's reference cloud reader (worker/evaluate/reference_cloud.*: PLY or LAS, the
// one file of a block that comes from another tool). Input: the file's bytes; an input that
// starts with "LASF" is read as a .las reference, any other as .ply.
// Findings besides crashes and sanitizer reports: a table whose columns do not have one value
// per vertex, a face index out of range, readers that disagree about the vertex count.
#include <cstdint>
#include <string>
#include <string_view>

#include "tests/fuzz/fuzz_util.h"
#include "worker/dense/cloud/cloud.h"
#include "worker/dense/cloud/ply.h"
#include "worker/evaluate/reference_cloud.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view bytes(reinterpret_cast<const char*>(data), size);
  const bool las = bytes.substr(0, 4) == "LASF";
  const auto path = citymesh::fuzz::ScratchDir() / (las ? "input.las" : "input.ply");
  citymesh::fuzz::WriteFileOrDie(path, bytes);

  absl::StatusOr<std::vector<Eigen::Vector3d>> reference =
      citymesh::evaluate::ReadReferenceCloud(path);
  if (las) return 0;  // the PLY readers would only say "not a PLY file"
  CITYMESH_FUZZ_CHECK(reference.ok() || absl::IsInvalidArgument(reference.status()),
                      "ReadReferenceCloud: %s", reference.status().ToString().c_str());

  absl::StatusOr<citymesh::dense::PlyTable> table = citymesh::dense::ReadPly(path);
  if (!table.ok()) {
    CITYMESH_FUZZ_CHECK(absl::IsInvalidArgument(table.status()), "ReadPly: %s",
                        table.status().ToString().c_str());
    return 0;
  }
  for (const auto& [name, column] : table->vertex) {
    CITYMESH_FUZZ_CHECK(column.size() == table->num_vertices,
                        "column '%s' has %zu values for %zu vertices", name.c_str(), column.size(),
                        table->num_vertices);
  }
  for (const auto& face : table->faces) {
    for (uint32_t v : face) {
      CITYMESH_FUZZ_CHECK(v < table->num_vertices, "face index %u of %zu vertices", v,
                          table->num_vertices);
    }
  }
  if (reference.ok()) {
    CITYMESH_FUZZ_CHECK(reference->size() == table->num_vertices,
                        "reference cloud has %zu points, the table %zu vertices",
                        reference->size(), table->num_vertices);
  }
  absl::StatusOr<citymesh::dense::DenseCloud> cloud = citymesh::dense::ReadCloudPly(path);
  if (cloud.ok()) {
    CITYMESH_FUZZ_CHECK(cloud->points.size() == table->num_vertices, "cloud has %zu of %zu points",
                        cloud->points.size(), table->num_vertices);
  }
  absl::StatusOr<citymesh::dense::TriangleMesh> mesh = citymesh::dense::ReadMeshPly(path);
  if (mesh.ok()) {
    CITYMESH_FUZZ_CHECK(mesh->vertices.size() == table->num_vertices &&
                            mesh->faces.size() == table->faces.size(),
                        "mesh has %zu vertices / %zu faces, the table %zu / %zu",
                        mesh->vertices.size(), mesh->faces.size(), table->num_vertices,
                        table->faces.size());
  }
  return 0;
}
