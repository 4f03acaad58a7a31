#include "worker/export/glb.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <set>

#include "worker/export/test_meshes.h"

namespace citymesh::exporter {
namespace {

using testing::Canonical;
using testing::PointIndex;

TEST(ChoosePositionBits, MeetsTheBoundWithTheFewestBits) {
  for (double extent : {1.0, 150.0, 2000.0, 5000.0}) {
    absl::StatusOr<Quantisation> q = ChoosePositionBits(extent, extent, 0.001);
    ASSERT_TRUE(q.ok()) << q.status();
    EXPECT_LE(q->error_bound_m, 0.001);
    absl::StatusOr<Quantisation> fewer =
        ChoosePositionBits(extent, extent, q->error_bound_m * 2.01);
    ASSERT_TRUE(fewer.ok());
    EXPECT_LT(fewer->bits, q->bits) << extent;
  }
  // 200 m: Δ = 200 / (2^18 − 1) = 0.76 mm, √3Δ/2 = 0.66 mm.
  EXPECT_EQ(ChoosePositionBits(200, 200, 0.001)->bits, 18);
  // float32 alone rounds 20 km coordinates by ~2 mm.
  EXPECT_FALSE(ChoosePositionBits(20000, 20000, 0.001).ok());
}

// Decodes `glb` and checks every face and corner against `mesh` (after the axis conversion).
void ExpectRoundTrip(const ExportMesh& mesh, const std::vector<uint8_t>& glb, double tol_m,
                     double* max_error_m) {
  absl::StatusOr<DecodedGlb> decoded = DecodeGlb(glb);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  const nlohmann::json& j = decoded->json;
  EXPECT_EQ(j["asset"]["version"], "2.0");
  auto contains = [](const nlohmann::json& list, const char* name) {
    if (!list.is_array()) return false;
    for (const auto& e : list) {
      if (e == name) return true;
    }
    return false;
  };
  EXPECT_TRUE(contains(j["extensionsUsed"], "KHR_draco_mesh_compression"));
  EXPECT_TRUE(contains(j["extensionsRequired"], "KHR_draco_mesh_compression"));
  ASSERT_EQ(decoded->faces.size(), mesh.faces.size());

  std::vector<Eigen::Vector3d> gltf_vertices;
  for (const auto& v : mesh.vertices) gltf_vertices.push_back(LocalToGltf(v));
  PointIndex index(gltf_vertices, 0.25);
  std::vector<int64_t> to_input(decoded->positions.size(), -1);
  double worst = 0;
  for (size_t p = 0; p < decoded->positions.size(); ++p) {
    const auto [n, d] = index.Nearest(decoded->positions[p].cast<double>());
    ASSERT_GE(n, 0) << "decoded point " << p << " has no input vertex nearby";
    to_input[p] = n;
    worst = std::max(worst, d);
  }
  EXPECT_LT(worst, tol_m);
  *max_error_m = worst;

  // Same faces with the same orientation, and the same corner attributes.
  std::map<std::array<uint32_t, 3>, size_t> input_faces;
  for (size_t f = 0; f < mesh.faces.size(); ++f) input_faces[Canonical(mesh.faces[f])] = f;
  double worst_uv = 0;
  int colour_mismatches = 0;
  for (size_t f = 0; f < decoded->faces.size(); ++f) {
    std::array<uint32_t, 3> in;
    for (int k = 0; k < 3; ++k) in[k] = static_cast<uint32_t>(to_input[decoded->faces[f][k]]);
    auto it = input_faces.find(Canonical(in));
    ASSERT_NE(it, input_faces.end()) << "decoded face " << f << " is not an input face";
    const size_t src = it->second;
    for (int k = 0; k < 3; ++k) {
      const uint32_t point = decoded->faces[f][k];
      int src_corner = 0;
      while (mesh.faces[src][src_corner] != in[k]) ++src_corner;
      if (mesh.textured()) {
        ASSERT_EQ(decoded->uv.size(), decoded->positions.size());
        worst_uv = std::max<double>(worst_uv,
                                    (decoded->uv[point] - mesh.corner_uv[src][src_corner]).norm());
      }
      if (!mesh.vertex_rgb.empty()) {
        ASSERT_EQ(decoded->colors.size(), decoded->positions.size());
        colour_mismatches += decoded->colors[point] != mesh.vertex_rgb[in[k]];
      }
    }
    if (mesh.textured()) {
      const int material = decoded->primitive_material[decoded->face_primitive[f]];
      ASSERT_GE(material, 0);
      // Each material's texture is the atlas of the face.
      const auto& mat = j["materials"][material];
      const int texture = mat["pbrMetallicRoughness"]["baseColorTexture"]["index"];
      const int image = j["textures"][texture]["source"];
      // GltfEncoder pads each image's bufferView to 4 bytes (zeros after the JPEG's EOI).
      const std::vector<uint8_t>& want = mesh.textures[mesh.TextureOf(src)].encoded;
      const std::vector<uint8_t>& got = decoded->images[image];
      if (got.size() < want.size() || got.size() > want.size() + 3 ||
          !std::equal(want.begin(), want.end(), got.begin())) {
        ADD_FAILURE() << "face " << src << " atlas " << mesh.TextureOf(src) << " material "
                      << material << " image " << image << " size "
                      << decoded->images[image].size();
        return;
      }
    }
  }
  EXPECT_LT(worst_uv, 2.0 / 16384);
  EXPECT_EQ(colour_mismatches, 0);
}

TEST(EncodeGlb, UntexturedRoundTripWithinOneMillimetre) {
  ExportMesh mesh = testing::Terrain(120, 90, 1.7, -97.3, -61.9, /*rgb=*/true);
  GlbOptions options;
  options.asset_extras = {{"citymesh", {{"crs", "EPSG:2326"}}}};
  std::vector<uint8_t> glb;
  absl::StatusOr<GlbStats> stats = EncodeGlb(mesh, options, &glb);
  ASSERT_TRUE(stats.ok()) << stats.status();
  double err = 0;
  ExpectRoundTrip(mesh, glb, 0.001, &err);
  EXPECT_LE(err, stats->position.error_bound_m);
  const double ratio = static_cast<double>(stats->glb_bytes) / stats->raw_geometry_bytes;
  std::printf(
      "untextured: %zu faces, bits %d, bound %.3f mm, measured %.3f mm, glb %llu B, raw %llu "
      "B, ratio %.3f\n",
      mesh.faces.size(), stats->position.bits, stats->position.error_bound_m * 1e3, err * 1e3,
      static_cast<unsigned long long>(stats->glb_bytes),
      static_cast<unsigned long long>(stats->raw_geometry_bytes), ratio);
  EXPECT_LT(ratio, 0.2);
  absl::StatusOr<DecodedGlb> decoded = DecodeGlb(glb);
  EXPECT_EQ(decoded->json["asset"]["extras"]["citymesh"]["crs"], "EPSG:2326");
}

TEST(EncodeGlb, LargeExtentStaysBelowOneMillimetre) {
  // 2.2 km across: needs 22 bits.
  ExportMesh mesh = testing::Terrain(60, 40, 37.0, -1100, -700);
  std::vector<uint8_t> glb;
  absl::StatusOr<GlbStats> stats = EncodeGlb(mesh, GlbOptions{}, &glb);
  ASSERT_TRUE(stats.ok()) << stats.status();
  double err = 0;
  ExpectRoundTrip(mesh, glb, 0.001, &err);
  std::printf("2.2 km: bits %d, bound %.3f mm, measured %.3f mm\n", stats->position.bits,
              stats->position.error_bound_m * 1e3, err * 1e3);
}

TEST(EncodeGlb, TexturedWithTwoAtlases) {
  ExportMesh mesh = testing::Terrain(40, 30, 2.0, 10, 20);
  testing::AddTexture(mesh, 40, 2);
  std::vector<uint8_t> glb;
  absl::StatusOr<GlbStats> stats = EncodeGlb(mesh, GlbOptions{}, &glb);
  ASSERT_TRUE(stats.ok()) << stats.status();
  double err = 0;
  ExpectRoundTrip(mesh, glb, 0.001, &err);
  absl::StatusOr<DecodedGlb> decoded = DecodeGlb(glb);
  ASSERT_TRUE(decoded.ok());
  EXPECT_EQ(decoded->images.size(), 2u);
  EXPECT_GE(decoded->primitive_material.size(), 2u);
  const double ratio =
      static_cast<double>(stats->glb_bytes - stats->texture_bytes) / stats->raw_geometry_bytes;
  std::printf("textured: points %llu, glb %llu B (textures %llu B), geometry ratio %.3f\n",
              static_cast<unsigned long long>(stats->points),
              static_cast<unsigned long long>(stats->glb_bytes),
              static_cast<unsigned long long>(stats->texture_bytes), ratio);
  EXPECT_LT(ratio, 0.2);
}

TEST(SubMesh, KeepsOnlyTheAtlasesItUses) {
  ExportMesh mesh = testing::Terrain(10, 10, 1.0, 0, 0);
  testing::AddTexture(mesh, 10, 3);  // atlas = quad column % 3
  std::vector<uint32_t> faces;
  for (uint32_t f = 0; f < mesh.faces.size(); ++f) {
    if (mesh.TextureOf(f) == 2) faces.push_back(f);
  }
  const ExportMesh sub = SubMesh(mesh, faces);
  ASSERT_TRUE(sub.Check().ok()) << sub.Check();
  ASSERT_EQ(sub.textures.size(), 1u);
  EXPECT_EQ(sub.textures[0].encoded, mesh.textures[2].encoded);
  EXPECT_EQ(sub.faces.size(), faces.size());
  for (uint32_t t : sub.face_texture) EXPECT_EQ(t, 0u);
  for (size_t i = 0; i < faces.size(); ++i) {
    for (int k = 0; k < 3; ++k) {
      EXPECT_EQ(sub.vertices[sub.faces[i][k]], mesh.vertices[mesh.faces[faces[i]][k]]);
      EXPECT_EQ(sub.corner_uv[i][k], mesh.corner_uv[faces[i]][k]);
    }
  }
}

TEST(EncodeGlb, RejectsBadMeshNamingTheField) {
  ExportMesh mesh = testing::Terrain(4, 4, 1, 0, 0);
  mesh.faces[3][1] = 99;
  std::vector<uint8_t> glb;
  absl::StatusOr<GlbStats> stats = EncodeGlb(mesh, GlbOptions{}, &glb);
  ASSERT_FALSE(stats.ok());
  EXPECT_NE(stats.status().message().find("mesh.faces[3]"), std::string::npos);
  ExportMesh textured = testing::Terrain(4, 4, 1, 0, 0);
  textured.corner_uv.resize(2);
  EXPECT_NE(EncodeGlb(textured, GlbOptions{}, &glb).status().message().find("mesh.corner_uv"),
            std::string::npos);
  EXPECT_FALSE(DecodeGlb(std::vector<uint8_t>{1, 2, 3}).ok());
}

// The Khronos validator (npm gltf-validator) on an untextured and a textured glb: 0 errors,
// 0 warnings. Skipped unless node and the package are installed: set CITYMESH_NODE_MODULES to
// the node_modules folder holding gltf-validator (default: <source>/tools/node_modules, where
// deploy/install-deps.sh puts tools/package.json's pins).
TEST(EncodeGlb, KhronosValidatorReportsNoErrorsOrWarnings) {
  std::string modules;
  if (const char* m = std::getenv("CITYMESH_NODE_MODULES")) modules = m;
  const char* src = std::getenv("CITYMESH_SOURCE_DIR");
  if (modules.empty() && src != nullptr) modules = std::string(src) + "/tools/node_modules";
  if (modules.empty() || !std::filesystem::exists(modules + "/gltf-validator") ||
      std::system("node --version > /dev/null 2>&1") != 0 || src == nullptr) {
    GTEST_SKIP() << "node or npm gltf-validator not installed (CITYMESH_NODE_MODULES)";
  }
  const auto dir = std::filesystem::temp_directory_path() /
                   ("citymesh_export_validator_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  ExportMesh plain = testing::Terrain(30, 20, 2.0, 0, 0, true);
  ExportMesh textured = testing::Terrain(30, 20, 2.0, 0, 0);
  testing::AddTexture(textured, 30, 2);
  std::string files;
  for (auto [name, mesh] : {std::pair{"plain.glb", &plain}, std::pair{"textured.glb", &textured}}) {
    std::vector<uint8_t> glb;
    ASSERT_TRUE(EncodeGlb(*mesh, GlbOptions{}, &glb).ok());
    ASSERT_TRUE(WriteFileBytes((dir / name).string(), glb).ok());
    files += " " + (dir / name).string();
  }
  const std::string cmd =
      "node " + std::string(src) + "/worker/export/validate_gltf.js " + modules + files;
  const int rc = std::system(cmd.c_str());
  std::filesystem::remove_all(dir);
  EXPECT_EQ(rc, 0) << cmd;
}

}  // namespace
}  // namespace citymesh::exporter
