#include "worker/dense/cloud/ply.h"

#include <cstring>
#include <fstream>
#include <sstream>
#include <system_error>

#include "absl/strings/str_cat.h"

namespace citymesh::dense {
namespace {

struct PropertySpec {
  std::string name;
  PlyType type = PlyType::kFloat32;
  bool is_list = false;
  PlyType count_type = PlyType::kUint8;
};

struct ElementSpec {
  std::string name;
  size_t count = 0;
  std::vector<PropertySpec> properties;
};

bool ParseType(const std::string& word, PlyType* type) {
  static const std::map<std::string, PlyType> kTypes = {
      {"char", PlyType::kInt8},     {"int8", PlyType::kInt8},       {"uchar", PlyType::kUint8},
      {"uint8", PlyType::kUint8},   {"short", PlyType::kInt16},     {"int16", PlyType::kInt16},
      {"ushort", PlyType::kUint16}, {"uint16", PlyType::kUint16},   {"int", PlyType::kInt32},
      {"int32", PlyType::kInt32},   {"uint", PlyType::kUint32},     {"uint32", PlyType::kUint32},
      {"float", PlyType::kFloat32}, {"float32", PlyType::kFloat32}, {"double", PlyType::kFloat64},
      {"float64", PlyType::kFloat64}};
  auto it = kTypes.find(word);
  if (it == kTypes.end()) return false;
  *type = it->second;
  return true;
}

const char* TypeName(PlyType type) {
  switch (type) {
    case PlyType::kInt8: return "char";
    case PlyType::kUint8: return "uchar";
    case PlyType::kInt16: return "short";
    case PlyType::kUint16: return "ushort";
    case PlyType::kInt32: return "int";
    case PlyType::kUint32: return "uint";
    case PlyType::kFloat32: return "float";
    case PlyType::kFloat64: return "double";
  }
  return "float";
}

size_t TypeSize(PlyType type) {
  switch (type) {
    case PlyType::kInt8:
    case PlyType::kUint8: return 1;
    case PlyType::kInt16:
    case PlyType::kUint16: return 2;
    case PlyType::kInt32:
    case PlyType::kUint32:
    case PlyType::kFloat32: return 4;
    case PlyType::kFloat64: return 8;
  }
  return 4;
}

// Machines here are little-endian (x86-64, arm64), as is the only binary PLY we read.
double Decode(PlyType type, const unsigned char* p) {
  switch (type) {
    case PlyType::kInt8: return static_cast<int8_t>(*p);
    case PlyType::kUint8: return *p;
    case PlyType::kInt16: { int16_t v; std::memcpy(&v, p, 2); return v; }
    case PlyType::kUint16: { uint16_t v; std::memcpy(&v, p, 2); return v; }
    case PlyType::kInt32: { int32_t v; std::memcpy(&v, p, 4); return v; }
    case PlyType::kUint32: { uint32_t v; std::memcpy(&v, p, 4); return v; }
    case PlyType::kFloat32: { float v; std::memcpy(&v, p, 4); return v; }
    case PlyType::kFloat64: { double v; std::memcpy(&v, p, 8); return v; }
  }
  return 0;
}

void Encode(PlyType type, double value, std::string* out) {
  unsigned char buf[8];
  switch (type) {
    case PlyType::kInt8: { int8_t v = static_cast<int8_t>(value); std::memcpy(buf, &v, 1); break; }
    case PlyType::kUint8: { uint8_t v = static_cast<uint8_t>(value); std::memcpy(buf, &v, 1); break; }
    case PlyType::kInt16: { int16_t v = static_cast<int16_t>(value); std::memcpy(buf, &v, 2); break; }
    case PlyType::kUint16: { uint16_t v = static_cast<uint16_t>(value); std::memcpy(buf, &v, 2); break; }
    case PlyType::kInt32: { int32_t v = static_cast<int32_t>(value); std::memcpy(buf, &v, 4); break; }
    case PlyType::kUint32: { uint32_t v = static_cast<uint32_t>(value); std::memcpy(buf, &v, 4); break; }
    case PlyType::kFloat32: { float v = static_cast<float>(value); std::memcpy(buf, &v, 4); break; }
    case PlyType::kFloat64: std::memcpy(buf, &value, 8); break;
  }
  out->append(reinterpret_cast<const char*>(buf), TypeSize(type));
}

absl::Status Bad(const std::filesystem::path& path, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat(path.string(), ": ", what));
}

// Appends the triangles of a polygon (fan) after checking its indices.
absl::Status AddPolygon(const std::filesystem::path& path, const std::vector<uint32_t>& polygon,
                        size_t num_vertices, PlyTable* table) {
  for (uint32_t index : polygon) {
    if (index >= num_vertices) {
      return Bad(path, absl::StrCat("face refers to vertex ", index, " but there are only ",
                                    num_vertices));
    }
  }
  for (size_t k = 2; k < polygon.size(); ++k) {
    table->faces.push_back({polygon[0], polygon[k - 1], polygon[k]});
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<PlyTable> ReadPly(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path.string()));
  std::string line;
  if (!std::getline(in, line) || line.rfind("ply", 0) != 0) return Bad(path, "not a PLY file");
  bool ascii = false;
  PlyTable table;
  std::vector<ElementSpec> elements;
  bool header_done = false;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::istringstream words(line);
    std::string keyword;
    words >> keyword;
    if (keyword == "format") {
      std::string format;
      words >> format;
      if (format == "ascii") {
        ascii = true;
      } else if (format != "binary_little_endian") {
        return Bad(path, absl::StrCat("PLY format '", format,
                                      "' is not supported (ascii or binary_little_endian)"));
      }
    } else if (keyword == "comment" || keyword == "obj_info") {
      table.comments.push_back(line.size() > 8 ? line.substr(8) : "");
    } else if (keyword == "element") {
      ElementSpec element;
      long long count = -1;
      words >> element.name >> count;
      if (count < 0) return Bad(path, absl::StrCat("bad element line '", line, "'"));
      // Two vertex elements would leave columns of different lengths (issue 10, hostile input).
      if (element.name == "vertex") {
        for (const ElementSpec& earlier : elements) {
          if (earlier.name == "vertex") return Bad(path, "more than one vertex element");
        }
      }
      element.count = static_cast<size_t>(count);
      elements.push_back(element);
    } else if (keyword == "property") {
      if (elements.empty()) return Bad(path, "property before any element");
      PropertySpec property;
      std::string type;
      words >> type;
      if (type == "list") {
        std::string count_type, item_type;
        words >> count_type >> item_type >> property.name;
        property.is_list = true;
        if (!ParseType(count_type, &property.count_type) || !ParseType(item_type, &property.type)) {
          return Bad(path, absl::StrCat("unknown type in '", line, "'"));
        }
      } else {
        words >> property.name;
        if (!ParseType(type, &property.type)) {
          return Bad(path, absl::StrCat("unknown type in '", line, "'"));
        }
      }
      elements.back().properties.push_back(property);
    } else if (keyword == "end_header") {
      header_done = true;
      break;
    }
  }
  if (!header_done) return Bad(path, "no end_header");

  std::string body((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const unsigned char* p = reinterpret_cast<const unsigned char*>(body.data());
  const unsigned char* end = p + body.size();
  std::istringstream text(ascii ? body : std::string());

  // The next value of the body in the file's encoding; false when the body ends early.
  const auto next_value = [&](PlyType type, double* value) {
    if (ascii) return static_cast<bool>(text >> *value);
    if (p + TypeSize(type) > end) return false;
    *value = Decode(type, p);
    p += TypeSize(type);
    return true;
  };

  for (const ElementSpec& element : elements) {
    // Every row takes at least one byte per property (a digit in ascii), so a count the body
    // cannot hold is refused before anything is allocated for it: a 100-byte file announcing
    // 10^12 vertices must not ask for terabytes (issue 10, hostile input).
    size_t min_row_bytes = 0;
    for (const PropertySpec& property : element.properties) {
      const PlyType first = property.is_list ? property.count_type : property.type;
      min_row_bytes += ascii ? 1 : TypeSize(first);
    }
    const size_t body_left = ascii ? body.size() : static_cast<size_t>(end - p);
    if (min_row_bytes > 0 && element.count > body_left / min_row_bytes) {
      return Bad(path, absl::StrCat("element '", element.name, "' announces ", element.count,
                                    " rows but the rest of the body has only ", body_left,
                                    " bytes"));
    }
    const bool is_vertex = element.name == "vertex";
    const bool is_face = element.name == "face";
    std::vector<std::vector<double>*> columns;
    if (is_vertex) {
      table.num_vertices = element.count;
      for (const PropertySpec& property : element.properties) {
        if (property.is_list) {
          columns.push_back(nullptr);
          continue;
        }
        std::vector<double>& column = table.vertex[property.name];
        column.resize(element.count);
        table.vertex_type[property.name] = property.type;
        columns.push_back(&column);
      }
    }
    std::vector<uint32_t> polygon;
    // An element without properties has nothing to read, however many rows it announces.
    const size_t rows = element.properties.empty() ? 0 : element.count;
    for (size_t row = 0; row < rows; ++row) {
      for (size_t k = 0; k < element.properties.size(); ++k) {
        const PropertySpec& property = element.properties[k];
        double value = 0;
        if (!property.is_list) {
          if (!next_value(property.type, &value)) return Bad(path, "truncated body");
          if (is_vertex) (*columns[k])[row] = value;
          continue;
        }
        double count = 0;
        if (!next_value(property.count_type, &count)) return Bad(path, "truncated body");
        // Written so that NaN fails too: casting it to int would be undefined.
        if (!(count >= 0 && count <= 1e6)) return Bad(path, "bad list length");
        polygon.clear();
        for (int i = 0; i < static_cast<int>(count); ++i) {
          if (!next_value(property.type, &value)) return Bad(path, "truncated body");
          if (!(value >= 0 && value <= 4294967295.0)) {
            return Bad(path, "face vertex index is negative, too large or not a number");
          }
          polygon.push_back(static_cast<uint32_t>(value));
        }
        if (is_face && (property.name == "vertex_indices" || property.name == "vertex_index")) {
          if (absl::Status s = AddPolygon(path, polygon, table.num_vertices, &table); !s.ok()) {
            return s;
          }
        }
      }
    }
  }
  return table;
}

absl::Status WritePly(const std::filesystem::path& path, const std::vector<PlyColumn>& columns,
                      const std::vector<std::array<uint32_t, 3>>& faces,
                      const std::vector<std::string>& comments) {
  const size_t n = columns.empty() ? 0 : columns.front().values.size();
  for (const PlyColumn& column : columns) {
    if (column.values.size() != n) {
      return absl::InvalidArgumentError(absl::StrCat("PLY column '", column.name, "' has ",
                                                     column.values.size(), " values, expected ",
                                                     n));
    }
  }
  std::string header = "ply\nformat binary_little_endian 1.0\n";
  for (const std::string& comment : comments) absl::StrAppend(&header, "comment ", comment, "\n");
  absl::StrAppend(&header, "element vertex ", n, "\n");
  for (const PlyColumn& column : columns) {
    absl::StrAppend(&header, "property ", TypeName(column.type), " ", column.name, "\n");
  }
  if (!faces.empty()) {
    absl::StrAppend(&header, "element face ", faces.size(),
                    "\nproperty list uchar uint vertex_indices\n");
  }
  header += "end_header\n";
  std::string body;
  size_t row_bytes = 0;
  for (const PlyColumn& column : columns) row_bytes += TypeSize(column.type);
  body.reserve(n * row_bytes + faces.size() * 13);
  for (size_t i = 0; i < n; ++i) {
    for (const PlyColumn& column : columns) Encode(column.type, column.values[i], &body);
  }
  for (const auto& face : faces) {
    body.push_back(3);
    for (uint32_t v : face) Encode(PlyType::kUint32, v, &body);
  }
  std::error_code ec;
  if (!path.parent_path().empty()) std::filesystem::create_directories(path.parent_path(), ec);
  const std::filesystem::path temporary = path.string() + ".tmp";
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    out.write(header.data(), static_cast<std::streamsize>(header.size()));
    out.write(body.data(), static_cast<std::streamsize>(body.size()));
    if (!out) return absl::InternalError(absl::StrCat("cannot write ", temporary.string()));
  }
  std::filesystem::rename(temporary, path, ec);
  if (ec) {
    return absl::InternalError(absl::StrCat("cannot rename ", temporary.string(), " to ",
                                            path.string(), ": ", ec.message()));
  }
  return absl::OkStatus();
}

}  // namespace citymesh::dense
