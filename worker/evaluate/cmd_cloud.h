// The colour-ramped reference cloud of the report (result layout `cmd.ply`, `cmd.glb`): every
// reference point coloured by its unsigned distance to the mesh, blue at 0 m through cyan, green
// and yellow to red at the ramp's end and beyond — the paper's figures (3.2) and CloudCompare's
// default "Blue>Green>Yellow>Red" scale, so the two can be put side by side.
//
// Both files are in the job's local frame (block CRS = local + sfm/origin.json), like mesh.ply
// and model.glb, so a viewer overlays them without a transform.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"

namespace citymesh::evaluate {

// sRGB colour of distance `d_m` on the ramp 0..ramp_max_m (clamped; NaN → grey).
std::array<uint8_t, 3> DistanceColour(double d_m, double ramp_max_m);

// Binary PLY: float x y z (local frame), uchar red green blue, float distance (metres, the
// scalar field CloudCompare shows). `comments` go into the header (origin, CRS, ramp).
absl::Status WriteCmdPly(const std::filesystem::path& path,
                         const std::vector<Eigen::Vector3f>& local_points,
                         const std::vector<double>& distances, double ramp_max_m,
                         const std::vector<std::string>& comments);

// A glTF 2.0 binary with one POINTS primitive: float32 positions and normalised-ubyte COLOR_0,
// unlit. Not Draco-compressed: KHR_draco_mesh_compression allows only triangle primitives, and a
// portal must be able to load the file without extensions. Positions are converted to glTF's
// y-up frame as model.glb does ((x, y, z) → (x, z, −y), worker/export/glb.h LocalToGltf), so
// both overlay; `asset_extras` goes to asset.extras (origin, CRS).
absl::StatusOr<std::vector<uint8_t>> EncodePointsGlb(
    const std::vector<Eigen::Vector3f>& local_points,
    const std::vector<std::array<uint8_t, 3>>& colours, const nlohmann::json& asset_extras);

}  // namespace citymesh::evaluate
