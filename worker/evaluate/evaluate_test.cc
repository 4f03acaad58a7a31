#include "worker/evaluate/evaluate.h"

#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>

#include "api/schemas.h"
#include "worker/core/task_dir.h"
#include "worker/dense/cloud/cloud.h"
#include "worker/dense/cloud/ply.h"
#include "worker/evaluate/cmd_cloud.h"
#include "worker/evaluate/reference_cloud.h"
#include "worker/evaluate/stage_resources.h"

namespace citymesh::evaluate {
namespace {

namespace fs = std::filesystem;

const Eigen::Vector3d kOrigin(840000.0, 820000.0, 0.0);

// Scene, local frame: ground square ±20 m at z = 0 and a 10 m cube building on it centred at 0.
dense::TriangleMesh Scene() {
  dense::TriangleMesh mesh;
  auto quad = [&mesh](Eigen::Vector3d a, Eigen::Vector3d b, Eigen::Vector3d c, Eigen::Vector3d d) {
    const uint32_t base = static_cast<uint32_t>(mesh.vertices.size());
    mesh.vertices.insert(mesh.vertices.end(), {a, b, c, d});
    mesh.faces.push_back({base, base + 1, base + 2});
    mesh.faces.push_back({base, base + 2, base + 3});
  };
  quad({-20, -20, 0}, {20, -20, 0}, {20, 20, 0}, {-20, 20, 0});
  quad({5, -5, 0}, {5, 5, 0}, {5, 5, 10}, {5, -5, 10});      // east wall, x = 5
  quad({-5, -5, 0}, {-5, -5, 10}, {-5, 5, 10}, {-5, 5, 0});  // west wall
  quad({-5, -5, 0}, {5, -5, 0}, {5, -5, 10}, {-5, -5, 10});  // south wall
  quad({-5, 5, 0}, {-5, 5, 10}, {5, 5, 10}, {5, 5, 0});      // north wall
  quad({-5, -5, 10}, {5, -5, 10}, {5, 5, 10}, {-5, 5, 10});  // roof
  return mesh;
}

// Reference points (block CRS) at known distances from the scene:
//   "ground": 200 points 0.1 m above the ground, far from the building;
//   "wall":   100 points 0.3 m east of the east wall, 1..9 m high;
//   "high":   10 points 2 m above the ground (beyond the 1 m histogram).
std::vector<Eigen::Vector3d> Reference() {
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < 200; ++i)
    points.push_back(kOrigin + Eigen::Vector3d(-18 + 0.05 * i, -15, 0.1));
  for (int i = 0; i < 100; ++i) {
    points.push_back(kOrigin + Eigen::Vector3d(5.3, -4 + 0.08 * i, 1 + 0.08 * i));
  }
  for (int i = 0; i < 10; ++i) points.push_back(kOrigin + Eigen::Vector3d(15, 15 + 0.1 * i, 2.0));
  return points;
}

api::Block TestBlock() {
  api::Block block;
  block.name = "unit";
  block.crs = "EPSG:2326";
  api::Sensor aerial;
  aerial.id = "uav";
  aerial.platform = api::Platform::kAerial;
  aerial.width = 1000;
  aerial.height = 800;
  aerial.fx = aerial.fy = 800;
  aerial.cx = 500;
  aerial.cy = 400;
  api::Sensor mms = aerial;
  mms.id = "car";
  mms.platform = api::Platform::kMms;
  block.sensors = {aerial, mms};
  api::Image nadir;
  nadir.file = "images/uav/1.jpg";
  nadir.sensor = "uav";
  nadir.center = kOrigin + Eigen::Vector3d(0, 0, 100);
  nadir.world_from_cam = Eigen::Vector3d(1, -1, -1).asDiagonal();
  api::Image street;
  street.file = "images/car/1.jpg";
  street.sensor = "car";
  street.center = kOrigin + Eigen::Vector3d(15, 0, 2);
  // Looking west at the east wall: x right = +y, y down = −z, z forward = −x.
  street.world_from_cam << 0, 0, -1, 1, 0, 0, 0, -1, 0;
  block.images = {nadir, street};
  api::Gcp gcp;
  gcp.id = "G1";
  gcp.xyz = kOrigin;
  block.gcps = {gcp};
  block.reference = api::Reference{"reference/lidar.ply", "lidar"};
  block.regions = {
      {"ground", kOrigin + Eigen::Vector3d(-19, -16, -1), kOrigin + Eigen::Vector3d(-7, -14, 1)},
      {"wall", kOrigin + Eigen::Vector3d(5.1, -5, 0.5), kOrigin + Eigen::Vector3d(5.5, 5, 9.5)},
      {"high", kOrigin + Eigen::Vector3d(14, 14, 1), kOrigin + Eigen::Vector3d(16, 17, 3)},
      {"empty", kOrigin + Eigen::Vector3d(-1, -1, 20), kOrigin + Eigen::Vector3d(1, 1, 21)}};
  return block;
}

void WriteJson(const fs::path& path, const nlohmann::json& json) {
  fs::create_directories(path.parent_path());
  ASSERT_TRUE(core::WriteFileAtomically(path, json.dump()).ok()) << path;
}

nlohmann::json StepJson(const api::Block& block, const Eigen::Vector3d& mms_offset) {
  nlohmann::json images = nlohmann::json::array();
  for (const api::Image& image : block.images) {
    const bool is_mms = image.sensor == "car";
    const Eigen::Vector3d c = image.center + (is_mms ? mms_offset : Eigen::Vector3d::Zero());
    nlohmann::json rows = nlohmann::json::array();
    for (int r = 0; r < 3; ++r) {
      rows.push_back(
          {image.world_from_cam(r, 0), image.world_from_cam(r, 1), image.world_from_cam(r, 2)});
    }
    images.push_back({{"file", image.file},
                      {"platform", is_mms ? "mms" : "aerial"},
                      {"registered", true},
                      {"center", {c.x(), c.y(), c.z()}},
                      {"world_from_cam", rows}});
  }
  return {{"format", "citymesh-sfm-step/1"}, {"step", "final"}, {"images", images}};
}

class EvaluateTest : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() /
            ("citymesh_evaluate_test_" + std::to_string(::getpid()) + "_" +
             ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(root_);
    dataset_ = root_ / "dataset";
    result_ = root_ / "result";
    out_ = root_ / "out";
    fs::create_directories(dataset_ / "reference");
    fs::create_directories(result_ / "sfm" / "steps");
    fs::create_directories(out_);
    block_ = TestBlock();
    WriteJson(dataset_ / "block.json", api::ToJson(block_));
    const std::vector<Eigen::Vector3d> reference = Reference();
    std::vector<dense::PlyColumn> columns = {{"x", dense::PlyType::kFloat64, {}},
                                             {"y", dense::PlyType::kFloat64, {}},
                                             {"z", dense::PlyType::kFloat64, {}}};
    for (const Eigen::Vector3d& p : reference) {
      for (int k = 0; k < 3; ++k) columns[k].values.push_back(p[k]);
    }
    ASSERT_TRUE(dense::WritePly(dataset_ / "reference" / "lidar.ply", columns).ok());
    ASSERT_TRUE(dense::WriteMeshPly(result_ / "mesh.ply", Scene()).ok());
    WriteJson(result_ / "sfm" / "origin.json",
              {{"crs", "EPSG:2326"}, {"origin", {kOrigin.x(), kOrigin.y(), kOrigin.z()}}});
    WriteJson(result_ / "sfm.json",
              {{"images_by_platform", {{"aerial", 1}, {"mms", 1}}},
               {"registered_by_platform", {{"aerial", 1}, {"mms", 1}}},
               {"reprojection_rmse_px", 0.42},
               {"reprojection_rmse_px_by_platform", {{"aerial", 0.4}, {"mms", 0.45}}},
               {"points", 1234},
               {"cross_links", 56},
               {"check",
                {{"points", 1},
                 {"rmse_3d_m", 0.05},
                 {"rmse_horizontal_m", 0.05},
                 {"rmse_vertical_m", 0.0}}},
               {"check_points",
                {{{"id", "C1"},
                  {"observations", 3},
                  {"estimated", true},
                  {"d_xyz_m", {0.03, 0.04, 0.0}}}}},
               {"control",
                {{"points", 1},
                 {"rmse_3d_m", 0.01},
                 {"rmse_horizontal_m", 0.01},
                 {"rmse_vertical_m", 0.0}}},
               {"resources", {{"seconds", 12.5}, {"cpu_seconds", 20.0}, {"peak_rss_mb", 300.0}}}});
    WriteJson(result_ / "dense_0.json",
              {{"resources", {{"seconds", 4.0}, {"peak_rss_mb", 100.0}}}});
    WriteJson(result_ / "dense_1.json",
              {{"resources", {{"seconds", 6.0}, {"peak_rss_mb", 150.0}}}});
    WriteJson(result_ / "mesh.json", {{"faces", 12}});  // no resources: left out
    // Adjusted poses: the MMS camera 0.1 m off its true (= block) centre.
    WriteJson(result_ / "sfm" / "steps" / "final.json",
              StepJson(block_, Eigen::Vector3d(0.1, 0, 0)));
    nlohmann::json block_json = api::ToJson(block_);
    WriteJson(dataset_ / "truth" / "cameras.json", {{"format", "citymesh-truth-cameras/1"},
                                                    {"crs", "EPSG:2326"},
                                                    {"sensors", block_json["sensors"]},
                                                    {"images", block_json["images"]}});
    dense::TriangleMesh truth = Scene();
    for (Eigen::Vector3d& v : truth.vertices) v += kOrigin;
    ASSERT_TRUE(dense::WriteMeshPly(dataset_ / "truth" / "mesh.ply", truth, true).ok());
  }
  void TearDown() override { fs::remove_all(root_); }

  EvaluateInputs Inputs(bool with_truth = true) const {
    EvaluateInputs inputs;
    inputs.block = &block_;
    inputs.dataset_dir = dataset_;
    inputs.result_dir = result_;
    if (with_truth) inputs.truth_dir = dataset_ / "truth";
    inputs.output_dir = out_;
    inputs.job = "job_1";
    return inputs;
  }

  fs::path root_, dataset_, result_, out_;
  api::Block block_;
};

const nlohmann::json& Region(const nlohmann::json& report, const std::string& name) {
  for (const nlohmann::json& r : report["mesh"]["regions"]) {
    if (r["name"] == name) return r;
  }
  static const nlohmann::json none;
  ADD_FAILURE() << "no region " << name;
  return none;
}

TEST_F(EvaluateTest, MeasuresEveryRegionAgainstKnownDistances) {
  RecordingProgress progress;
  absl::StatusOr<EvaluateSummary> summary = RunEvaluate({}, Inputs(), progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  const nlohmann::json& report = summary->report;
  EXPECT_EQ(summary->reference_points, 310);
  const nlohmann::json& ground = Region(report, "ground")["cmd"];
  EXPECT_EQ(ground["count"], 200);
  EXPECT_NEAR(ground["mean_m"].get<double>(), 0.1, 1e-9);
  EXPECT_NEAR(ground["p90_m"].get<double>(), 0.1, 1e-9);
  const nlohmann::json& wall = Region(report, "wall")["cmd"];
  EXPECT_EQ(wall["count"], 100);
  EXPECT_NEAR(wall["mean_m"].get<double>(), 0.3, 1e-9);
  EXPECT_NEAR(wall["rmse_m"].get<double>(), 0.3, 1e-9);
  const nlohmann::json& high = Region(report, "high")["cmd"];
  EXPECT_NEAR(high["median_m"].get<double>(), 2.0, 1e-9);
  EXPECT_EQ(high["above_histogram"], 10);
  EXPECT_EQ(Region(report, "empty")["cmd"]["count"], 0);
  const nlohmann::json& overall = report["mesh"]["overall"];
  EXPECT_NEAR(overall["mean_m"].get<double>(), (200 * 0.1 + 100 * 0.3 + 10 * 2.0) / 310, 1e-9);
  // Histogram 0..1 m in 20 bins: 0.1 m falls in bin 2, 0.3 m in bin 6.
  EXPECT_EQ(overall["histogram"][2], 200);
  EXPECT_EQ(overall["histogram"][6], 100);

  // SfM section from sfm.json; truth: the MMS centre 0.1 m off, the aerial one exact.
  EXPECT_EQ(report["sfm"]["images"]["mms"]["registered"], 1);
  EXPECT_NEAR(report["sfm"]["check_points"]["rmse_m"].get<double>(), 0.05, 1e-12);
  EXPECT_NEAR(report["sfm"]["check_points"]["points"][0]["horizontal_m"].get<double>(), 0.05,
              1e-12);
  EXPECT_NEAR(report["sfm"]["truth"]["mms"]["center_rmse_m"].get<double>(), 0.1, 1e-6);
  EXPECT_NEAR(report["sfm"]["truth"]["aerial"]["center_rmse_m"].get<double>(), 0.0, 1e-6);
  EXPECT_EQ(report["sfm"]["truth_aligned_by_similarity"], false);
  // The mesh is the truth: zero vertex error, area ratio 1.
  EXPECT_NEAR(report["mesh"]["truth"]["vertex_p90_m"].get<double>(), 0.0, 1e-9);
  EXPECT_NEAR(report["mesh"]["truth"]["area_ratio"].get<double>(), 1.0, 1e-9);

  // Stages: sfm from its summary, dense summed over its two tasks, mesh without resources left
  // out, evaluate measured itself.
  std::map<std::string, nlohmann::json> stages;
  for (const nlohmann::json& s : report["stages"]) stages[s["name"]] = s;
  EXPECT_NEAR(stages["sfm"]["seconds"].get<double>(), 12.5, 1e-12);
  EXPECT_EQ(stages["dense"]["tasks"], 2);
  EXPECT_NEAR(stages["dense"]["seconds"].get<double>(), 10.0, 1e-12);
  EXPECT_NEAR(stages["dense"]["peak_rss_mb"].get<double>(), 150.0, 1e-12);
  EXPECT_EQ(stages.count("mesh"), 0u);
  ASSERT_EQ(stages.count("evaluate"), 1u);
  EXPECT_GT(stages["evaluate"]["peak_rss_mb"].get<double>(), 1.0);

  EXPECT_TRUE(api::ValidateAgainstSchema("report", report).ok());
  absl::StatusOr<nlohmann::json> written = core::ReadJsonFile(out_ / "report.json");
  ASSERT_TRUE(written.ok());
  EXPECT_EQ(*written, report);
  EXPECT_FALSE(progress.entries().empty());
}

TEST_F(EvaluateTest, WritesTheColourRampedCloudAsPlyAndGlb) {
  RecordingProgress progress;
  ASSERT_TRUE(RunEvaluate({}, Inputs(false), progress).ok());
  absl::StatusOr<dense::PlyTable> ply = dense::ReadPly(out_ / "cmd.ply");
  ASSERT_TRUE(ply.ok()) << ply.status();
  ASSERT_EQ(ply->num_vertices, 310u);
  // Local frame: the first ground point at (-18, -15, 0.1); 0.1 m of 1 m on the ramp is blue-cyan.
  EXPECT_NEAR(ply->vertex.at("x")[0], -18.0, 1e-5);
  EXPECT_NEAR(ply->vertex.at("distance")[0], 0.1, 1e-6);
  EXPECT_EQ(ply->vertex.at("blue")[0], 255);
  EXPECT_EQ(ply->vertex.at("red")[0], 0);
  EXPECT_EQ(ply->vertex.at("red")[305], 255);  // 2 m: red
  EXPECT_EQ(ply->vertex.at("green")[305], 0);

  std::ifstream in(out_ / "cmd.glb", std::ios::binary);
  const std::vector<char> glb((std::istreambuf_iterator<char>(in)), {});
  ASSERT_GT(glb.size(), 20u);
  uint32_t magic, json_length;
  std::memcpy(&magic, glb.data(), 4);
  std::memcpy(&json_length, glb.data() + 12, 4);
  EXPECT_EQ(magic, 0x46546C67u);
  const nlohmann::json json = nlohmann::json::parse(std::string(glb.data() + 20, json_length));
  EXPECT_EQ(json["meshes"][0]["primitives"][0]["mode"], 0);  // POINTS
  EXPECT_EQ(json["accessors"][0]["count"], 310);
  // glTF y-up: local (x, y, z) → (x, z, −y); first point (-18, 0.1, 15).
  float first[3];
  std::memcpy(first, glb.data() + 20 + json_length + 8, 12);
  EXPECT_FLOAT_EQ(first[0], -18.0f);
  EXPECT_FLOAT_EQ(first[1], 0.1f);
  EXPECT_FLOAT_EQ(first[2], 15.0f);
  EXPECT_EQ(json["asset"]["extras"]["origin"][0], kOrigin.x());
}

// The Khronos validator (npm gltf-validator) accepts cmd.glb with neither error nor warning.
TEST_F(EvaluateTest, GlbPassesTheKhronosValidator) {
  const char* src = std::getenv("CITYMESH_SOURCE_DIR");
  const std::string modules = src ? std::string(src) + "/tools/node_modules" : "";
  if (src == nullptr || !fs::exists(modules + "/gltf-validator") ||
      std::system("node --version > /dev/null 2>&1") != 0) {
    GTEST_SKIP() << "node or npm gltf-validator not installed (deploy/install-deps.sh)";
  }
  RecordingProgress progress;
  ASSERT_TRUE(RunEvaluate({}, Inputs(false), progress).ok());
  const std::string cmd = "node " + std::string(src) + "/worker/export/validate_gltf.js " +
                          modules + " " + (out_ / "cmd.glb").string() + " > " +
                          (out_ / "validator.txt").string() + " 2>&1";
  const int rc = std::system(cmd.c_str());
  std::ifstream in(out_ / "validator.txt");
  const std::string text((std::istreambuf_iterator<char>(in)), {});
  EXPECT_EQ(rc, 0) << text;
  EXPECT_NE(text.find("\"errors\":0"), std::string::npos) << text;
  EXPECT_NE(text.find("\"warnings\":0"), std::string::npos) << text;
}

TEST_F(EvaluateTest, HtmlIsSelfContainedWithFourPlots) {
  RecordingProgress progress;
  absl::StatusOr<EvaluateSummary> summary = RunEvaluate({}, Inputs(), progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  std::ifstream in(out_ / "report.html");
  const std::string html((std::istreambuf_iterator<char>(in)), {});
  EXPECT_EQ(html.find("http://"), std::string::npos);
  EXPECT_EQ(html.find("https://"), std::string::npos);
  // (std::regex recurses per character and overflows the stack on base64 this long.)
  const std::string prefix = "src=\"data:image/png;base64,";
  int images = 0;
  for (size_t at = html.find("<img "); at != std::string::npos; at = html.find("<img ", at + 1)) {
    ++images;
    const size_t data = html.find(prefix, at);
    ASSERT_NE(data, std::string::npos);
    const size_t end = html.find('"', data + prefix.size());
    const std::string base64 = html.substr(data + prefix.size(), end - data - prefix.size());
    EXPECT_GT(base64.size(), 1000u);
    EXPECT_EQ(base64.find_first_not_of(
                  "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/="),
              std::string::npos);
  }
  EXPECT_EQ(images, 4);  // histogram, region bars, from above, from the street
  EXPECT_EQ(summary->report["mesh"]["street_view_image"], "images/car/1.jpg");
  EXPECT_NE(html.find("<td>wall</td><td>100</td><td>0.300</td>"), std::string::npos);
}

// report.html in headless Chromium (Playwright): every image decodes, and the screenshot shows
// the page. Skipped when Chromium, node or playwright-core is missing.
TEST_F(EvaluateTest, HtmlRendersInHeadlessChromium) {
  const char* src = std::getenv("CITYMESH_SOURCE_DIR");
  const std::string modules = src ? std::string(src) + "/tools/node_modules" : "";
  if (src == nullptr || !fs::exists(modules + "/playwright-core") ||
      !fs::exists("/usr/bin/chromium") || std::system("node --version > /dev/null 2>&1") != 0) {
    GTEST_SKIP() << "chromium, node or npm playwright-core not installed (deploy/install-deps.sh)";
  }
  RecordingProgress progress;
  ASSERT_TRUE(RunEvaluate({}, Inputs(), progress).ok());
  const fs::path shot = out_ / "report.png";
  const std::string cmd = "node " + std::string(src) + "/worker/evaluate/render_report.mjs " +
                          modules + " " + (out_ / "report.html").string() + " " + shot.string() +
                          " > " + (out_ / "browser.txt").string() + " 2>&1";
  const int rc = std::system(cmd.c_str());
  std::ifstream in(out_ / "browser.txt");
  const std::string text((std::istreambuf_iterator<char>(in)), {});
  ASSERT_EQ(rc, 0) << text;
  const nlohmann::json result = nlohmann::json::parse(text.substr(text.rfind('{')));
  EXPECT_EQ(result["images"], 4) << text;
  EXPECT_EQ(result["loaded"], 4) << text;
  const cv::Mat png = cv::imread(shot.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(png.empty());
  EXPECT_GT(png.rows, 1000);  // full page: tables and four plots
  cv::Scalar mean, stddev;
  cv::meanStdDev(png, mean, stddev);
  EXPECT_GT(stddev[0], 10.0);  // not a blank page
}

TEST_F(EvaluateTest, ErrorsNameTheFileOrField) {
  RecordingProgress progress;
  EvaluateOptions bad;
  bad.histogram_bins = 0;
  absl::StatusOr<EvaluateSummary> s = RunEvaluate(bad, Inputs(), progress);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("histogram_bins"), std::string::npos);

  fs::remove(result_ / "mesh.ply");
  s = RunEvaluate({}, Inputs(), progress);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("mesh.ply"), std::string::npos) << s.status();

  ASSERT_TRUE(dense::WriteMeshPly(result_ / "mesh.ply", Scene()).ok());
  block_.reference->file = "reference/lidar.xyz";
  s = RunEvaluate({}, Inputs(), progress);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("lidar.xyz"), std::string::npos) << s.status();
}

TEST_F(EvaluateTest, ABlockWithoutReferenceStillGetsItsReport) {
  // Most survey blocks come without LiDAR: the job must not fail at its last stage for that.
  RecordingProgress progress;
  block_.reference.reset();
  absl::StatusOr<EvaluateSummary> s = RunEvaluate({}, Inputs(), progress);
  ASSERT_TRUE(s.ok()) << s.status();
  const nlohmann::json& report = s->report;
  EXPECT_TRUE(report["mesh"]["regions"].empty());
  EXPECT_FALSE(report["mesh"].contains("overall"));
  EXPECT_TRUE(report["sfm"].contains("images"));
  EXPECT_FALSE(fs::exists(out_ / "cmd.ply"));
  EXPECT_TRUE(fs::exists(out_ / "report.json"));
  EXPECT_TRUE(fs::exists(out_ / "report.html"));
}

TEST(ReportSchema, RejectsWhatTheIssueForbids) {
  nlohmann::json report = {{"format", "citymesh-report/1"}};
  EXPECT_FALSE(api::ValidateAgainstSchema("report", report).ok());  // sfm, mesh, stages required
  report["sfm"] = {{"images", {{"aerial", {{"total", 2}, {"registered", 2}}}}},
                   {"reprojection_rmse_px", 0.4},
                   {"check_points", {{"count", 0}, {"rmse_m", 0.0}}}};
  report["mesh"] = {
      {"regions",
       {{{"name", "alley"},
         {"cmd",
          {{"count", 3}, {"mean_m", 0.1}, {"median_m", 0.1}, {"rmse_m", 0.1}, {"p90_m", 0.1}}}}}}};
  report["stages"] = {{{"name", "sfm"}, {"seconds", 1.0}, {"peak_rss_mb", 10.0}}};
  EXPECT_TRUE(api::ValidateAgainstSchema("report", report).ok())
      << api::ValidateAgainstSchema("report", report);
  report["mesh"]["regions"][0]["cmd"]["mean_m"] = -0.1;
  EXPECT_FALSE(api::ValidateAgainstSchema("report", report).ok());
  report["mesh"]["regions"][0]["cmd"]["mean_m"] = 0.1;
  report["mesh"]["regions"][0]["cmd"].erase("p90_m");
  EXPECT_FALSE(api::ValidateAgainstSchema("report", report).ok());
}

// A LAS 1.2 file, point format 0 (20-byte records), written by hand after the ASPRS spec.
TEST(ReferenceCloud, ReadsLasWithScaleAndOffset) {
  const fs::path path =
      fs::temp_directory_path() / ("citymesh_ref_" + std::to_string(::getpid()) + ".las");
  std::vector<char> header(227, 0);
  std::memcpy(header.data(), "LASF", 4);
  header[24] = 1;
  header[25] = 2;
  const auto put = [&header](size_t at, const auto& v) {
    std::memcpy(header.data() + at, &v, sizeof v);
  };
  put(94, uint16_t{227});
  put(96, uint32_t{227});
  header[104] = 0;
  put(105, uint16_t{20});
  put(107, uint32_t{2});
  put(131, 0.001);
  put(139, 0.001);
  put(147, 0.01);
  put(155, 840000.0);
  put(163, 820000.0);
  put(171, 0.0);
  // Records of format 0 are 20 bytes: X Y Z, then intensity, flags, class... (not read).
  {
    std::ofstream out(path, std::ios::binary);
    out.write(header.data(), header.size());
    const int32_t records[2][3] = {{1234, -5678, 910}, {0, 1, -1}};
    for (const auto& r : records) {
      out.write(reinterpret_cast<const char*>(r), 12);
      const char rest[8] = {7, 0, 0, 0, 2, 0, 0, 0};
      out.write(rest, 8);
    }
  }
  absl::StatusOr<std::vector<Eigen::Vector3d>> points = ReadReferenceCloud(path);
  ASSERT_TRUE(points.ok()) << points.status();
  ASSERT_EQ(points->size(), 2u);
  EXPECT_NEAR((*points)[0].x(), 840001.234, 1e-6);
  EXPECT_NEAR((*points)[0].y(), 819994.322, 1e-6);
  EXPECT_NEAR((*points)[0].z(), 9.10, 1e-9);
  EXPECT_NEAR((*points)[1].z(), -0.01, 1e-9);

  // Truncated: the header promises 3 points.
  header[107] = 3;
  {
    std::fstream f(path, std::ios::binary | std::ios::in | std::ios::out);
    f.seekp(107);
    f.write(header.data() + 107, 1);
  }
  points = ReadReferenceCloud(path);
  ASSERT_FALSE(points.ok());
  EXPECT_NE(points.status().message().find("truncated"), std::string::npos) << points.status();
  EXPECT_NE(points.status().message().find(path.string()), std::string::npos);
  fs::remove(path);
}

TEST(ColourRamp, BlueToRed) {
  EXPECT_EQ(DistanceColour(0.0, 1.0), (std::array<uint8_t, 3>{0, 0, 255}));
  EXPECT_EQ(DistanceColour(0.5, 1.0), (std::array<uint8_t, 3>{0, 255, 0}));
  EXPECT_EQ(DistanceColour(1.0, 1.0), (std::array<uint8_t, 3>{255, 0, 0}));
  EXPECT_EQ(DistanceColour(7.0, 1.0), (std::array<uint8_t, 3>{255, 0, 0}));
  EXPECT_EQ(DistanceColour(0.25, 1.0), (std::array<uint8_t, 3>{0, 255, 255}));
}

}  // namespace
}  // namespace citymesh::evaluate
