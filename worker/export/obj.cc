#include "worker/export/obj.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <memory>
#include <sstream>

#include "absl/strings/str_cat.h"

namespace citymesh::exporter {
namespace {

struct FileCloser {
  void operator()(std::FILE* f) const { std::fclose(f); }
};
using File = std::unique_ptr<std::FILE, FileCloser>;

}  // namespace

absl::StatusOr<ObjFiles> WriteObj(const ExportMesh& mesh, const std::filesystem::path& obj_path,
                                  const std::vector<std::string>& header) {
  if (absl::Status s = mesh.Check(); !s.ok()) return s;
  ObjFiles files;
  const std::string stem = obj_path.stem().string();
  const std::filesystem::path dir = obj_path.parent_path();
  const std::filesystem::path mtl_path = dir / (stem + ".mtl");

  // Material library and textures.
  {
    File mtl(std::fopen(mtl_path.string().c_str(), "wb"));
    if (!mtl) return absl::PermissionDeniedError(absl::StrCat("cannot write ", mtl_path.string()));
    std::fprintf(mtl.get(), "# citymesh export\n");
    if (!mesh.textured()) {
      std::fprintf(mtl.get(),
                   "newmtl untextured\nKa 0 0 0\nKd 0.8 0.8 0.8\nKs 0 0 0\nd 1\nillum 1\n");
    }
    for (size_t t = 0; mesh.textured() && t < mesh.textures.size(); ++t) {
      const std::string ext = mesh.textures[t].mime_type == "image/png" ? "png" : "jpg";
      const std::string name = absl::StrCat(stem, "_atlas", t, ".", ext);
      if (absl::Status s = WriteFileBytes((dir / name).string(), mesh.textures[t].encoded);
          !s.ok()) {
        return s;
      }
      files.written.push_back(dir / name);
      files.bytes += mesh.textures[t].encoded.size();
      std::fprintf(mtl.get(),
                   "newmtl atlas%zu\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd %s\n", t,
                   name.c_str());
    }
    if (std::ferror(mtl.get())) {
      return absl::DataLossError(absl::StrCat("write failed: ", mtl_path.string()));
    }
  }

  File obj(std::fopen(obj_path.string().c_str(), "wb"));
  if (!obj) return absl::PermissionDeniedError(absl::StrCat("cannot write ", obj_path.string()));
  std::FILE* f = obj.get();
  for (const std::string& line : header) std::fprintf(f, "# %s\n", line.c_str());
  std::fprintf(f, "mtllib %s\n", mtl_path.filename().string().c_str());
  for (size_t v = 0; v < mesh.vertices.size(); ++v) {
    const Eigen::Vector3d& p = mesh.vertices[v];
    if (mesh.vertex_rgb.empty()) {
      std::fprintf(f, "v %.4f %.4f %.4f\n", p.x(), p.y(), p.z());
    } else {
      const auto& c = mesh.vertex_rgb[v];
      std::fprintf(f, "v %.4f %.4f %.4f %.4f %.4f %.4f\n", p.x(), p.y(), p.z(), c[0] / 255.0,
                   c[1] / 255.0, c[2] / 255.0);
    }
  }
  if (!mesh.textured()) {
    std::fprintf(f, "usemtl untextured\n");
    for (const auto& face : mesh.faces) {
      std::fprintf(f, "f %u %u %u\n", face[0] + 1, face[1] + 1, face[2] + 1);
    }
  } else {
    for (const auto& corners : mesh.corner_uv) {
      for (const Eigen::Vector2f& uv : corners) {
        std::fprintf(f, "vt %.6f %.6f\n", uv.x(), 1.0f - uv.y());
      }
    }
    int64_t current = -1;
    for (size_t i = 0; i < mesh.faces.size(); ++i) {
      const uint32_t t = mesh.TextureOf(i);
      if (t != current) {
        std::fprintf(f, "usemtl atlas%u\n", t);
        current = t;
      }
      const auto& face = mesh.faces[i];
      const size_t vt = 3 * i + 1;
      std::fprintf(f, "f %u/%zu %u/%zu %u/%zu\n", face[0] + 1, vt, face[1] + 1, vt + 1, face[2] + 1,
                   vt + 2);
    }
  }
  if (std::ferror(f)) return absl::DataLossError(absl::StrCat("write failed: ", obj_path.string()));
  obj.reset();
  files.written.insert(files.written.begin(), {obj_path, mtl_path});
  std::error_code ec;
  files.bytes +=
      std::filesystem::file_size(obj_path, ec) + std::filesystem::file_size(mtl_path, ec);
  return files;
}

}  // namespace citymesh::exporter

namespace citymesh::exporter {
namespace {

absl::Status ObjError(const std::filesystem::path& path, int line, std::string_view what) {
  return absl::InvalidArgumentError(
      absl::StrCat(path.string(), ":", line, ": ", std::string(what)));
}

// "12/34" or "12" (1-based, OBJ also allows negative = relative to the end).
bool ParseCorner(const std::string& token, size_t nv, size_t nvt, int64_t* v, int64_t* vt) {
  const size_t slash = token.find('/');
  try {
    *v = std::stoll(token.substr(0, slash));
    *vt = 0;
    if (slash != std::string::npos) {
      const std::string rest = token.substr(slash + 1);
      const size_t slash2 = rest.find('/');
      const std::string t = rest.substr(0, slash2);
      if (!t.empty()) *vt = std::stoll(t);
    }
  } catch (const std::exception&) {
    return false;
  }
  if (*v < 0) *v += static_cast<int64_t>(nv) + 1;
  if (*vt < 0) *vt += static_cast<int64_t>(nvt) + 1;
  return true;
}

}  // namespace

absl::StatusOr<ExportMesh> ReadObj(const std::filesystem::path& obj_path) {
  std::ifstream in(obj_path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", obj_path.string()));
  ExportMesh mesh;
  std::vector<Eigen::Vector2f> vt;
  std::map<std::string, int> material_index;  // name → texture index
  std::vector<std::string> material_file;     // per texture: image file
  std::map<std::string, std::string> map_kd;  // from the .mtl
  int current = 0;
  bool any_uv = false, any_plain = false;
  std::string line;
  int number = 0;
  std::vector<std::array<int64_t, 3>> face_vt;
  while (std::getline(in, line)) {
    ++number;
    std::istringstream s(line);
    std::string op;
    if (!(s >> op) || op[0] == '#') continue;
    if (op == "v") {
      double x, y, z;
      if (!(s >> x >> y >> z)) return ObjError(obj_path, number, "bad vertex");
      mesh.vertices.emplace_back(x, y, z);
      double r, g, b;
      if (s >> r >> g >> b) {
        mesh.vertex_rgb.push_back(
            {static_cast<uint8_t>(std::lround(std::clamp(r, 0.0, 1.0) * 255)),
             static_cast<uint8_t>(std::lround(std::clamp(g, 0.0, 1.0) * 255)),
             static_cast<uint8_t>(std::lround(std::clamp(b, 0.0, 1.0) * 255))});
      }
    } else if (op == "vt") {
      float u, v;
      if (!(s >> u >> v)) return ObjError(obj_path, number, "bad texture coordinate");
      vt.emplace_back(u, 1.0f - v);  // OBJ's v points up, glTF's down (obj.h)
    } else if (op == "mtllib") {
      std::string name;
      s >> name;
      const std::filesystem::path mtl = obj_path.parent_path() / name;
      std::ifstream m(mtl);
      if (!m) return ObjError(obj_path, number, absl::StrCat("cannot open ", mtl.string()));
      std::string mline, current_material;
      while (std::getline(m, mline)) {
        std::istringstream ms(mline);
        std::string mop;
        if (!(ms >> mop)) continue;
        if (mop == "newmtl") ms >> current_material;
        if (mop == "map_Kd") {
          std::string file;
          ms >> file;
          map_kd[current_material] = file;
        }
      }
    } else if (op == "usemtl") {
      std::string name;
      s >> name;
      auto it = map_kd.find(name);
      if (it == map_kd.end()) {
        current = -1;  // untextured material
        continue;
      }
      auto [m, inserted] = material_index.try_emplace(name, static_cast<int>(material_file.size()));
      if (inserted) material_file.push_back(it->second);
      current = m->second;
    } else if (op == "f") {
      std::vector<std::string> tokens;
      for (std::string t; s >> t;) tokens.push_back(t);
      if (tokens.size() != 3) return ObjError(obj_path, number, "only triangles are supported");
      std::array<uint32_t, 3> face;
      std::array<int64_t, 3> uv;
      for (int k = 0; k < 3; ++k) {
        int64_t v, t;
        if (!ParseCorner(tokens[k], mesh.vertices.size(), vt.size(), &v, &t) || v < 1 ||
            v > static_cast<int64_t>(mesh.vertices.size()) || t < 0 ||
            t > static_cast<int64_t>(vt.size())) {
          return ObjError(obj_path, number, absl::StrCat("bad corner '", tokens[k], "'"));
        }
        face[k] = static_cast<uint32_t>(v - 1);
        uv[k] = t;
      }
      const bool has_uv = uv[0] > 0 && uv[1] > 0 && uv[2] > 0;
      (has_uv ? any_uv : any_plain) = true;
      if (any_uv && any_plain) {
        return ObjError(obj_path, number, "faces with and without texture coordinates");
      }
      if (has_uv && current < 0) {
        return ObjError(obj_path, number, "textured face without a map_Kd material");
      }
      mesh.faces.push_back(face);
      face_vt.push_back(uv);
      mesh.face_texture.push_back(static_cast<uint32_t>(std::max(current, 0)));
    }
  }
  if (!mesh.vertex_rgb.empty() && mesh.vertex_rgb.size() != mesh.vertices.size()) {
    return absl::InvalidArgumentError(
        absl::StrCat(obj_path.string(), ": some vertices have colours and some do not"));
  }
  if (any_uv) {
    mesh.corner_uv.resize(mesh.faces.size());
    for (size_t f = 0; f < mesh.faces.size(); ++f) {
      for (int k = 0; k < 3; ++k) mesh.corner_uv[f][k] = vt[face_vt[f][k] - 1];
    }
    for (const std::string& file : material_file) {
      const std::filesystem::path image = obj_path.parent_path() / file;
      absl::StatusOr<std::vector<uint8_t>> bytes = ReadFileBytes(image.string());
      if (!bytes.ok()) return bytes.status();
      TextureImage texture;
      texture.encoded = std::move(*bytes);
      const std::string ext = image.extension().string();
      texture.mime_type = ext == ".png" || ext == ".PNG" ? "image/png" : "image/jpeg";
      mesh.textures.push_back(std::move(texture));
    }
  } else {
    mesh.face_texture.clear();
  }
  if (absl::Status s = mesh.Check(); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(obj_path.string(), ": ", s.message()));
  }
  return mesh;
}

}  // namespace citymesh::exporter
