// The block's reference cloud (block.json `reference`, DESIGN.md §4): the LiDAR points whose
// distance to the mesh the accuracy report measures. PLY (any scalar type, ascii or binary, via
// worker/dense/cloud/ply.h) or LAS 1.0–1.4 (uncompressed, every point data record format 0–10).
// Points stay in the file's coordinates (block CRS), as doubles: a float keeps only ~6 cm at the
// Hong Kong 1980 grid's 800 000 m.
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <vector>

#include "absl/status/statusor.h"

namespace citymesh::evaluate {

// By extension (.ply / .las, any case). NotFound when the file is missing; InvalidArgument naming
// the file for an unknown extension, a LAZ (compressed) file, a truncated body or a PLY without
// x y z.
absl::StatusOr<std::vector<Eigen::Vector3d>> ReadReferenceCloud(const std::filesystem::path& path);

}  // namespace citymesh::evaluate
