#include "worker/export/export.h"

#include <chrono>
#include <exception>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "worker/dense/cloud/cloud.h"
#include "worker/export/georef.h"
#include "worker/export/obj.h"
#include "worker/export/tiles.h"

namespace citymesh::exporter {
namespace {

absl::Status Field(std::string_view field, std::string_view rule) {
  return absl::InvalidArgumentError(
      absl::StrCat("ExportOptions.", std::string(field), " ", std::string(rule)));
}

uint64_t SizeOf(const std::filesystem::path& p) {
  std::error_code ec;
  const auto s = std::filesystem::file_size(p, ec);
  return ec ? 0 : s;
}

absl::StatusOr<ExportSummary> Run(const ExportOptions& options, const ExportInputs& inputs,
                                  Progress& progress) {
  const auto start = std::chrono::steady_clock::now();
  if (absl::Status s = options.Check(); !s.ok()) return s;
  if (inputs.output_dir.empty())
    return absl::InvalidArgumentError("ExportInputs.output_dir is empty");
  absl::StatusOr<Origin> origin = ReadOriginJson(inputs.origin_json);
  if (!origin.ok()) return origin.status();

  progress.Report(0.0, "reading meshes");
  ExportMesh full;
  if (inputs.textured) {
    full = *inputs.textured;
  } else {
    absl::StatusOr<dense::TriangleMesh> m = dense::ReadMeshPly(inputs.mesh);
    if (!m.ok()) return m.status();
    full = FromTriangleMesh(*m);
  }
  if (!inputs.vertex_rgb.empty()) {
    if (inputs.vertex_rgb.size() != full.vertices.size()) {
      return absl::InvalidArgumentError(
          absl::StrCat("ExportInputs.vertex_rgb has ", inputs.vertex_rgb.size(),
                       " colours for the ", full.vertices.size(), " vertices of ",
                       inputs.textured ? std::string("the textured mesh") : inputs.mesh.string()));
    }
    full.vertex_rgb = inputs.vertex_rgb;
  }
  if (absl::Status s = full.Check(); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(
        inputs.textured ? std::string("textured mesh") : inputs.mesh.string(), ": ", s.message()));
  }
  if (full.faces.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(inputs.mesh.string(), ": mesh has no faces"));
  }
  std::vector<ExportMesh> lods;
  for (size_t i = 0; i < inputs.textured_lods.size(); ++i) {
    if (absl::Status s = inputs.textured_lods[i].Check(); !s.ok()) {
      return absl::InvalidArgumentError(absl::StrCat("textured_lods[", i, "]: ", s.message()));
    }
    if (inputs.textured_lods[i].faces.empty()) {
      return absl::InvalidArgumentError(absl::StrCat("textured_lods[", i, "] has no faces"));
    }
    lods.push_back(inputs.textured_lods[i]);
  }
  for (const auto& path :
       inputs.textured_lods.empty() ? inputs.lods : std::vector<std::filesystem::path>{}) {
    absl::StatusOr<dense::TriangleMesh> m = dense::ReadMeshPly(path);
    if (!m.ok()) return m.status();
    if (m->faces.empty()) {
      return absl::InvalidArgumentError(absl::StrCat(path.string(), ": LOD mesh has no faces"));
    }
    lods.push_back(FromTriangleMesh(*m));
    if (absl::Status s = lods.back().Check(); !s.ok()) {
      return absl::InvalidArgumentError(absl::StrCat(path.string(), ": ", s.message()));
    }
  }

  ExportSummary summary;
  summary.crs = origin->crs;
  summary.origin_m = origin->origin_m;
  summary.vertices = full.vertices.size();
  summary.faces = full.faces.size();
  summary.textured = full.textured();
  summary.colored = !full.vertex_rgb.empty();
  summary.georeferenced = origin->georeferenced();

  std::error_code ec;
  std::filesystem::create_directories(inputs.output_dir, ec);
  if (ec) {
    return absl::PermissionDeniedError(
        absl::StrCat("cannot create ", inputs.output_dir.string(), ": ", ec.message()));
  }
  const nlohmann::json extras = {
      {"citymesh",
       {{"crs", origin->crs},
        {"origin", {origin->origin_m.x(), origin->origin_m.y(), origin->origin_m.z()}},
        {"frame", "local: block CRS = local + origin, metres"},
        {"axes",
         "glTF y-up: glTF (x, y, z) = local (x, z, -y); local is z-up (x east/easting, "
         "y north/northing)"}}}};

  // model.glb
  progress.Report(0.05, "encoding model.glb");
  GlbOptions glb_options;
  glb_options.max_position_error_m = options.max_position_error_m;
  glb_options.compression_level = options.draco_compression_level;
  glb_options.uv_quantization_bits = options.uv_quantization_bits;
  glb_options.asset_extras = extras;
  std::vector<uint8_t> glb;
  absl::StatusOr<GlbStats> stats = EncodeGlb(full, glb_options, &glb);
  if (!stats.ok()) return stats.status();
  const std::filesystem::path glb_path = inputs.output_dir / "model.glb";
  if (absl::Status s = WriteFileBytes(glb_path.string(), glb); !s.ok()) return s;
  summary.glb_bytes = stats->glb_bytes;
  summary.glb_texture_bytes = stats->texture_bytes;
  summary.raw_geometry_bytes = stats->raw_geometry_bytes;
  summary.compression_ratio =
      static_cast<double>(stats->glb_bytes - stats->texture_bytes) / stats->raw_geometry_bytes;
  summary.compression_ratio_with_textures =
      static_cast<double>(stats->glb_bytes) /
      static_cast<double>(stats->raw_geometry_bytes + stats->texture_bytes);
  summary.position_bits = stats->position.bits;
  summary.position_error_bound_m = stats->position.error_bound_m;
  summary.files.push_back({"model.glb", stats->glb_bytes});

  // tiles/
  if (options.write_tiles) {
    progress.Report(0.25, "writing 3D Tiles");
    Eigen::AlignedBox3d box;
    for (const auto& v : full.vertices) box.extend(v);
    std::optional<Eigen::Matrix4d> transform;
    if (origin->georeferenced()) {
      absl::StatusOr<EcefPlacement> placement = ComputeEcefPlacement(*origin, box);
      if (!placement.ok()) {
        return absl::InvalidArgumentError(
            absl::StrCat(inputs.origin_json.string(), ": ", placement.status().message()));
      }
      transform = placement->ecef_from_local;
      summary.root_transform = placement->ColumnMajor();
      summary.transform_max_error_m = placement->max_error_m;
      summary.center_lon_lat_h = placement->center_lon_lat_h;
    } else {
      const Eigen::Matrix4d identity = Eigen::Matrix4d::Identity();
      for (int i = 0; i < 16; ++i) summary.root_transform[i] = identity(i % 4, i / 4);
    }
    std::vector<const ExportMesh*> lod_ptrs = {&full};
    for (const auto& l : lods) lod_ptrs.push_back(&l);
    std::vector<ExportMesh> warped;
    if (transform && options.tiles_exact_georeference) {
      progress.Report(0.25, "bending tile content onto PROJ's ECEF");
      absl::StatusOr<CrsToEcef> proj = CrsToEcef::Create(origin->crs);
      if (!proj.ok()) return proj.status();
      const Eigen::Matrix3d a_inv = transform->topLeftCorner<3, 3>().inverse();
      const Eigen::Vector3d t = transform->topRightCorner<3, 1>();
      warped.reserve(lod_ptrs.size());
      for (const ExportMesh* m : lod_ptrs) {
        ExportMesh w = *m;
        for (Eigen::Vector3d& v : w.vertices) {
          absl::StatusOr<Eigen::Vector3d> ecef = proj->Transform(origin->origin_m + v);
          if (!ecef.ok()) return ecef.status();
          const Eigen::Vector3d bent = a_inv * (*ecef - t);
          summary.tile_warp_max_m = std::max(summary.tile_warp_max_m, (bent - v).norm());
          v = bent;
        }
        warped.push_back(std::move(w));
      }
      for (size_t i = 0; i < warped.size(); ++i) lod_ptrs[i] = &warped[i];
    }
    TilesetOptions tiles_options;
    tiles_options.max_depth = options.max_tile_depth;
    tiles_options.max_leaf_faces = options.max_leaf_faces;
    tiles_options.glb = glb_options;
    SubProgress sub(progress, 0.25, 0.85);
    absl::StatusOr<TilesetSummary> tiles =
        WriteTileset(lod_ptrs, transform, extras, inputs.output_dir / "tiles", tiles_options, sub);
    if (!tiles.ok()) return tiles.status();
    summary.tiles = tiles->tiles;
    summary.content_tiles = tiles->content_tiles;
    summary.tile_depth = tiles->depth;
    summary.tiles_bytes = tiles->bytes;
    summary.lod_geometric_error_m = tiles->lod_error_m;
    summary.files.push_back(
        {"tiles/tileset.json", SizeOf(inputs.output_dir / "tiles" / "tileset.json")});
  }

  // model.obj
  if (options.write_obj) {
    progress.Report(0.85, "writing model.obj");
    std::vector<std::string> header = {
        "citymesh export: local frame, metres, z up", absl::StrCat("crs ", origin->crs),
        absl::StrCat("origin ", absl::StrFormat("%.4f %.4f %.4f", origin->origin_m.x(),
                                                origin->origin_m.y(), origin->origin_m.z())),
        "block CRS coordinates = local + origin"};
    absl::StatusOr<ObjFiles> obj = WriteObj(full, inputs.output_dir / "model.obj", header);
    if (!obj.ok()) return obj.status();
    for (const auto& p : obj->written) {
      summary.files.push_back(
          {std::filesystem::relative(p, inputs.output_dir).generic_string(), SizeOf(p)});
    }
  }
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  progress.Report(1.0, "export done");
  return summary;
}

}  // namespace

absl::Status ExportOptions::Check() const {
  if (!(max_position_error_m > 0 && max_position_error_m <= 1)) {
    return Field("max_position_error_m", "must be in (0, 1] metres");
  }
  if (draco_compression_level < 0 || draco_compression_level > 10) {
    return Field("draco_compression_level", "must be in 0..10");
  }
  if (uv_quantization_bits < 8 || uv_quantization_bits > 30) {
    return Field("uv_quantization_bits", "must be in 8..30");
  }
  if (max_tile_depth < 0 || max_tile_depth > 10) return Field("max_tile_depth", "must be in 0..10");
  if (max_leaf_faces < 1) return Field("max_leaf_faces", "must be at least 1");
  return absl::OkStatus();
}

nlohmann::json ExportSummary::ToJson() const {
  nlohmann::json files_json = nlohmann::json::array();
  for (const File& f : files) files_json.push_back({{"path", f.path}, {"bytes", f.bytes}});
  nlohmann::json j = {{"crs", crs},
                      {"origin", {origin_m.x(), origin_m.y(), origin_m.z()}},
                      {"vertices", vertices},
                      {"faces", faces},
                      {"textured", textured},
                      {"colored", colored},
                      {"files", files_json},
                      {"glb",
                       {{"bytes", glb_bytes},
                        {"texture_bytes", glb_texture_bytes},
                        {"raw_geometry_bytes", raw_geometry_bytes},
                        {"compression_ratio", compression_ratio},
                        {"compression_ratio_with_textures", compression_ratio_with_textures},
                        {"position_quantization_bits", position_bits},
                        {"max_position_error_m", position_error_bound_m}}},
                      {"seconds", seconds}};
  if (tiles > 0) {
    j["tiles"] = {{"count", tiles},
                  {"content_tiles", content_tiles},
                  {"depth", tile_depth},
                  {"bytes", tiles_bytes},
                  {"lod_geometric_error_m", lod_geometric_error_m},
                  {"georeferenced", georeferenced},
                  {"root_transform",
                   georeferenced ? nlohmann::json(root_transform) : nlohmann::json(nullptr)}};
    if (georeferenced) {
      j["tiles"]["transform_max_error_m"] = transform_max_error_m;
      j["tiles"]["tile_warp_max_m"] = tile_warp_max_m;
      j["tiles"]["center_lon_lat_h"] = {center_lon_lat_h.x(), center_lon_lat_h.y(),
                                        center_lon_lat_h.z()};
    } else {
      j["tiles"]["note"] =
          "crs is LOCAL: no root transform (identity), the tileset is not placed "
          "on the globe";
    }
  }
  return j;
}

absl::Status ReadTexturedMeshes(const std::filesystem::path& texture_dir, ExportInputs* inputs) {
  if (!std::filesystem::exists(texture_dir / "mesh.obj")) return absl::OkStatus();
  absl::StatusOr<ExportMesh> full = ReadObj(texture_dir / "mesh.obj");
  if (!full.ok()) return full.status();
  if (!full->textured()) {
    return absl::InvalidArgumentError(
        absl::StrCat((texture_dir / "mesh.obj").string(), ": has no texture coordinates"));
  }
  std::vector<ExportMesh> lods;
  for (size_t lod = 1; lod <= inputs->lods.size(); ++lod) {
    const std::filesystem::path path = texture_dir / absl::StrCat("mesh_lod", lod, ".obj");
    if (!std::filesystem::exists(path)) break;
    absl::StatusOr<ExportMesh> m = ReadObj(path);
    if (!m.ok()) return m.status();
    lods.push_back(std::move(*m));
  }
  inputs->textured = std::move(*full);
  inputs->textured_lods.clear();
  if (lods.size() == inputs->lods.size()) inputs->textured_lods = std::move(lods);
  return absl::OkStatus();
}

absl::StatusOr<ExportSummary> RunExport(const ExportOptions& options, const ExportInputs& inputs,
                                        Progress& progress) {
  try {
    return Run(options, inputs, progress);
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("export: ", e.what()));
  } catch (...) {
    return absl::InternalError("export: unknown exception");
  }
}

}  // namespace citymesh::exporter
