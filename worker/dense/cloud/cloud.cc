#include "worker/dense/cloud/cloud.h"

#include <algorithm>
#include <bit>
#include <climits>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <map>
#include <utility>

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

MeshPlyStreamWriter::MeshPlyStreamWriter(std::filesystem::path path)
    : path_(std::move(path)),
      vertex_file_(path_.string() + ".vertices.tmp"),
      face_file_(path_.string() + ".faces.tmp") {
  std::error_code ec;
  if (!path_.parent_path().empty()) std::filesystem::create_directories(path_.parent_path(), ec);
  // Truncated now, appended to by each piece.
  failed_ = !std::ofstream(vertex_file_, std::ios::binary | std::ios::trunc) ||
            !std::ofstream(face_file_, std::ios::binary | std::ios::trunc);
}

MeshPlyStreamWriter::~MeshPlyStreamWriter() { RemoveTemporaries(); }

void MeshPlyStreamWriter::RemoveTemporaries() {
  std::error_code ec;
  std::filesystem::remove(vertex_file_, ec);
  std::filesystem::remove(face_file_, ec);
}

absl::Status MeshPlyStreamWriter::Append(const TriangleMesh& part) {
  if (finished_) return absl::FailedPreconditionError("mesh PLY writer already finished");
  for (const auto& face : part.faces) {
    for (uint32_t v : face) {
      if (v >= part.vertices.size()) {
        return absl::InvalidArgumentError(
            absl::StrCat("mesh face refers to vertex ", v, " of ", part.vertices.size()));
      }
    }
  }
  if (vertices_ + static_cast<int64_t>(part.vertices.size()) > int64_t{UINT32_MAX}) {
    return absl::InvalidArgumentError("mesh has more vertices than a PLY uint index holds");
  }
  // The same encoding as WritePly's (little-endian float32 x y z; uchar 3 + uint32 indices).
  std::string vertex_bytes, face_bytes;
  vertex_bytes.reserve(part.vertices.size() * 12);
  for (const auto& v : part.vertices) {
    for (int k = 0; k < 3; ++k) {
      const float value = static_cast<float>(v[k]);
      vertex_bytes.append(reinterpret_cast<const char*>(&value), sizeof value);
    }
  }
  face_bytes.reserve(part.faces.size() * 13);
  const auto offset = static_cast<uint32_t>(vertices_);
  for (const auto& face : part.faces) {
    face_bytes.push_back(3);
    for (uint32_t v : face) {
      const uint32_t index = v + offset;
      face_bytes.append(reinterpret_cast<const char*>(&index), sizeof index);
    }
  }
  std::ofstream vertex_out(vertex_file_, std::ios::binary | std::ios::app);
  std::ofstream face_out(face_file_, std::ios::binary | std::ios::app);
  vertex_out.write(vertex_bytes.data(), static_cast<std::streamsize>(vertex_bytes.size()));
  face_out.write(face_bytes.data(), static_cast<std::streamsize>(face_bytes.size()));
  if (failed_ || !vertex_out || !face_out) {
    failed_ = true;
    return absl::InternalError(absl::StrCat("cannot write the temporary files of ", path_.string()));
  }
  vertices_ += static_cast<int64_t>(part.vertices.size());
  faces_ += static_cast<int64_t>(part.faces.size());
  return absl::OkStatus();
}

absl::Status MeshPlyStreamWriter::Finish(const std::vector<std::string>& comments) {
  if (finished_) return absl::FailedPreconditionError("mesh PLY writer already finished");
  if (failed_) {
    return absl::InternalError(absl::StrCat("cannot write the temporary files of ", path_.string()));
  }
  finished_ = true;
  static_assert(std::endian::native == std::endian::little, "PLY bodies are written natively");
  std::string header = "ply\nformat binary_little_endian 1.0\n";
  for (const std::string& comment : comments) absl::StrAppend(&header, "comment ", comment, "\n");
  absl::StrAppend(&header, "element vertex ", vertices_,
                  "\nproperty float x\nproperty float y\nproperty float z\n");
  if (faces_ > 0) {
    absl::StrAppend(&header, "element face ", faces_,
                    "\nproperty list uchar uint vertex_indices\n");
  }
  header += "end_header\n";
  const std::filesystem::path temporary = path_.string() + ".tmp";
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    out.write(header.data(), static_cast<std::streamsize>(header.size()));
    for (const std::filesystem::path& piece : {vertex_file_, face_file_}) {
      std::ifstream in(piece, std::ios::binary);
      if (in.peek() != std::ifstream::traits_type::eof()) out << in.rdbuf();
    }
    if (!out) return absl::InternalError(absl::StrCat("cannot write ", temporary.string()));
  }
  RemoveTemporaries();
  std::error_code ec;
  std::filesystem::rename(temporary, path_, ec);
  if (ec) {
    return absl::InternalError(absl::StrCat("cannot rename ", temporary.string(), " to ",
                                            path_.string(), ": ", ec.message()));
  }
  return absl::OkStatus();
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

VoxelMeans ThinToVoxels(const std::vector<Eigen::Vector3d>& points,
                        const std::vector<Eigen::Vector3d>& directions, double spacing_m) {
  struct Cell {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero(), dir = Eigen::Vector3d::Zero();
    int n = 0;
  };
  std::map<std::array<int64_t, 3>, Cell> cells;
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3d& p = points[i];
    Cell& c = cells[{static_cast<int64_t>(std::floor(p.x() / spacing_m)),
                     static_cast<int64_t>(std::floor(p.y() / spacing_m)),
                     static_cast<int64_t>(std::floor(p.z() / spacing_m))}];
    c.sum += p;
    if (i < directions.size()) c.dir += directions[i];
    ++c.n;
  }
  VoxelMeans out;
  out.cells.reserve(cells.size());
  out.points.reserve(cells.size());
  out.directions.reserve(cells.size());
  for (const auto& [key, c] : cells) {
    out.cells.push_back(key);
    out.points.push_back(c.sum / c.n);
    out.directions.push_back(c.dir.norm() > 0 ? Eigen::Vector3d(c.dir.normalized())
                                              : Eigen::Vector3d::Zero());
  }
  return out;
}

}  // namespace citymesh::dense
