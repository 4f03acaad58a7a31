// Command line: clear errors for bad arguments; the render subcommand images a given mesh.
#include <gtest/gtest.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "tests/sim/sim_test_util.h"

namespace citymesh::sim::testing {
namespace {

std::string Capture(const std::string& args, int* rc) {
  const fs::path dir = MakeTempDir("cli");
  *rc = RunSimulator(args + " > " + (dir / "out").string() + " 2>&1");
  std::ifstream f(dir / "out");
  std::string text((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  fs::remove_all(dir);
  return text;
}

TEST(Cli, RejectsBadArguments) {
  int rc = 0;
  std::string out = Capture("--preset huge --out /tmp/x", &rc);
  EXPECT_NE(rc, 0);
  EXPECT_NE(out.find("--preset"), std::string::npos) << out;
  out = Capture("--preset tiny", &rc);
  EXPECT_EQ(rc, 2);
  EXPECT_NE(out.find("--out"), std::string::npos) << out;
  out = Capture("--preset tiny --out /tmp/x --spp 0", &rc);
  EXPECT_NE(rc, 0);
  EXPECT_NE(out.find("--spp"), std::string::npos) << out;
  out = Capture("--preset tiny --out /tmp/x --mms-sigma-min-m -1", &rc);
  EXPECT_EQ(rc, 2);
  EXPECT_NE(out.find("mms_sigma_min_m"), std::string::npos) << out;
  out = Capture("render --mesh /nonexistent.ply --cameras /nonexistent.json --out /tmp/x", &rc);
  EXPECT_NE(rc, 0);
  EXPECT_NE(out.find("--mesh"), std::string::npos) << out;
}

// A 10 m cube standing on a ground square, in EPSG:2326 coordinates.
void WriteCube(const fs::path& dir, double x0, double y0) {
  {
    std::ofstream f(dir / "cube.ply");
    f << "ply\nformat ascii 1.0\nelement vertex 12\nproperty double x\nproperty double y\n"
         "property double z\nelement face 7\nproperty list uchar int vertex_indices\nend_header\n";
    f.precision(12);
    const double c[8][3] = {{0, 0, 0},  {10, 0, 0},  {10, 10, 0},  {0, 10, 0},
                            {0, 0, 10}, {10, 0, 10}, {10, 10, 10}, {0, 10, 10}};
    for (auto& v : c) f << x0 + v[0] << " " << y0 + v[1] << " " << v[2] << "\n";
    f << x0 - 50 << " " << y0 - 50 << " 0\n"
      << x0 + 60 << " " << y0 - 50 << " 0\n"
      << x0 + 60 << " " << y0 + 60 << " 0\n"
      << x0 - 50 << " " << y0 + 60 << " 0\n";
    f << "4 4 5 6 7\n4 0 1 5 4\n4 1 2 6 5\n4 2 3 7 6\n4 3 0 4 7\n3 8 9 10\n3 8 10 11\n";
  }
}

TEST(Cli, RendersAGivenMeshFromGivenCameras) {
  const fs::path dir = MakeTempDir("render");
  const double x0 = 840000, y0 = 820000;
  WriteCube(dir, x0, y0);
  {
    nlohmann::json cams;
    cams["sensors"] = {{{"id", "cam"},
                        {"platform", "mms"},
                        {"width", 64},
                        {"height", 48},
                        {"fx", 50.0},
                        {"fy", 50.0},
                        {"cx", 32.0},
                        {"cy", 24.0},
                        {"k1", -0.05},
                        {"k2", 0.0},
                        {"k3", 0.0},
                        {"p1", 0.0},
                        {"p2", 0.0}}};
    // Looking north at the cube's south face from 20 m.
    cams["images"] = {{{"file", "images/view.jpg"},
                       {"sensor", "cam"},
                       {"time", "2019-05-21T06:00:00.000Z"},
                       {"center", {x0 + 5, y0 - 20, 5}},
                       {"world_from_cam", {{1, 0, 0}, {0, 0, 1}, {0, -1, 0}}}}};
    std::ofstream(dir / "cameras.json") << cams.dump();
  }
  int rc = 0;
  const std::string out =
      Capture("render --mesh " + (dir / "cube.ply").string() + " --cameras " +
                  (dir / "cameras.json").string() + " --out " + (dir / "out").string(),
              &rc);
  ASSERT_EQ(rc, 0) << out;
  const cv::Mat img = cv::imread((dir / "out" / "images" / "view.jpg").string());
  // The same cube as OBJ renders the same way.
  {
    std::ifstream ply(dir / "cube.ply");
    std::ofstream obj(dir / "cube.obj");
    std::string line;
    while (std::getline(ply, line) && line != "end_header") {
    }
    for (int i = 0; i < 12 && std::getline(ply, line); ++i) obj << "v " << line << "\n";
    while (std::getline(ply, line)) {
      std::istringstream ls(line);
      int n, k;
      ls >> n;
      obj << "f";
      while (ls >> k) obj << " " << k + 1;
      obj << "\n";
    }
  }
  const std::string out_obj =
      Capture("render --mesh " + (dir / "cube.obj").string() + " --cameras " +
                  (dir / "cameras.json").string() + " --out " + (dir / "out_obj").string(),
              &rc);
  ASSERT_EQ(rc, 0) << out_obj;
  const cv::Mat img_obj = cv::imread((dir / "out_obj" / "images" / "view.jpg").string());
  ASSERT_FALSE(img_obj.empty());
  EXPECT_LT(cv::norm(img, img_obj, cv::NORM_INF), 1.0);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 64);
  EXPECT_EQ(img.rows, 48);
  // The cube fills the centre (a plaster wall), the top corners show sky.
  const cv::Vec3b centre = img.at<cv::Vec3b>(24, 32), corner = img.at<cv::Vec3b>(1, 1);
  EXPECT_GT(corner[0], corner[2]) << "sky is bluish";
  EXPECT_NE(centre, corner);
  fs::remove_all(dir);
}

TEST(Cli, PlansExternalScenesAlongGivenPaths) {
  const fs::path dir = MakeTempDir("scene");
  const double x0 = 840000, y0 = 820000;
  WriteCube(dir, x0, y0);
  nlohmann::json paths;
  paths["mms"] = {{x0 - 20, y0 - 10}, {x0 + 30, y0 - 10}};
  paths["backpack"] = {{x0 - 5, y0 + 15}, {x0 + 15, y0 + 15}};
  std::ofstream(dir / "paths.json") << paths.dump();
  int rc = 0;
  const std::string scene = "--scene " + (dir / "cube.ply").string();
  std::string out =
      Capture(scene + " --paths " + (dir / "paths.json").string() + " --dry-run --quiet", &rc);
  ASSERT_EQ(rc, 0) << out;
  const nlohmann::json summary = nlohmann::json::parse(out);
  EXPECT_GT(summary.at("aerial").get<int>(), 0);
  EXPECT_EQ(summary.at("mms").get<int>() % 6, 0);
  EXPECT_GT(summary.at("mms").get<int>(), 0);
  EXPECT_GT(summary.at("backpack").get<int>(), 0);
  out = Capture("--paths " + (dir / "paths.json").string() + " --dry-run", &rc);
  EXPECT_EQ(rc, 2);
  EXPECT_NE(out.find("--scene"), std::string::npos) << out;
  paths["mms"] = {{x0 + 5000, y0}, {x0 + 5010, y0}};
  std::ofstream(dir / "bad.json") << paths.dump();
  out = Capture(scene + " --paths " + (dir / "bad.json").string() + " --dry-run", &rc);
  EXPECT_EQ(rc, 2);
  EXPECT_NE(out.find("outside the scene"), std::string::npos) << out;
  fs::remove_all(dir);
}

}  // namespace
}  // namespace citymesh::sim::testing
