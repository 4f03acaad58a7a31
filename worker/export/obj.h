// Wavefront OBJ + MTL for desktop tools, in the local frame (z up, metres), the georeference in
// comments. Textures are written beside them as <stem>_atlas<i>.jpg/png. OBJ's texture v axis
// points up, so v_obj = 1 − v_gltf.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "worker/export/glb.h"

namespace citymesh::exporter {

struct ObjFiles {
  std::vector<std::filesystem::path> written;  // obj, mtl, textures
  uint64_t bytes = 0;
};

// Writes `obj_path` and the .mtl with the same stem; `header` lines become leading comments.
absl::StatusOr<ObjFiles> WriteObj(const ExportMesh& mesh, const std::filesystem::path& obj_path,
                                  const std::vector<std::string>& header);

// Reads what WriteObj writes (the texture stage's texture/mesh.obj): `v` (optionally with RGB),
// `vt`, triangles `f v/vt ...` or `f v ...`, `usemtl atlas<i>` and the .mtl's `map_Kd` images
// (JPEG or PNG, beside the .obj). Other statements are ignored; polygons with more than three
// corners, a face with and without UVs in one file, or an index out of range are
// InvalidArgument naming the file and line.
absl::StatusOr<ExportMesh> ReadObj(const std::filesystem::path& obj_path);

}  // namespace citymesh::exporter
