// External scenes: textured OBJ and glTF/glb meshes render with their texture images, and a
// scene without a paths file gets MMS, backpack and GCPs planned by ray casting (wide street for
// the car, narrow alley for the walker, flat free targets that reproject into the images).
#include <gtest/gtest.h>

#include <cstring>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "tests/sim/sim_test_util.h"

namespace citymesh::sim::testing {
namespace {

constexpr double kX0 = 840000, kY0 = 820000;

std::string Capture(const std::string& args, const fs::path& dir, int* rc) {
  *rc = RunSimulator(args + " > " + (dir / "log").string() + " 2>&1");
  std::ifstream f(dir / "log");
  return std::string((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}

// 64x64 texture in quadrants: top-left red, top-right green, bottom-left blue, bottom-right
// white (BGR for OpenCV).
cv::Mat QuadrantTexture() {
  cv::Mat t(64, 64, CV_8UC3);
  t(cv::Rect(0, 0, 32, 32)).setTo(cv::Scalar(30, 30, 220));
  t(cv::Rect(32, 0, 32, 32)).setTo(cv::Scalar(30, 200, 30));
  t(cv::Rect(0, 32, 32, 32)).setTo(cv::Scalar(220, 40, 30));
  t(cv::Rect(32, 32, 32, 32)).setTo(cv::Scalar(235, 235, 235));
  return t;
}

// A 10 m x 10 m wall 10 m north of (kX0, kY0), facing south, textured with the quadrants.
void WriteTexturedObj(const fs::path& dir) {
  cv::imwrite((dir / "quadrants.png").string(), QuadrantTexture());
  std::ofstream(dir / "wall.mtl") << "newmtl wall\nKd 1 1 1\nmap_Kd -s 1 1 1 quadrants.png\n";
  std::ofstream f(dir / "wall.obj");
  f.precision(12);
  f << "mtllib wall.mtl\n";
  f << "v " << kX0 - 5 << " " << kY0 + 10 << " 10\n";  // top left, seen from the south
  f << "v " << kX0 + 5 << " " << kY0 + 10 << " 10\n";
  f << "v " << kX0 + 5 << " " << kY0 + 10 << " 0\n";
  f << "v " << kX0 - 5 << " " << kY0 + 10 << " 0\n";
  f << "vt 0 1\nvt 1 1\nvt 1 0\nvt 0 0\nusemtl wall\nf 1/1 2/2 3/3 4/4\n";
}

template <typename T>
void Append(std::string* buf, const T& v) {
  buf->append(reinterpret_cast<const char*>(&v), sizeof(T));
}

// The same wall as a binary glTF: y-up, small float vertices, the large offset in the node's
// translation, the PNG inside the BIN chunk.
void WriteTexturedGlb(const fs::path& dir) {
  std::string bin;
  // glTF (x, y, z) = (east, up, -north).
  const float pos[4][3] = {{-5, 10, -10}, {5, 10, -10}, {5, 0, -10}, {-5, 0, -10}};
  for (const auto& p : pos)
    for (float c : p) Append(&bin, c);
  const float uv[4][2] = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};  // origin at the image's top left
  for (const auto& t : uv)
    for (float c : t) Append(&bin, c);
  for (uint16_t i : {0, 1, 2, 0, 2, 3}) Append(&bin, i);
  while (bin.size() % 4) bin.push_back('\0');
  const size_t image_offset = bin.size();
  std::vector<uchar> png;
  cv::imencode(".png", QuadrantTexture(), png);
  bin.append(reinterpret_cast<const char*>(png.data()), png.size());
  while (bin.size() % 4) bin.push_back('\0');
  nlohmann::json j;
  j["asset"] = {{"version", "2.0"}};
  j["scene"] = 0;
  j["scenes"] = {{{"nodes", {0}}}};
  j["nodes"] = {{{"mesh", 0}, {"translation", {kX0, 0.0, -kY0}}}};
  j["meshes"] = {{{"primitives",
                   {{{"attributes", {{"POSITION", 0}, {"TEXCOORD_0", 1}}},
                     {"indices", 2},
                     {"material", 0}}}}}};
  j["materials"] = {{{"pbrMetallicRoughness", {{"baseColorTexture", {{"index", 0}}}}}}};
  j["textures"] = {{{"source", 0}}};
  j["images"] = {{{"bufferView", 3}, {"mimeType", "image/png"}}};
  j["buffers"] = {{{"byteLength", bin.size()}}};
  j["bufferViews"] = {{{"buffer", 0}, {"byteOffset", 0}, {"byteLength", 48}},
                      {{"buffer", 0}, {"byteOffset", 48}, {"byteLength", 32}},
                      {{"buffer", 0}, {"byteOffset", 80}, {"byteLength", 12}},
                      {{"buffer", 0}, {"byteOffset", image_offset}, {"byteLength", png.size()}}};
  j["accessors"] = {{{"bufferView", 0},
                     {"componentType", 5126},
                     {"count", 4},
                     {"type", "VEC3"},
                     {"min", {-5, 0, -10}},
                     {"max", {5, 10, -10}}},
                    {{"bufferView", 1}, {"componentType", 5126}, {"count", 4}, {"type", "VEC2"}},
                    {{"bufferView", 2}, {"componentType", 5123}, {"count", 6}, {"type", "SCALAR"}}};
  std::string json = j.dump();
  while (json.size() % 4) json.push_back(' ');
  std::string glb;
  Append(&glb, uint32_t{0x46546C67});  // "glTF"
  Append(&glb, uint32_t{2});
  Append(&glb, static_cast<uint32_t>(12 + 8 + json.size() + 8 + bin.size()));
  Append(&glb, static_cast<uint32_t>(json.size()));
  Append(&glb, uint32_t{0x4E4F534A});  // "JSON"
  glb += json;
  Append(&glb, static_cast<uint32_t>(bin.size()));
  Append(&glb, uint32_t{0x004E4942});  // "BIN\0"
  glb += bin;
  std::ofstream(dir / "wall.glb", std::ios::binary) << glb;
}

void WriteCameraLookingNorth(const fs::path& dir) {
  nlohmann::json cams;
  cams["sensors"] = {{{"id", "cam"},
                      {"platform", "mms"},
                      {"width", 64},
                      {"height", 48},
                      {"fx", 50.0},
                      {"fy", 50.0},
                      {"cx", 32.0},
                      {"cy", 24.0},
                      {"k1", 0.0},
                      {"k2", 0.0},
                      {"k3", 0.0},
                      {"p1", 0.0},
                      {"p2", 0.0}}};
  cams["images"] = {{{"file", "images/view.jpg"},
                     {"sensor", "cam"},
                     {"time", "2019-05-21T06:00:00.000Z"},
                     {"center", {kX0, kY0, 5}},
                     {"world_from_cam", {{1, 0, 0}, {0, 0, 1}, {0, -1, 0}}}}};
  std::ofstream(dir / "cameras.json") << cams.dump();
}

cv::Mat Render(const fs::path& dir, const std::string& mesh, const std::string& out,
               const std::string& extra_args = "") {
  int rc = 0;
  const std::string log =
      Capture("render --mesh " + (dir / mesh).string() + " --cameras " +
                  (dir / "cameras.json").string() + " --out " + (dir / out).string() + " " +
                  extra_args,
              dir, &rc);
  EXPECT_EQ(rc, 0) << log;
  return cv::imread((dir / out / "images" / "view.jpg").string());
}

TEST(ExternalScene, TexturedObjAndGlbShowTheirTextureImages) {
  const fs::path dir = MakeTempDir("textured");
  WriteTexturedObj(dir);
  WriteTexturedGlb(dir);
  WriteCameraLookingNorth(dir);
  const cv::Mat obj = Render(dir, "wall.obj", "obj");
  ASSERT_FALSE(obj.empty());
  // Quadrant centres at 2.5 m from the wall's middle, 10 m away: 12.5 px from the image centre.
  auto at = [&](const cv::Mat& img, int u, int v) { return img.at<cv::Vec3b>(v, u); };
  const cv::Vec3b red = at(obj, 20, 12), green = at(obj, 44, 12), blue = at(obj, 20, 36),
                  white = at(obj, 44, 36);
  EXPECT_GT(red[2], red[1] + 40) << red;
  EXPECT_GT(red[2], red[0] + 40) << red;
  EXPECT_GT(green[1], green[2] + 40) << green;
  EXPECT_GT(green[1], green[0] + 40) << green;
  EXPECT_GT(blue[0], blue[1] + 40) << blue;
  EXPECT_GT(blue[0], blue[2] + 40) << blue;
  EXPECT_GT(std::min({white[0], white[1], white[2]}), 120) << white;
  // A reconstruction's texture is a photograph: by default it shows as captured, so a texel
  // comes back as its byte (up to the two JPEG encodings); --relight-textures lights it as an
  // albedo map instead (the sun, the sky and the campaign's white balance change it).
  const cv::Mat texture = QuadrantTexture();
  const cv::Mat relit = Render(dir, "wall.obj", "relit", "--relight-textures");
  ASSERT_FALSE(relit.empty());
  double captured_error = 0, relit_error = 0;
  for (auto [u, v, tu, tv] : {std::array{20, 12, 16, 16}, {44, 12, 48, 16}, {20, 36, 16, 48},
                              {44, 36, 48, 48}}) {
    for (int k = 0; k < 3; ++k) {
      const double truth = texture.at<cv::Vec3b>(tv, tu)[k];
      captured_error = std::max(captured_error, std::abs(at(obj, u, v)[k] - truth));
      relit_error = std::max(relit_error, std::abs(at(relit, u, v)[k] - truth));
    }
  }
  std::printf("largest channel error at the quadrant centres: captured %.0f, relit %.0f\n",
              captured_error, relit_error);
  EXPECT_LE(captured_error, 6);
  EXPECT_GT(relit_error, 20);
  // The glb (other reader, other uv and axis conventions, node transform) renders the same.
  const cv::Mat glb = Render(dir, "wall.glb", "glb");
  ASSERT_FALSE(glb.empty());
  cv::Mat diff;
  cv::absdiff(obj, glb, diff);
  EXPECT_LT(cv::mean(diff)[0] + cv::mean(diff)[1] + cv::mean(diff)[2], 3.0);
  // Without its material the OBJ falls back to procedural plaster: no red quadrant.
  {
    std::ifstream in(dir / "wall.obj");
    std::ofstream plain(dir / "plain.obj");
    std::string line;
    while (std::getline(in, line))
      if (line.rfind("mtllib", 0) != 0) plain << line << "\n";
  }
  const cv::Mat plain = Render(dir, "plain.obj", "plain");
  ASSERT_FALSE(plain.empty());
  const cv::Vec3b p = at(plain, 20, 12);
  EXPECT_LT(p[2], p[1] + 40) << p;
  fs::remove_all(dir);
}

// A 12 m street along x between two rows of buildings; the north row is split by a 3 m alley.
void WriteStreetScene(const fs::path& file) {
  struct B {
    double x0, y0, x1, y1, h;
  };
  const B boxes[] = {{-40, 6, -1.5, 26, 15}, {1.5, 6, 40, 26, 15}, {-40, -26, 40, -6, 20}};
  std::ofstream f(file);
  f.precision(12);
  int n = 0;
  auto quad = [&](std::initializer_list<std::array<double, 3>> q) {
    for (const auto& v : q) f << "v " << kX0 + v[0] << " " << kY0 + v[1] << " " << v[2] << "\n";
    f << "f " << n + 1 << " " << n + 2 << " " << n + 3 << " " << n + 4 << "\n";
    n += 4;
  };
  quad({{-60, -60, 0}, {60, -60, 0}, {60, 60, 0}, {-60, 60, 0}});
  for (const B& b : boxes) {
    quad({{b.x0, b.y0, b.h}, {b.x1, b.y0, b.h}, {b.x1, b.y1, b.h}, {b.x0, b.y1, b.h}});
    quad({{b.x0, b.y0, 0}, {b.x1, b.y0, 0}, {b.x1, b.y0, b.h}, {b.x0, b.y0, b.h}});
    quad({{b.x1, b.y0, 0}, {b.x1, b.y1, 0}, {b.x1, b.y1, b.h}, {b.x1, b.y0, b.h}});
    quad({{b.x1, b.y1, 0}, {b.x0, b.y1, 0}, {b.x0, b.y1, b.h}, {b.x1, b.y1, b.h}});
    quad({{b.x0, b.y1, 0}, {b.x0, b.y0, 0}, {b.x0, b.y0, b.h}, {b.x0, b.y1, b.h}});
  }
}

TEST(ExternalScene, PlansStreetAlleyAndGcpsWithoutAPathsFile) {
  const fs::path dir = MakeTempDir("street");
  WriteStreetScene(dir / "street.obj");
  int rc = 0;
  const std::string log =
      Capture("--scene " + (dir / "street.obj").string() +
                  " --preset tiny --seed 3 --spp 1 --quiet --out " + (dir / "block").string(),
              dir, &rc);
  ASSERT_EQ(rc, 0) << log;
  const fs::path block = dir / "block";
  const Vec3 origin = LocalOrigin(block);
  const Vec3 centre = Vec3(kX0, kY0, 0) - origin;  // the street's middle, local frame
  const auto cams = ReadCameras(block / "truth" / "cameras.json", origin);
  int mms = 0, backpack = 0;
  std::map<std::string, Camera> by_file;
  for (const FileCamera& c : cams) {
    by_file[c.file] = c.camera;
    const Vec3 p = c.camera.pose.center - centre;
    if (c.platform == "mms") {
      ++mms;  // on the street's centre line at roof-rack height
      EXPECT_LT(std::abs(p.y()), 1.5) << c.file;
      EXPECT_NEAR(p.z(), 2.5, 0.3) << c.file;
    } else if (c.platform == "backpack") {
      ++backpack;  // in the alley (or its mouth), not on the wide street
      EXPECT_LT(std::abs(p.x()), 1.0) << c.file;
      EXPECT_GT(p.y(), 2.0) << c.file;
      EXPECT_LT(p.y(), 30.0) << c.file;
      EXPECT_NEAR(p.z(), 2.05, 0.3) << c.file;
    }
  }
  EXPECT_GE(mms, 18);
  EXPECT_GE(backpack, 15);
  // GCPs: on flat free ground or roofs, imaged, observations reproject within the noise.
  const nlohmann::json b = ReadJson(block / "block.json");
  const nlohmann::json truth = ReadJson(block / "truth" / "gcps.json");
  ASSERT_GE(b.at("gcps").size(), 6u);
  ASSERT_EQ(truth.at("gcps").size(), b.at("gcps").size());
  int roofs = 0, terrestrial_obs = 0, checked = 0;
  for (size_t k = 0; k < b.at("gcps").size(); ++k) {
    const auto& g = b["gcps"][k];
    const auto& t = truth["gcps"][k].at("xyz");
    const Vec3 xyz = Vec3(t[0].get<double>(), t[1].get<double>(), t[2].get<double>()) - origin;
    const double z = xyz.z() - centre.z();
    EXPECT_TRUE(std::abs(z) < 0.05 || std::abs(z - 15) < 0.05 || std::abs(z - 20) < 0.05) << z;
    roofs += z > 1;
    for (const auto& o : g.at("observations")) {
      const std::string file = o.at("image");
      const Camera& cam = by_file.at(file);
      const auto uv = cam.Project(xyz);
      ASSERT_TRUE(uv.has_value()) << file;
      EXPECT_LT((*uv - Vec2(o["u"].get<double>(), o["v"].get<double>())).norm(), 1.5) << file;
      ++checked;
      if (file.find("images/aerial/") == 0) continue;
      ++terrestrial_obs;
      // The checker is rendered there: points 20 cm out along one diagonal of the target look
      // alike, those on the other diagonal look different.
      const cv::Mat img = cv::imread((block / file).string(), cv::IMREAD_GRAYSCALE);
      auto grey = [&](double dx, double dy) {
        const auto q = cam.Project(xyz + Vec3(dx, dy, 0.004));
        if (!q || !cam.InImage(*q, 1.0)) return -1;
        return static_cast<int>(img.at<uchar>(static_cast<int>(q->y()), static_cast<int>(q->x())));
      };
      const int a1 = grey(0.2, 0.2), a2 = grey(-0.2, -0.2), b1 = grey(0.2, -0.2),
                b2 = grey(-0.2, 0.2);
      if (std::min({a1, a2, b1, b2}) < 0) continue;
      EXPECT_LT(std::abs(a1 - a2), 60) << file;
      EXPECT_GT(std::abs(a1 + a2 - b1 - b2), 150) << file;
    }
  }
  EXPECT_GE(roofs, 1);
  EXPECT_GE(terrestrial_obs, 2);
  EXPECT_GE(checked, 10);
  fs::remove_all(dir);
}

TEST(ExternalScene, LoneBuildingGetsKerbsideWalkAndRefusesBadGltf) {
  const fs::path dir = MakeTempDir("lone");
  // One 10 m cube on open ground: no narrow corridor, so the walker follows the car's path 2 m
  // from the wall; dry run only.
  {
    std::ofstream f(dir / "cube.obj");
    f.precision(12);
    const double c[8][3] = {{0, 0, 0},  {10, 0, 0},  {10, 10, 0},  {0, 10, 0},
                            {0, 0, 10}, {10, 0, 10}, {10, 10, 10}, {0, 10, 10}};
    for (auto& v : c) f << "v " << kX0 + v[0] << " " << kY0 + v[1] << " " << v[2] << "\n";
    f << "v " << kX0 - 50 << " " << kY0 - 50 << " 0\nv " << kX0 + 60 << " " << kY0 - 50 << " 0\nv "
      << kX0 + 60 << " " << kY0 + 60 << " 0\nv " << kX0 - 50 << " " << kY0 + 60 << " 0\n";
    f << "f 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\nf 9 10 11\nf 9 11 12\n";
  }
  int rc = 0;
  std::string log =
      Capture("--scene " + (dir / "cube.obj").string() + " --dry-run --quiet", dir, &rc);
  ASSERT_EQ(rc, 0) << log;
  const nlohmann::json s = nlohmann::json::parse(log);
  EXPECT_GT(s.at("mms").get<int>(), 0);
  EXPECT_GT(s.at("backpack").get<int>(), 0);
  EXPECT_GT(s.at("gcps").get<int>(), 0);
  // A glTF that is not one names the file.
  std::ofstream(dir / "bad.gltf") << "{\"asset\": 7}";
  log = Capture("--scene " + (dir / "bad.gltf").string() + " --dry-run --quiet", dir, &rc);
  EXPECT_NE(rc, 0);
  EXPECT_NE(log.find("bad.gltf"), std::string::npos) << log;
  fs::remove_all(dir);
}

}  // namespace
}  // namespace citymesh::sim::testing
