#include "worker/evaluate/reference_cloud.h"

#include <algorithm>
#include <cstring>
#include <fstream>
#include <string>

#include "absl/status/status.h"
#include "worker/dense/cloud/ply.h"

namespace citymesh::evaluate {
namespace {

absl::Status Bad(const std::filesystem::path& path, const std::string& what) {
  return absl::InvalidArgumentError(path.string() + ": " + what);
}

template <typename T>
T At(const std::vector<char>& bytes, size_t offset) {
  T value;
  std::memcpy(&value, bytes.data() + offset, sizeof(T));
  return value;  // LAS is little-endian, like every machine we build for
}

// ASPRS LAS 1.4 R15, "Public Header Block": the offsets below are the spec's field offsets.
absl::StatusOr<std::vector<Eigen::Vector3d>> ReadLas(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(path.string() + ": cannot open");
  std::vector<char> header(375, 0);
  in.read(header.data(), static_cast<std::streamsize>(header.size()));
  const size_t got = static_cast<size_t>(in.gcount());
  if (got < 227 || std::memcmp(header.data(), "LASF", 4) != 0) {
    return Bad(path, "not a LAS file (no LASF signature or header shorter than 227 bytes)");
  }
  const int version_minor = static_cast<uint8_t>(header[25]);
  const uint32_t point_offset = At<uint32_t>(header, 96);
  const uint8_t format_byte = static_cast<uint8_t>(header[104]);
  const uint16_t record_length = At<uint16_t>(header, 105);
  uint64_t count = At<uint32_t>(header, 107);
  if (format_byte & 0xC0) {
    return Bad(path, "LAZ (compressed LAS) is not supported; decompress it first (laszip, pdal)");
  }
  if ((format_byte & 0x3F) > 10) {
    return Bad(path, "point data record format " + std::to_string(format_byte & 0x3F) +
                         " is not one of LAS 1.4's 0–10");
  }
  if (record_length < 12) return Bad(path, "point data record length below 12 bytes");
  if (version_minor >= 4 && got >= 255) {
    const uint64_t count64 = At<uint64_t>(header, 247);
    if (count64 != 0) count = count64;  // 1.4 writers may leave the legacy count at 0
  }
  const double scale[3] = {At<double>(header, 131), At<double>(header, 139),
                           At<double>(header, 147)};
  const double offset[3] = {At<double>(header, 155), At<double>(header, 163),
                            At<double>(header, 171)};
  if (!(scale[0] > 0 && scale[1] > 0 && scale[2] > 0)) {
    return Bad(path, "scale factors must be positive");
  }
  // The header's count and record length must fit the file before anything is allocated for
  // them: a 300-byte file may announce 2^64 points of 65535 bytes (issue 10, hostile input).
  std::error_code ec;
  const uint64_t file_size = std::filesystem::file_size(path, ec);
  if (ec) return absl::NotFoundError(path.string() + ": cannot read its size");
  if (point_offset > file_size || count > (file_size - point_offset) / record_length) {
    return Bad(path, "truncated: the header announces " + std::to_string(count) + " points of " +
                         std::to_string(record_length) + " bytes from offset " +
                         std::to_string(point_offset) + ", the file has " +
                         std::to_string(file_size) + " bytes");
  }
  in.clear();
  in.seekg(point_offset);
  std::vector<Eigen::Vector3d> points;
  points.reserve(count);
  std::vector<char> chunk;
  const uint64_t per_chunk = 65536;
  for (uint64_t done = 0; done < count;) {
    const uint64_t n = std::min(per_chunk, count - done);
    chunk.resize(n * record_length);
    in.read(chunk.data(), static_cast<std::streamsize>(chunk.size()));
    if (static_cast<size_t>(in.gcount()) != chunk.size()) {
      return Bad(path, "truncated: the header announces " + std::to_string(count) +
                           " points, the file holds " +
                           std::to_string(done + in.gcount() / record_length));
    }
    for (uint64_t i = 0; i < n; ++i) {
      const size_t base = i * record_length;
      points.emplace_back(At<int32_t>(chunk, base) * scale[0] + offset[0],
                          At<int32_t>(chunk, base + 4) * scale[1] + offset[1],
                          At<int32_t>(chunk, base + 8) * scale[2] + offset[2]);
    }
    done += n;
  }
  return points;
}

}  // namespace

absl::StatusOr<std::vector<Eigen::Vector3d>> ReadReferenceCloud(const std::filesystem::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return std::tolower(c); });
  if (ext == ".las") return ReadLas(path);
  if (ext != ".ply") return Bad(path, "reference cloud must be .ply or .las");
  absl::StatusOr<dense::PlyTable> table = dense::ReadPly(path);
  if (!table.ok()) return table.status();
  if (!table->Has("x") || !table->Has("y") || !table->Has("z")) {
    return Bad(path, "vertex element needs x, y and z");
  }
  const std::vector<double>& x = table->vertex.at("x");
  const std::vector<double>& y = table->vertex.at("y");
  const std::vector<double>& z = table->vertex.at("z");
  std::vector<Eigen::Vector3d> points(table->num_vertices);
  for (size_t i = 0; i < points.size(); ++i) points[i] = {x[i], y[i], z[i]};
  return points;
}

}  // namespace citymesh::evaluate
