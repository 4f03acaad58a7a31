#include "worker/dense/cloud/cloud.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "worker/dense/cloud/ply.h"

namespace citymesh::dense {
namespace {

absl::Status RequireXyz(const std::filesystem::path& path, const PlyTable& table) {
  for (const char* name : {"x", "y", "z"}) {
    if (!table.Has(name)) {
      return absl::InvalidArgumentError(
          absl::StrCat(path.string(), ": vertex property '", name, "' is missing"));
    }
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status WriteCloudPly(const std::filesystem::path& path, const DenseCloud& cloud) {
  const size_t n = cloud.points.size();
  std::vector<PlyColumn> columns = {
      {"x", PlyType::kFloat32, {}},      {"y", PlyType::kFloat32, {}},
      {"z", PlyType::kFloat32, {}},      {"nx", PlyType::kFloat32, {}},
      {"ny", PlyType::kFloat32, {}},     {"nz", PlyType::kFloat32, {}},
      {"red", PlyType::kUint8, {}},      {"green", PlyType::kUint8, {}},
      {"blue", PlyType::kUint8, {}},     {"platform", PlyType::kUint8, {}},
      {"sigma", PlyType::kFloat32, {}}};
  for (PlyColumn& column : columns) column.values.resize(n);
  for (size_t i = 0; i < n; ++i) {
    const CloudPoint& p = cloud.points[i];
    for (int k = 0; k < 3; ++k) {
      columns[k].values[i] = p.position[k];
      columns[3 + k].values[i] = p.normal[k];
      columns[6 + k].values[i] = p.rgb[k];
    }
    columns[9].values[i] = static_cast<int>(p.platform);
    columns[10].values[i] = p.sigma_m;
  }
  std::vector<std::string> comments = {
      "citymesh dense cloud, local frame (block CRS = local + sfm/origin.json)",
      "platform 0 = aerial, 1 = mms, 2 = backpack; sigma = depth standard deviation in metres"};
  comments.insert(comments.end(), cloud.comments.begin(), cloud.comments.end());
  return WritePly(path, columns, {}, comments);
}

absl::StatusOr<DenseCloud> ReadCloudPly(const std::filesystem::path& path) {
  absl::StatusOr<PlyTable> table = ReadPly(path);
  if (!table.ok()) return table.status();
  if (absl::Status s = RequireXyz(path, *table); !s.ok()) return s;
  DenseCloud cloud;
  cloud.comments = table->comments;
  cloud.points.resize(table->num_vertices);
  const auto column = [&](const char* name) -> const std::vector<double>* {
    auto it = table->vertex.find(name);
    return it == table->vertex.end() ? nullptr : &it->second;
  };
  const std::vector<double>* xyz[3] = {column("x"), column("y"), column("z")};
  const std::vector<double>* normal[3] = {column("nx"), column("ny"), column("nz")};
  const std::vector<double>* rgb[3] = {column("red"), column("green"), column("blue")};
  const std::vector<double>* platform = column("platform");
  const std::vector<double>* sigma = column("sigma");
  for (size_t i = 0; i < cloud.points.size(); ++i) {
    CloudPoint& p = cloud.points[i];
    for (int k = 0; k < 3; ++k) {
      p.position[k] = static_cast<float>((*xyz[k])[i]);
      if (normal[k]) p.normal[k] = static_cast<float>((*normal[k])[i]);
      if (rgb[k]) {
        // std::clamp passes NaN through, and NaN → uint8_t is undefined behaviour.
        const double value = (*rgb[k])[i];
        p.rgb[k] = std::isnan(value) ? 0 : static_cast<uint8_t>(std::clamp(value, 0.0, 255.0));
      }
    }
    if (platform) {
      const double value = (*platform)[i];
      if (value != 0 && value != 1 && value != 2) {
        return absl::InvalidArgumentError(absl::StrCat(path.string(), ": vertex ", i,
                                                       " has platform ", value,
                                                       " (0 aerial, 1 mms, 2 backpack)"));
      }
      p.platform = static_cast<api::Platform>(static_cast<int>(value));
    }
    if (sigma) p.sigma_m = static_cast<float>((*sigma)[i]);
  }
  return cloud;
}

absl::Status WriteMeshPly(const std::filesystem::path& path, const TriangleMesh& mesh,
                          bool double_precision) {
  const PlyType type = double_precision ? PlyType::kFloat64 : PlyType::kFloat32;
  std::vector<PlyColumn> columns = {{"x", type, {}}, {"y", type, {}}, {"z", type, {}}};
  for (PlyColumn& column : columns) column.values.resize(mesh.vertices.size());
  for (size_t i = 0; i < mesh.vertices.size(); ++i) {
    for (int k = 0; k < 3; ++k) columns[k].values[i] = mesh.vertices[i][k];
  }
  for (const auto& face : mesh.faces) {
    for (uint32_t v : face) {
      if (v >= mesh.vertices.size()) {
        return absl::InvalidArgumentError(
            absl::StrCat("mesh face refers to vertex ", v, " of ", mesh.vertices.size()));
      }
    }
  }
  return WritePly(path, columns, mesh.faces, mesh.comments);
}

absl::StatusOr<TriangleMesh> ReadMeshPly(const std::filesystem::path& path) {
  absl::StatusOr<PlyTable> table = ReadPly(path);
  if (!table.ok()) return table.status();
  if (absl::Status s = RequireXyz(path, *table); !s.ok()) return s;
  TriangleMesh mesh;
  mesh.comments = table->comments;
  mesh.vertices.resize(table->num_vertices);
  const std::vector<double>& x = table->vertex.at("x");
  const std::vector<double>& y = table->vertex.at("y");
  const std::vector<double>& z = table->vertex.at("z");
  for (size_t i = 0; i < mesh.vertices.size(); ++i) mesh.vertices[i] = {x[i], y[i], z[i]};
  mesh.faces = std::move(table->faces);
  return mesh;
}

}  // namespace citymesh::dense
