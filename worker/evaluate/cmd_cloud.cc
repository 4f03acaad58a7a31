#include "worker/evaluate/cmd_cloud.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "api/distance_colour.h"
#include "worker/dense/cloud/ply.h"

namespace citymesh::evaluate {

std::array<uint8_t, 3> DistanceColour(double d_m, double ramp_max_m) {
  return api::DistanceColour(d_m, ramp_max_m);
}

absl::Status WriteCmdPly(const std::filesystem::path& path,
                         const std::vector<Eigen::Vector3f>& local_points,
                         const std::vector<double>& distances, double ramp_max_m,
                         const std::vector<std::string>& comments) {
  if (distances.size() != local_points.size()) {
    return absl::InvalidArgumentError("WriteCmdPly: one distance per point expected");
  }
  const size_t n = local_points.size();
  std::vector<dense::PlyColumn> columns = {
      {"x", dense::PlyType::kFloat32, {}},       {"y", dense::PlyType::kFloat32, {}},
      {"z", dense::PlyType::kFloat32, {}},       {"red", dense::PlyType::kUint8, {}},
      {"green", dense::PlyType::kUint8, {}},     {"blue", dense::PlyType::kUint8, {}},
      {"distance", dense::PlyType::kFloat32, {}}};
  for (dense::PlyColumn& c : columns) c.values.resize(n);
  for (size_t i = 0; i < n; ++i) {
    const std::array<uint8_t, 3> rgb = DistanceColour(distances[i], ramp_max_m);
    for (int k = 0; k < 3; ++k) {
      columns[k].values[i] = local_points[i][k];
      columns[3 + k].values[i] = rgb[k];
    }
    columns[6].values[i] = distances[i];
  }
  return dense::WritePly(path, columns, {}, comments);
}

absl::StatusOr<std::vector<uint8_t>> EncodePointsGlb(
    const std::vector<Eigen::Vector3f>& local_points,
    const std::vector<std::array<uint8_t, 3>>& colours, const nlohmann::json& asset_extras) {
  const size_t n = local_points.size();
  if (n == 0) return absl::InvalidArgumentError("EncodePointsGlb: no points");
  if (colours.size() != n)
    return absl::InvalidArgumentError("EncodePointsGlb: one colour per point");
  // BIN chunk: positions (12 bytes each) then colours (4 bytes each, RGBA with opaque alpha: a
  // vertex attribute's elements must start at multiples of 4 bytes, which VEC3 ubyte breaks).
  std::vector<uint8_t> bin(n * 16);
  Eigen::Vector3f lo = Eigen::Vector3f::Constant(std::numeric_limits<float>::max());
  Eigen::Vector3f hi = -lo;
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3f& p = local_points[i];
    if (!p.allFinite()) {
      return absl::InvalidArgumentError("EncodePointsGlb: point " + std::to_string(i) +
                                        " is not finite");
    }
    const Eigen::Vector3f g(p.x(), p.z(), -p.y());
    lo = lo.cwiseMin(g);
    hi = hi.cwiseMax(g);
    std::memcpy(bin.data() + 12 * i, g.data(), 12);
    uint8_t* c = bin.data() + 12 * n + 4 * i;
    c[0] = colours[i][0];
    c[1] = colours[i][1];
    c[2] = colours[i][2];
    c[3] = 255;
  }
  nlohmann::json asset = {{"version", "2.0"}, {"generator", "citymesh evaluate"}};
  if (!asset_extras.empty()) asset["extras"] = asset_extras;
  const nlohmann::json json = {
      {"asset", asset},
      {"extensionsUsed", {"KHR_materials_unlit"}},
      {"scene", 0},
      {"scenes", {{{"nodes", {0}}}}},
      {"nodes", {{{"mesh", 0}, {"name", "cmd"}}}},
      {"materials",
       {{{"name", "distance ramp"},
         {"pbrMetallicRoughness", {{"metallicFactor", 0.0}, {"roughnessFactor", 1.0}}},
         {"extensions", {{"KHR_materials_unlit", nlohmann::json::object()}}}}}},
      {"meshes",
       {{{"name", "cmd"},
         {"primitives",
          {{{"attributes", {{"POSITION", 0}, {"COLOR_0", 1}}}, {"mode", 0}, {"material", 0}}}}}}},
      {"buffers", {{{"byteLength", bin.size()}}}},
      {"bufferViews",
       {{{"buffer", 0}, {"byteOffset", 0}, {"byteLength", 12 * n}, {"target", 34962}},
        {{"buffer", 0}, {"byteOffset", 12 * n}, {"byteLength", 4 * n}, {"target", 34962}}}},
      {"accessors",
       {{{"bufferView", 0},
         {"componentType", 5126},
         {"count", n},
         {"type", "VEC3"},
         {"min", {lo.x(), lo.y(), lo.z()}},
         {"max", {hi.x(), hi.y(), hi.z()}}},
        {{"bufferView", 1},
         {"componentType", 5121},
         {"normalized", true},
         {"count", n},
         {"type", "VEC4"}}}}};
  std::string json_text = json.dump();
  json_text.resize((json_text.size() + 3) / 4 * 4, ' ');  // chunks are 4-byte aligned
  const uint32_t total =
      12 + 8 + static_cast<uint32_t>(json_text.size()) + 8 + static_cast<uint32_t>(bin.size());
  std::vector<uint8_t> out;
  out.reserve(total);
  const auto put32 = [&out](uint32_t v) {
    for (int k = 0; k < 4; ++k) out.push_back(static_cast<uint8_t>(v >> (8 * k)));
  };
  put32(0x46546C67);  // "glTF"
  put32(2);
  put32(total);
  put32(static_cast<uint32_t>(json_text.size()));
  put32(0x4E4F534A);  // "JSON"
  out.insert(out.end(), json_text.begin(), json_text.end());
  put32(static_cast<uint32_t>(bin.size()));
  put32(0x004E4942);  // "BIN\0"
  out.insert(out.end(), bin.begin(), bin.end());
  return out;
}

}  // namespace citymesh::evaluate
