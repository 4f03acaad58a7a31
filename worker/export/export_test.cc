#include "worker/export/export.h"

#include <gtest/gtest.h>
#include <proj.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>

#include "worker/dense/cloud/cloud.h"
#include "worker/export/georef.h"
#include "worker/export/obj.h"
#include "worker/export/test_meshes.h"

namespace citymesh::exporter {
namespace {

namespace fs = std::filesystem;

dense::TriangleMesh ToPly(const ExportMesh& m) {
  dense::TriangleMesh t;
  t.vertices = m.vertices;
  t.faces = m.faces;
  return t;
}

Eigen::Vector3d ProjDirect(const std::string& crs, const Eigen::Vector3d& p) {
  PJ_CONTEXT* ctx = proj_context_create();
  PJ* raw = proj_create_crs_to_crs(ctx, crs.c_str(), "EPSG:4978", nullptr);
  PJ* pj = proj_normalize_for_visualization(ctx, raw);
  PJ_COORD r = proj_trans(pj, PJ_FWD, proj_coord(p.x(), p.y(), p.z(), 0));
  proj_destroy(pj);
  proj_destroy(raw);
  proj_context_destroy(ctx);
  return {r.xyz.x, r.xyz.y, r.xyz.z};
}

Eigen::AlignedBox3d BoxFromJson(const nlohmann::json& b) {
  const Eigen::Vector3d c(b[0], b[1], b[2]);
  Eigen::AlignedBox3d box;
  for (int sx : {-1, 1}) {
    for (int sy : {-1, 1}) {
      for (int sz : {-1, 1}) {
        Eigen::Vector3d p = c;
        for (int r = 0; r < 3; ++r) {
          p[r] += sx * b[3 + r].get<double>() + sy * b[6 + r].get<double>() +
                  sz * b[9 + r].get<double>();
        }
        box.extend(p);
      }
    }
  }
  return box;
}

bool Contains(const Eigen::AlignedBox3d& outer, const Eigen::AlignedBox3d& inner, double tol) {
  return (inner.min().array() >= outer.min().array() - tol).all() &&
         (inner.max().array() <= outer.max().array() + tol).all();
}

class ExportTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("citymesh_export_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_ / "sfm");
    // ~300 m × 240 m around the origin: full 36k faces, LOD1 9k, LOD2 2.2k.
    full_ = testing::Terrain(151, 121, 2.0, -150, -120);
    lod1_ = testing::Terrain(76, 61, 4.0, -150, -120);
    lod2_ = testing::Terrain(38, 31, 8.0, -150, -120);
    ASSERT_TRUE(dense::WriteMeshPly(dir_ / "mesh.ply", ToPly(full_)).ok());
    ASSERT_TRUE(dense::WriteMeshPly(dir_ / "mesh_lod1.ply", ToPly(lod1_)).ok());
    ASSERT_TRUE(dense::WriteMeshPly(dir_ / "mesh_lod2.ply", ToPly(lod2_)).ok());
    WriteOrigin("EPSG:2326");
    inputs_.mesh = dir_ / "mesh.ply";
    inputs_.lods = {dir_ / "mesh_lod1.ply", dir_ / "mesh_lod2.ply"};
    inputs_.origin_json = dir_ / "sfm" / "origin.json";
    inputs_.output_dir = dir_ / "out";
    options_.max_leaf_faces = 3000;
  }
  void TearDown() override { fs::remove_all(dir_); }
  void WriteOrigin(const std::string& crs) {
    std::ofstream(dir_ / "sfm" / "origin.json")
        << nlohmann::json{{"crs", crs}, {"origin", {839850.0, 819930.0, 5.0}}}.dump();
  }

  fs::path dir_;
  ExportMesh full_, lod1_, lod2_;
  ExportInputs inputs_;
  ExportOptions options_;
  const Eigen::Vector3d origin_{839850.0, 819930.0, 5.0};
};

TEST_F(ExportTest, WritesGlbTilesetAndObj) {
  RecordingProgress progress;
  absl::StatusOr<ExportSummary> summary = RunExport(options_, inputs_, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  const nlohmann::json sj = summary->ToJson();
  std::printf("summary: %s\n", sj.dump().c_str());
  EXPECT_EQ(summary->faces, full_.faces.size());
  EXPECT_LT(summary->compression_ratio, 0.2);
  EXPECT_LE(summary->position_error_bound_m, 0.001);
  EXPECT_TRUE(summary->georeferenced);
  EXPECT_EQ(progress.entries().back().fraction, 1.0);

  // model.glb decodes to the input within 1 mm.
  const fs::path out = inputs_.output_dir;
  absl::StatusOr<std::vector<uint8_t>> bytes = ReadFileBytes((out / "model.glb").string());
  ASSERT_TRUE(bytes.ok());
  absl::StatusOr<DecodedGlb> glb = DecodeGlb(*bytes);
  ASSERT_TRUE(glb.ok()) << glb.status();
  EXPECT_EQ(glb->faces.size(), full_.faces.size());
  EXPECT_EQ(glb->json["extensionsRequired"][0], "KHR_draco_mesh_compression");
  const nlohmann::json& extras = glb->json["asset"]["extras"]["citymesh"];
  EXPECT_EQ(extras["crs"], "EPSG:2326");
  EXPECT_EQ(extras["origin"][0], 839850.0);
  EXPECT_TRUE(extras.contains("axes"));
  std::vector<Eigen::Vector3d> gltf;
  for (const auto& v : full_.vertices) gltf.push_back(LocalToGltf(v));
  testing::PointIndex index(gltf, 0.5);
  double worst = 0;
  for (const auto& p : glb->positions) {
    const auto [n, d] = index.Nearest(p.cast<double>());
    ASSERT_GE(n, 0);
    worst = std::max(worst, d);
  }
  EXPECT_LT(worst, 0.001);
  std::printf("model.glb: measured max position error %.3f mm\n", worst * 1e3);

  // tiles/tileset.json: the 3D Tiles rules written as checks.
  std::ifstream tin(out / "tiles" / "tileset.json");
  const nlohmann::json ts = nlohmann::json::parse(tin);
  EXPECT_EQ(ts["asset"]["version"], "1.1");
  const nlohmann::json& root = ts["root"];
  EXPECT_EQ(root["refine"], "REPLACE");
  EXPECT_GE(ts["geometricError"].get<double>(), root["geometricError"].get<double>());
  ASSERT_TRUE(root["transform"].is_array());
  ASSERT_EQ(root["transform"].size(), 16u);
  std::array<double, 16> t;
  for (int i = 0; i < 16; ++i) t[i] = root["transform"][i];
  auto apply = [&](const Eigen::Vector3d& p) {
    Eigen::Vector3d e;
    for (int r = 0; r < 3; ++r)
      e[r] = t[r] * p.x() + t[4 + r] * p.y() + t[8 + r] * p.z() + t[12 + r];
    return e;
  };
  // A GCP's local coordinates through the root transform vs PROJ's direct transform.
  const Eigen::Vector3d gcp(839900.12, 819950.33, 5.21);
  const double gcp_error = (apply(gcp - origin_) - ProjDirect("EPSG:2326", gcp)).norm();
  std::printf("GCP01 through root transform vs PROJ: %.2f mm\n", gcp_error * 1e3);
  EXPECT_LT(gcp_error, 0.01);

  std::map<int, uint64_t> faces_per_level;
  testing::PointIndex full_index(full_.vertices, 0.5);
  absl::StatusOr<CrsToEcef> proj_or = CrsToEcef::Create("EPSG:2326");
  ASSERT_TRUE(proj_or.ok());
  const CrsToEcef& proj = *proj_or;
  double tile_georef_worst = 0;
  int tiles = 0, max_level = 0;
  std::function<void(const nlohmann::json&, double, const Eigen::AlignedBox3d*, int)> walk =
      [&](const nlohmann::json& tile, double parent_error, const Eigen::AlignedBox3d* parent_box,
          int level) {
        ++tiles;
        max_level = std::max(max_level, level);
        const double error = tile["geometricError"];
        EXPECT_GE(error, 0);
        EXPECT_LE(error, parent_error + 1e-12);
        ASSERT_TRUE(tile["boundingVolume"].contains("box"));
        ASSERT_EQ(tile["boundingVolume"]["box"].size(), 12u);
        const Eigen::AlignedBox3d box = BoxFromJson(tile["boundingVolume"]["box"]);
        if (parent_box != nullptr) {
          EXPECT_TRUE(Contains(*parent_box, box, 1e-6));
        }
        if (tile.contains("content")) {
          const std::string uri = tile["content"]["uri"];
          const Eigen::AlignedBox3d content_box =
              BoxFromJson(tile["content"]["boundingVolume"]["box"]);
          EXPECT_TRUE(Contains(box, content_box, 1e-6)) << uri;
          absl::StatusOr<std::vector<uint8_t>> b = ReadFileBytes((out / "tiles" / uri).string());
          ASSERT_TRUE(b.ok()) << "content uri does not resolve: " << uri;
          absl::StatusOr<DecodedGlb> tile_glb = DecodeGlb(*b);
          ASSERT_TRUE(tile_glb.ok()) << uri << ": " << tile_glb.status();
          Eigen::AlignedBox3d decoded_box;
          for (const auto& p : tile_glb->positions) {
            decoded_box.extend(GltfToLocal(p.cast<double>()));
          }
          EXPECT_TRUE(Contains(content_box, decoded_box, 0.002)) << uri;
          faces_per_level[level] += tile_glb->faces.size();
          if (level == summary->tile_depth) {
            // Full-mesh tiles: decoded vertices through the root transform land where PROJ puts
            // the original vertices (content bent for curvature, tiles_exact_georeference).
            for (size_t n = 0; n < tile_glb->positions.size(); n += 97) {
              const Eigen::Vector3d tile_local = GltfToLocal(tile_glb->positions[n].cast<double>());
              const auto [src, d] = full_index.Nearest(tile_local);
              ASSERT_GE(src, 0);
              const double e =
                  (apply(tile_local) - proj.Transform(origin_ + full_.vertices[src]).value())
                      .norm();
              tile_georef_worst = std::max(tile_georef_worst, e);
            }
          }
          EXPECT_EQ(uri.substr(0, uri.find('/')), std::to_string(level));
        }
        if (tile.contains("children")) {
          for (const auto& c : tile["children"]) walk(c, error, &box, level + 1);
        }
      };
  walk(root, ts["geometricError"], nullptr, 0);
  std::printf(
      "leaf tile vertices through the root transform vs PROJ: worst %.2f mm (content "
      "bent by up to %.2f mm)\n",
      tile_georef_worst * 1e3, summary->tile_warp_max_m * 1e3);
  EXPECT_LT(tile_georef_worst, 0.002);
  EXPECT_EQ(tiles, summary->tiles);
  EXPECT_EQ(max_level, summary->tile_depth);
  // Every content level holds one whole LOD, split by centroid: leaves = full mesh.
  EXPECT_EQ(faces_per_level[max_level], full_.faces.size());
  EXPECT_EQ(faces_per_level[max_level - 1], lod1_.faces.size());
  EXPECT_EQ(faces_per_level[0], lod2_.faces.size());
  // Geometric errors from the measured deviation, decreasing to 0 at the leaves.
  ASSERT_EQ(summary->lod_geometric_error_m.size(), 3u);
  EXPECT_EQ(summary->lod_geometric_error_m[0], 0);
  EXPECT_GT(summary->lod_geometric_error_m[1], 0);
  EXPECT_GE(summary->lod_geometric_error_m[2], summary->lod_geometric_error_m[1]);

  // model.obj round trip.
  std::ifstream obj(out / "model.obj");
  std::string line;
  std::vector<Eigen::Vector3d> v;
  std::vector<std::array<uint32_t, 3>> f;
  bool origin_comment = false, mtllib = false;
  while (std::getline(obj, line)) {
    std::istringstream in(line);
    std::string tag;
    in >> tag;
    if (tag == "#" && line.find("origin 839850.0000 819930.0000 5.0000") != std::string::npos) {
      origin_comment = true;
    } else if (tag == "mtllib") {
      mtllib = true;
    } else if (tag == "v") {
      Eigen::Vector3d p;
      in >> p.x() >> p.y() >> p.z();
      v.push_back(p);
    } else if (tag == "f") {
      std::array<uint32_t, 3> face;
      for (auto& i : face) {
        in >> i;
        --i;
      }
      f.push_back(face);
    }
  }
  EXPECT_TRUE(origin_comment);
  EXPECT_TRUE(mtllib);
  ASSERT_EQ(v.size(), full_.vertices.size());
  EXPECT_EQ(f, full_.faces);
  double obj_worst = 0;
  for (size_t i = 0; i < v.size(); ++i)
    obj_worst = std::max(obj_worst, (v[i] - full_.vertices[i]).norm());
  EXPECT_LT(obj_worst, 1e-4);
  EXPECT_TRUE(fs::exists(out / "model.mtl"));
}

TEST_F(ExportTest, LocalFrameHasNoRootTransform) {
  WriteOrigin("LOCAL");
  inputs_.lods.clear();
  options_.write_obj = false;
  RecordingProgress progress;
  absl::StatusOr<ExportSummary> summary = RunExport(options_, inputs_, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_FALSE(summary->georeferenced);
  std::ifstream tin(inputs_.output_dir / "tiles" / "tileset.json");
  const nlohmann::json ts = nlohmann::json::parse(tin);
  EXPECT_FALSE(ts["root"].contains("transform"));
  EXPECT_TRUE(summary->ToJson()["tiles"].contains("note"));
  EXPECT_FALSE(fs::exists(inputs_.output_dir / "model.obj"));
}

TEST_F(ExportTest, TexturedAndColouredMesh) {
  ExportMesh textured = testing::Terrain(61, 41, 2.0, -60, -40);
  testing::AddTexture(textured, 61, 2);
  inputs_.textured = textured;
  inputs_.lods.clear();
  inputs_.vertex_rgb.assign(textured.vertices.size(), {200, 100, 50});
  RecordingProgress progress;
  absl::StatusOr<ExportSummary> summary = RunExport(options_, inputs_, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  std::printf("textured summary: %s\n", summary->ToJson().dump().c_str());
  EXPECT_TRUE(summary->textured);
  EXPECT_TRUE(summary->colored);
  EXPECT_GT(summary->glb_texture_bytes, 0u);
  EXPECT_LT(summary->compression_ratio, 0.2);
  // With the textures on both sides the ratio lies between the geometry's and 1.
  EXPECT_GT(summary->compression_ratio_with_textures, summary->compression_ratio);
  EXPECT_LT(summary->compression_ratio_with_textures, 1.0);
  EXPECT_NEAR(summary->compression_ratio_with_textures,
              double(summary->glb_bytes) / (summary->raw_geometry_bytes + summary->glb_texture_bytes),
              1e-12);
  absl::StatusOr<std::vector<uint8_t>> bytes =
      ReadFileBytes((inputs_.output_dir / "model.glb").string());
  absl::StatusOr<DecodedGlb> glb = DecodeGlb(*bytes);
  ASSERT_TRUE(glb.ok());
  EXPECT_EQ(glb->images.size(), 2u);
  EXPECT_EQ(glb->faces.size(), textured.faces.size());
  EXPECT_TRUE(fs::exists(inputs_.output_dir / "model_atlas0.jpg"));
  EXPECT_TRUE(fs::exists(inputs_.output_dir / "model_atlas1.jpg"));
  std::ifstream mtl(inputs_.output_dir / "model.mtl");
  std::stringstream text;
  text << mtl.rdbuf();
  EXPECT_NE(text.str().find("map_Kd model_atlas1.jpg"), std::string::npos);

  // With a textured LOD, the root tile is textured too and embeds only the atlases it uses.
  ExportMesh coarse = testing::Terrain(31, 21, 4.0, -60, -40);
  testing::AddTexture(coarse, 31, 1);
  inputs_.textured_lods = {coarse};
  inputs_.vertex_rgb.clear();
  inputs_.output_dir = dir_ / "out2";
  summary = RunExport(options_, inputs_, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  std::ifstream tin(inputs_.output_dir / "tiles" / "tileset.json");
  const nlohmann::json ts = nlohmann::json::parse(tin);
  const std::string root_uri = ts["root"]["content"]["uri"];
  absl::StatusOr<std::vector<uint8_t>> root_bytes =
      ReadFileBytes((inputs_.output_dir / "tiles" / root_uri).string());
  ASSERT_TRUE(root_bytes.ok());
  absl::StatusOr<DecodedGlb> root = DecodeGlb(*root_bytes);
  ASSERT_TRUE(root.ok()) << root.status();
  EXPECT_EQ(root->faces.size(), coarse.faces.size());
  EXPECT_EQ(root->images.size(), 1u);
}

// The texture stage's OBJs (texture/mesh.obj, mesh_lod<k>.obj) through ReadTexturedMeshes: the
// full mesh always, the LODs only when every LOD has its textured OBJ.
TEST_F(ExportTest, ReadsTheTextureStageObjs) {
  ExportMesh full = testing::Terrain(31, 21, 2.0, -30, -20);
  testing::AddTexture(full, 31, 2);
  ExportMesh lod = testing::Terrain(11, 11, 6.0, -30, -20);
  testing::AddTexture(lod, 11, 1);
  const fs::path tex = dir_ / "texture";
  fs::create_directories(tex);
  ExportInputs none = inputs_;
  ASSERT_TRUE(ReadTexturedMeshes(tex, &none).ok());  // no mesh.obj: the untextured path
  EXPECT_FALSE(none.textured.has_value());
  ASSERT_TRUE(WriteObj(full, tex / "mesh.obj", {"test"}).ok());
  ASSERT_TRUE(WriteObj(lod, tex / "mesh_lod1.obj", {"test"}).ok());
  ExportInputs two_lods = inputs_;  // mesh_lod1.ply and mesh_lod2.ply, one textured OBJ
  ASSERT_TRUE(ReadTexturedMeshes(tex, &two_lods).ok());
  ASSERT_TRUE(two_lods.textured.has_value());
  EXPECT_EQ(two_lods.textured->faces, full.faces);
  EXPECT_EQ(two_lods.textured->textures.size(), 2u);
  EXPECT_TRUE(two_lods.textured_lods.empty());
  ExportInputs one_lod = inputs_;
  one_lod.lods.resize(1);
  ASSERT_TRUE(ReadTexturedMeshes(tex, &one_lod).ok());
  ASSERT_EQ(one_lod.textured_lods.size(), 1u);
  EXPECT_EQ(one_lod.textured_lods[0].faces, lod.faces);
  RecordingProgress progress;
  absl::StatusOr<ExportSummary> summary = RunExport(options_, one_lod, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_TRUE(summary->textured);
  EXPECT_EQ(summary->faces, full.faces.size());
  // A mesh.obj without texture coordinates is an error naming the file.
  ExportMesh plain = full;
  plain.corner_uv.clear();
  plain.face_texture.clear();
  plain.textures.clear();
  ASSERT_TRUE(WriteObj(plain, tex / "mesh.obj", {"test"}).ok());
  ExportInputs bad = inputs_;
  const absl::Status s = ReadTexturedMeshes(tex, &bad);
  EXPECT_FALSE(s.ok());
  EXPECT_NE(s.message().find("mesh.obj"), std::string::npos) << s;
}

TEST_F(ExportTest, ErrorsNameTheFileOrField) {
  RecordingProgress progress;
  ExportOptions bad = options_;
  bad.max_position_error_m = 0;
  EXPECT_NE(RunExport(bad, inputs_, progress).status().message().find("max_position_error_m"),
            std::string::npos);
  ExportInputs missing = inputs_;
  missing.mesh = dir_ / "nope.ply";
  EXPECT_NE(RunExport(options_, missing, progress).status().message().find("nope.ply"),
            std::string::npos);
  ExportInputs colours = inputs_;
  colours.vertex_rgb.resize(3);
  EXPECT_NE(RunExport(options_, colours, progress).status().message().find("vertex_rgb"),
            std::string::npos);
  WriteOrigin("EPSG:999999");
  EXPECT_NE(RunExport(options_, inputs_, progress).status().message().find("origin.json"),
            std::string::npos);
}

// The Khronos validator on model.glb and every tile (skipped unless installed; see glb_test.cc).
TEST_F(ExportTest, EveryGlbPassesTheKhronosValidator) {
  std::string modules;
  if (const char* m = std::getenv("CITYMESH_NODE_MODULES")) modules = m;
  const char* src = std::getenv("CITYMESH_SOURCE_DIR");
  if (modules.empty() && src != nullptr) modules = std::string(src) + "/tools/node_modules";
  if (modules.empty() || !fs::exists(modules + "/gltf-validator") ||
      std::system("node --version > /dev/null 2>&1") != 0 || src == nullptr) {
    GTEST_SKIP() << "node or npm gltf-validator not installed (CITYMESH_NODE_MODULES)";
  }
  RecordingProgress progress;
  ASSERT_TRUE(RunExport(options_, inputs_, progress).ok());
  std::string files = " " + (inputs_.output_dir / "model.glb").string();
  for (const auto& e : fs::recursive_directory_iterator(inputs_.output_dir / "tiles")) {
    if (e.path().extension() == ".glb") files += " " + e.path().string();
  }
  const std::string cmd = "node " + std::string(src) + "/worker/export/validate_gltf.js " +
                          modules + files + " > " + (dir_ / "validator.jsonl").string();
  EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
}

}  // namespace
}  // namespace citymesh::exporter
