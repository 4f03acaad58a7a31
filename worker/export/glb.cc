#include "worker/export/glb.h"

#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>

#include "absl/strings/str_cat.h"
#include "draco/compression/decode.h"
#include "draco/compression/draco_compression_options.h"
#include "draco/core/decoder_buffer.h"
#include "draco/core/encoder_buffer.h"
#include "draco/io/gltf_encoder.h"
#include "draco/material/material.h"
#include "draco/mesh/mesh.h"
#include "draco/mesh/triangle_soup_mesh_builder.h"
#include "draco/texture/texture.h"

namespace citymesh::exporter {
namespace {

constexpr uint32_t kGlbMagic = 0x46546C67;  // "glTF"
constexpr uint32_t kChunkJson = 0x4E4F534A;
constexpr uint32_t kChunkBin = 0x004E4942;

uint32_t ReadU32(const uint8_t* p) {
  uint32_t v;
  std::memcpy(&v, p, 4);
  return v;
}
void AppendU32(std::vector<uint8_t>* out, uint32_t v) {
  const auto* p = reinterpret_cast<const uint8_t*>(&v);
  out->insert(out->end(), p, p + 4);
}

struct GlbChunks {
  std::string json;
  std::span<const uint8_t> bin;
};

absl::StatusOr<GlbChunks> SplitGlb(std::span<const uint8_t> glb) {
  if (glb.size() < 20 || ReadU32(glb.data()) != kGlbMagic) {
    return absl::InvalidArgumentError("glb: not a glTF binary (magic 'glTF' missing)");
  }
  if (ReadU32(glb.data() + 4) != 2) return absl::InvalidArgumentError("glb: version is not 2");
  const uint32_t length = ReadU32(glb.data() + 8);
  if (length > glb.size()) return absl::InvalidArgumentError("glb: header length > file size");
  GlbChunks chunks;
  size_t at = 12;
  bool have_json = false;
  while (at + 8 <= length) {
    const uint32_t chunk_length = ReadU32(glb.data() + at);
    const uint32_t type = ReadU32(glb.data() + at + 4);
    if (at + 8 + chunk_length > length) return absl::InvalidArgumentError("glb: chunk overruns");
    const uint8_t* data = glb.data() + at + 8;
    if (type == kChunkJson) {
      chunks.json.assign(reinterpret_cast<const char*>(data), chunk_length);
      have_json = true;
    } else if (type == kChunkBin) {
      chunks.bin = std::span<const uint8_t>(data, chunk_length);
    }
    at += 8 + chunk_length;
  }
  if (!have_json) return absl::InvalidArgumentError("glb: no JSON chunk");
  return chunks;
}

std::vector<uint8_t> JoinGlb(const std::string& json, std::span<const uint8_t> bin) {
  std::string padded = json;
  while (padded.size() % 4 != 0) padded.push_back(' ');
  const size_t bin_padded = (bin.size() + 3) / 4 * 4;
  std::vector<uint8_t> out;
  out.reserve(12 + 8 + padded.size() + (bin.empty() ? 0 : 8 + bin_padded));
  AppendU32(&out, kGlbMagic);
  AppendU32(&out, 2);
  AppendU32(&out, 0);  // total length, patched below
  AppendU32(&out, static_cast<uint32_t>(padded.size()));
  AppendU32(&out, kChunkJson);
  out.insert(out.end(), padded.begin(), padded.end());
  if (!bin.empty()) {
    AppendU32(&out, static_cast<uint32_t>(bin_padded));
    AppendU32(&out, kChunkBin);
    out.insert(out.end(), bin.begin(), bin.end());
    out.resize(out.size() + (bin_padded - bin.size()), 0);
  }
  const uint32_t total = static_cast<uint32_t>(out.size());
  std::memcpy(out.data() + 8, &total, 4);
  return out;
}

absl::Status FromDraco(const draco::Status& status, std::string_view what) {
  if (status.ok()) return absl::OkStatus();
  return absl::InternalError(absl::StrCat(std::string(what), ": ", status.error_msg_string()));
}

}  // namespace

absl::Status ExportMesh::Check() const {
  for (size_t i = 0; i < vertices.size(); ++i) {
    if (!vertices[i].allFinite()) {
      return absl::InvalidArgumentError(absl::StrCat("mesh.vertices[", i, "] is not finite"));
    }
  }
  for (size_t f = 0; f < faces.size(); ++f) {
    for (uint32_t v : faces[f]) {
      if (v >= vertices.size()) {
        return absl::InvalidArgumentError(
            absl::StrCat("mesh.faces[", f, "] refers to vertex ", v, " of ", vertices.size()));
      }
    }
  }
  if (!vertex_rgb.empty() && vertex_rgb.size() != vertices.size()) {
    return absl::InvalidArgumentError(absl::StrCat("mesh.vertex_rgb has ", vertex_rgb.size(),
                                                   " entries for ", vertices.size(), " vertices"));
  }
  if (!corner_uv.empty()) {
    if (corner_uv.size() != faces.size()) {
      return absl::InvalidArgumentError(absl::StrCat("mesh.corner_uv has ", corner_uv.size(),
                                                     " entries for ", faces.size(), " faces"));
    }
    if (textures.empty()) {
      return absl::InvalidArgumentError("mesh.textures is empty but mesh.corner_uv is set");
    }
    for (size_t t = 0; t < textures.size(); ++t) {
      if (textures[t].encoded.empty()) {
        return absl::InvalidArgumentError(absl::StrCat("mesh.textures[", t, "] has no bytes"));
      }
      if (textures[t].mime_type != "image/jpeg" && textures[t].mime_type != "image/png") {
        return absl::InvalidArgumentError(absl::StrCat("mesh.textures[", t, "].mime_type '",
                                                       textures[t].mime_type,
                                                       "' is not image/jpeg or image/png"));
      }
    }
  }
  if (!face_texture.empty()) {
    if (face_texture.size() != faces.size()) {
      return absl::InvalidArgumentError(absl::StrCat("mesh.face_texture has ", face_texture.size(),
                                                     " entries for ", faces.size(), " faces"));
    }
    for (size_t f = 0; f < face_texture.size(); ++f) {
      if (face_texture[f] >= textures.size()) {
        return absl::InvalidArgumentError(absl::StrCat("mesh.face_texture[", f,
                                                       "] = ", face_texture[f], " but there are ",
                                                       textures.size(), " textures"));
      }
    }
  }
  return absl::OkStatus();
}

ExportMesh FromTriangleMesh(const dense::TriangleMesh& mesh) {
  ExportMesh out;
  out.vertices = mesh.vertices;
  out.faces = mesh.faces;
  return out;
}

ExportMesh SubMesh(const ExportMesh& mesh, std::span<const uint32_t> face_ids) {
  ExportMesh out;
  std::vector<uint32_t> remap(mesh.vertices.size(), std::numeric_limits<uint32_t>::max());
  // Only the atlases the faces use, renumbered in their original order.
  std::vector<uint32_t> texture_remap(mesh.textures.size(), std::numeric_limits<uint32_t>::max());
  if (mesh.textured()) {
    std::vector<bool> used(mesh.textures.size(), false);
    for (uint32_t f : face_ids) used[mesh.TextureOf(f)] = true;
    for (size_t t = 0; t < mesh.textures.size(); ++t) {
      if (used[t]) {
        texture_remap[t] = static_cast<uint32_t>(out.textures.size());
        out.textures.push_back(mesh.textures[t]);
      }
    }
  }
  out.faces.reserve(face_ids.size());
  for (uint32_t f : face_ids) {
    std::array<uint32_t, 3> face;
    for (int k = 0; k < 3; ++k) {
      const uint32_t v = mesh.faces[f][k];
      if (remap[v] == std::numeric_limits<uint32_t>::max()) {
        remap[v] = static_cast<uint32_t>(out.vertices.size());
        out.vertices.push_back(mesh.vertices[v]);
        if (!mesh.vertex_rgb.empty()) out.vertex_rgb.push_back(mesh.vertex_rgb[v]);
      }
      face[k] = remap[v];
    }
    out.faces.push_back(face);
    if (mesh.textured()) {
      out.corner_uv.push_back(mesh.corner_uv[f]);
      out.face_texture.push_back(texture_remap[mesh.TextureOf(f)]);
    }
  }
  return out;
}

absl::StatusOr<Quantisation> ChoosePositionBits(double extent_m, double max_abs_m,
                                                double max_error_m) {
  const double float_error = std::sqrt(3.0) * max_abs_m * std::ldexp(1.0, -24);
  for (int bits = 1; bits <= 30; ++bits) {
    const double range = extent_m > 0 ? extent_m : 1.0;  // Draco uses 1 for a flat range
    const double delta = range / (std::ldexp(1.0, bits) - 1.0);
    const double bound = std::sqrt(3.0) * delta / 2 + float_error;
    if (bound <= max_error_m) return Quantisation{bits, bound};
  }
  return absl::InvalidArgumentError(absl::StrCat("max_position_error_m = ", max_error_m,
                                                 " cannot be met with 30 quantisation bits for an "
                                                 "extent of ",
                                                 extent_m, " m (|coordinate| up to ", max_abs_m,
                                                 " m)"));
}

absl::StatusOr<GlbStats> EncodeGlb(const ExportMesh& mesh, const GlbOptions& options,
                                   std::vector<uint8_t>* out) {
  if (absl::Status s = mesh.Check(); !s.ok()) return s;
  if (mesh.faces.empty()) return absl::InvalidArgumentError("mesh has no faces");
  const size_t num_faces = mesh.faces.size();
  const bool multi_texture = mesh.textured() && mesh.textures.size() > 1;

  draco::TriangleSoupMeshBuilder builder;
  builder.Start(static_cast<int>(num_faces));
  const int pos_att =
      builder.AddAttribute(draco::GeometryAttribute::POSITION, 3, draco::DT_FLOAT32);
  const int col_att =
      mesh.vertex_rgb.empty()
          ? -1
          : builder.AddAttribute(draco::GeometryAttribute::COLOR, 3, draco::DT_UINT8, true);
  const int tex_att = mesh.textured() ? builder.AddAttribute(draco::GeometryAttribute::TEX_COORD, 2,
                                                             draco::DT_FLOAT32)
                                      : -1;
  const int mat_att =
      multi_texture ? builder.AddAttribute(draco::GeometryAttribute::MATERIAL, 1, draco::DT_UINT32)
                    : -1;
  // Bounds of the glTF-frame positions, as Draco's quantiser computes them.
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  Eigen::Vector3d hi = -lo;
  for (const Eigen::Vector3d& v : mesh.vertices) {
    const Eigen::Vector3d g = LocalToGltf(v).cast<float>().cast<double>();
    lo = lo.cwiseMin(g);
    hi = hi.cwiseMax(g);
  }
  for (size_t f = 0; f < num_faces; ++f) {
    const draco::FaceIndex fi(static_cast<uint32_t>(f));
    std::array<std::array<float, 3>, 3> p;
    for (int k = 0; k < 3; ++k) {
      const Eigen::Vector3d g = LocalToGltf(mesh.vertices[mesh.faces[f][k]]);
      p[k] = {static_cast<float>(g.x()), static_cast<float>(g.y()), static_cast<float>(g.z())};
    }
    builder.SetAttributeValuesForFace(pos_att, fi, p[0].data(), p[1].data(), p[2].data());
    if (col_att >= 0) {
      builder.SetAttributeValuesForFace(col_att, fi, mesh.vertex_rgb[mesh.faces[f][0]].data(),
                                        mesh.vertex_rgb[mesh.faces[f][1]].data(),
                                        mesh.vertex_rgb[mesh.faces[f][2]].data());
    }
    if (tex_att >= 0) {
      // Draco keeps texture coordinates with v up (OBJ's convention) and GltfEncoder flips them
      // on output, so hand it 1 − v.
      std::array<std::array<float, 2>, 3> uv;
      for (int k = 0; k < 3; ++k)
        uv[k] = {mesh.corner_uv[f][k].x(), 1.0f - mesh.corner_uv[f][k].y()};
      builder.SetAttributeValuesForFace(tex_att, fi, uv[0].data(), uv[1].data(), uv[2].data());
    }
    if (mat_att >= 0) {
      const uint32_t m = mesh.TextureOf(f);
      builder.SetPerFaceAttributeValueForFace(mat_att, fi, &m);
    }
  }
  std::unique_ptr<draco::Mesh> dmesh = builder.Finalize();
  if (!dmesh) return absl::InternalError("Draco TriangleSoupMeshBuilder failed");

  // Materials: one per atlas (unlit, as photo textures carry their lighting), else one grey.
  draco::MaterialLibrary& materials = dmesh->GetMaterialLibrary();
  const size_t num_materials = mesh.textured() ? mesh.textures.size() : 1;
  GlbStats stats;
  for (size_t m = 0; m < num_materials; ++m) {
    draco::Material* material = materials.MutableMaterial(static_cast<int>(m));
    material->SetName(mesh.textured() ? absl::StrCat("atlas", m) : "untextured");
    material->SetMetallicFactor(0.0f);
    material->SetRoughnessFactor(1.0f);
    material->SetDoubleSided(true);
    if (mesh.textured()) {
      material->SetColorFactor(draco::Vector4f(1, 1, 1, 1));
      material->SetUnlit(true);
      auto texture = std::make_unique<draco::Texture>();
      texture->source_image().set_mime_type(mesh.textures[m].mime_type);
      texture->source_image().MutableEncodedData() = mesh.textures[m].encoded;
      material->SetTextureMap(std::move(texture), draco::TextureMap::COLOR,
                              draco::TextureMap::WrappingMode(draco::TextureMap::CLAMP_TO_EDGE), 0);
      stats.texture_bytes += mesh.textures[m].encoded.size();
    } else {
      material->SetColorFactor(draco::Vector4f(0.8f, 0.8f, 0.8f, 1.0f));
    }
  }

  const double extent = (hi - lo).maxCoeff();
  const double max_abs = std::max(lo.cwiseAbs().maxCoeff(), hi.cwiseAbs().maxCoeff());
  absl::StatusOr<Quantisation> q =
      ChoosePositionBits(extent, max_abs, options.max_position_error_m);
  if (!q.ok()) return q.status();
  stats.position = *q;
  draco::DracoCompressionOptions compression;
  compression.compression_level = options.compression_level;
  compression.quantization_position.SetQuantizationBits(q->bits);
  compression.quantization_bits_tex_coord = options.uv_quantization_bits;
  compression.quantization_bits_color = 8;
  dmesh->SetCompressionEnabled(true);
  dmesh->SetCompressionOptions(compression);

  stats.points = dmesh->num_points();
  stats.faces = dmesh->num_faces();
  // The same geometry in an uncompressed glb: float32 positions (and UVs), colours as 4-byte
  // aligned normalised uint8, uint32 indices.
  const uint64_t stride = 12 + (tex_att >= 0 ? 8 : 0) + (col_att >= 0 ? 4 : 0);
  stats.raw_geometry_bytes = stats.points * stride + stats.faces * 12;

  draco::GltfEncoder encoder;
  draco::EncoderBuffer buffer;
  if (absl::Status s = FromDraco(encoder.EncodeToBuffer(*dmesh, &buffer), "Draco GltfEncoder");
      !s.ok()) {
    return s;
  }
  const auto* data = reinterpret_cast<const uint8_t*>(buffer.data());
  absl::StatusOr<GlbChunks> chunks = SplitGlb(std::span<const uint8_t>(data, buffer.size()));
  if (!chunks.ok()) return chunks.status();
  nlohmann::json json = nlohmann::json::parse(chunks->json, nullptr, false);
  if (json.is_discarded()) return absl::InternalError("Draco GltfEncoder wrote invalid JSON");
  json["asset"]["generator"] = options.generator;
  if (!options.asset_extras.empty()) json["asset"]["extras"] = options.asset_extras;
  // KHR_draco_mesh_compression must be required: the geometry has no uncompressed fallback.
  for (const char* list : {"extensionsUsed", "extensionsRequired"}) {
    nlohmann::json& l = json[list];
    if (!l.is_array()) l = nlohmann::json::array();
    bool present = false;
    for (const auto& e : l) present |= e == "KHR_draco_mesh_compression";
    if (!present) l.push_back("KHR_draco_mesh_compression");
  }
  *out = JoinGlb(json.dump(), chunks->bin);
  stats.glb_bytes = out->size();
  return stats;
}

absl::StatusOr<DecodedGlb> DecodeGlb(std::span<const uint8_t> glb) {
  absl::StatusOr<GlbChunks> chunks = SplitGlb(glb);
  if (!chunks.ok()) return chunks.status();
  DecodedGlb out;
  out.json = nlohmann::json::parse(chunks->json, nullptr, false);
  if (out.json.is_discarded()) return absl::InvalidArgumentError("glb: JSON chunk does not parse");
  const nlohmann::json& j = out.json;
  auto view_bytes = [&](int index) -> absl::StatusOr<std::span<const uint8_t>> {
    if (!j.contains("bufferViews") || index < 0 ||
        index >= static_cast<int>(j["bufferViews"].size())) {
      return absl::InvalidArgumentError(absl::StrCat("glb: bufferView ", index, " missing"));
    }
    const nlohmann::json& bv = j["bufferViews"][index];
    const size_t offset = bv.value("byteOffset", 0);
    const size_t length = bv.value("byteLength", 0);
    if (offset + length > chunks->bin.size()) {
      return absl::InvalidArgumentError(absl::StrCat("glb: bufferView ", index, " overruns BIN"));
    }
    return chunks->bin.subspan(offset, length);
  };
  if (!j.contains("meshes")) return absl::InvalidArgumentError("glb: no meshes");
  int primitive_index = 0;
  for (const auto& m : j["meshes"]) {
    for (const auto& prim : m["primitives"]) {
      if (!prim.contains("extensions") ||
          !prim["extensions"].contains("KHR_draco_mesh_compression")) {
        return absl::InvalidArgumentError("glb: primitive without KHR_draco_mesh_compression");
      }
      const nlohmann::json& ext = prim["extensions"]["KHR_draco_mesh_compression"];
      absl::StatusOr<std::span<const uint8_t>> bytes = view_bytes(ext.value("bufferView", -1));
      if (!bytes.ok()) return bytes.status();
      draco::DecoderBuffer db;
      db.Init(reinterpret_cast<const char*>(bytes->data()), bytes->size());
      draco::Decoder decoder;
      auto decoded = decoder.DecodeMeshFromBuffer(&db);
      if (!decoded.ok()) {
        return absl::InvalidArgumentError(
            absl::StrCat("glb: Draco decode: ", decoded.status().error_msg_string()));
      }
      std::unique_ptr<draco::Mesh> dm = std::move(decoded).value();
      const nlohmann::json& atts = ext["attributes"];
      auto attribute = [&](const char* name) -> const draco::PointAttribute* {
        if (!atts.contains(name)) return nullptr;
        return dm->GetAttributeByUniqueId(atts[name].get<uint32_t>());
      };
      const draco::PointAttribute* pos = attribute("POSITION");
      if (pos == nullptr) return absl::InvalidArgumentError("glb: Draco primitive lacks POSITION");
      const draco::PointAttribute* tex = attribute("TEXCOORD_0");
      const draco::PointAttribute* col = attribute("COLOR_0");
      const uint32_t base = static_cast<uint32_t>(out.positions.size());
      for (uint32_t p = 0; p < dm->num_points(); ++p) {
        const draco::PointIndex pi(p);
        std::array<float, 3> xyz;
        pos->ConvertValue<float>(pos->mapped_index(pi), 3, xyz.data());
        out.positions.emplace_back(xyz[0], xyz[1], xyz[2]);
        if (tex != nullptr) {
          std::array<float, 2> uv;
          tex->ConvertValue<float>(tex->mapped_index(pi), 2, uv.data());
          out.uv.emplace_back(uv[0], uv[1]);
        }
        if (col != nullptr) {
          std::array<uint8_t, 3> rgb;
          col->ConvertValue<uint8_t>(col->mapped_index(pi), 3, rgb.data());
          out.colors.push_back(rgb);
        }
      }
      for (uint32_t f = 0; f < dm->num_faces(); ++f) {
        const draco::Mesh::Face& face = dm->face(draco::FaceIndex(f));
        out.faces.push_back(
            {base + face[0].value(), base + face[1].value(), base + face[2].value()});
        out.face_primitive.push_back(primitive_index);
      }
      out.primitive_material.push_back(prim.value("material", -1));
      ++primitive_index;
    }
  }
  if (j.contains("images")) {
    for (const auto& image : j["images"]) {
      absl::StatusOr<std::span<const uint8_t>> bytes = view_bytes(image.value("bufferView", -1));
      if (!bytes.ok()) return bytes.status();
      out.images.emplace_back(bytes->begin(), bytes->end());
    }
  }
  return out;
}

absl::StatusOr<std::vector<uint8_t>> ReadFileBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(in)),
                             std::istreambuf_iterator<char>());
  return bytes;
}

absl::Status WriteFileBytes(const std::string& path, std::span<const uint8_t> bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return absl::PermissionDeniedError(absl::StrCat("cannot write ", path));
  out.write(reinterpret_cast<const char*>(bytes.data()),
            static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) return absl::DataLossError(absl::StrCat("write failed: ", path));
  return absl::OkStatus();
}

}  // namespace citymesh::exporter
