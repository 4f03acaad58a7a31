#include "worker/export/obj.h"

#include <cstdio>
#include <memory>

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
