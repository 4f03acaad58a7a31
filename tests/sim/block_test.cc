// Checks the `tiny` block against its own truth: GCPs, reference LiDAR vs images, platform masks,
// moving objects, and the visibility of the covered alley end (issue 3, "Must show").
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <set>

#include "tests/sim/moving.h"
#include "tests/sim/render.h"
#include "tests/sim/sim_test_util.h"
#include "tests/sim/simulate.h"

namespace citymesh::sim::testing {
namespace {

class TinyBlock : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new fs::path(GenerateTiny("block", 7));
    origin_ = LocalOrigin(*dir_);
    truth_ = new std::vector<FileCamera>(ReadCameras(*dir_ / "truth" / "cameras.json", origin_));
    scene_ = new Scene(BuildScene(PresetSceneConfig("tiny"), BlockSeed(*dir_)));
    tracer_ = new Tracer(*scene_);
  }
  static void TearDownTestSuite() {
    delete tracer_;
    delete scene_;
    delete truth_;
    std::error_code ec;
    fs::remove_all(dir_->parent_path(), ec);
    delete dir_;
  }
  static const FileCamera& Truth(const std::string& file) {
    for (const FileCamera& c : *truth_)
      if (c.file == file) return c;
    throw std::runtime_error("no truth camera for " + file);
  }
  static cv::Mat Mask(const std::string& sensor) {
    return cv::imread((*dir_ / "masks" / (sensor + ".png")).string(), cv::IMREAD_GRAYSCALE);
  }
  static cv::Mat Moving(const std::string& file) {
    const std::string stem = file.substr(7, file.size() - 11);  // images/<stem>.jpg
    return cv::imread((*dir_ / "truth" / "moving" / (stem + ".png")).string(),
                      cv::IMREAD_GRAYSCALE);
  }

  static fs::path* dir_;
  static Vec3 origin_;
  static std::vector<FileCamera>* truth_;
  static Scene* scene_;
  static Tracer* tracer_;
};
fs::path* TinyBlock::dir_ = nullptr;
Vec3 TinyBlock::origin_ = Vec3::Zero();
std::vector<FileCamera>* TinyBlock::truth_ = nullptr;
Scene* TinyBlock::scene_ = nullptr;
Tracer* TinyBlock::tracer_ = nullptr;

TEST_F(TinyBlock, HasTheExpectedContent) {
  const nlohmann::json b = ReadJson(*dir_ / "block.json");
  EXPECT_EQ(b.at("format"), "citymesh-block/1");
  EXPECT_EQ(b.at("crs"), "EPSG:2326");
  std::map<std::string, int> per_platform;
  for (const FileCamera& c : *truth_) ++per_platform[c.platform];
  EXPECT_GE(per_platform["aerial"], 20);
  EXPECT_GE(per_platform["mms"], 40);
  EXPECT_GE(per_platform["backpack"], 40);
  for (const auto& im : b.at("images")) {
    ASSERT_TRUE(fs::exists(*dir_ / im.at("file").get<std::string>())) << im.at("file");
    const Vec3 c(im["center"][0], im["center"][1], im["center"][2]);
    EXPECT_NEAR(c.x(), 840000.0, 1000.0);
    EXPECT_NEAR(c.y(), 820000.0, 1000.0);
  }
  for (const char* f : {"reference/lidar.ply", "truth/mesh.ply", "truth/regions.json",
                        "truth/planes.json", "truth/gsd.json", "truth/gcps.json", "README.md"})
    EXPECT_TRUE(fs::exists(*dir_ / f)) << f;
  std::set<std::string> regions;
  for (const auto& r : b.at("regions")) regions.insert(r.at("name"));
  for (const char* r : {"alley", "alley_covered", "facade", "tall_building_base", "traffic_signs"})
    EXPECT_TRUE(regions.count(r)) << r;
  // The initial EO is perturbed, and more for terrestrial platforms than for the UAV.
  const std::vector<FileCamera> initial = ReadCameras(*dir_ / "block.json", origin_);
  std::map<std::string, double> max_err;
  for (size_t i = 0; i < initial.size(); ++i) {
    const double e = (initial[i].camera.pose.center - (*truth_)[i].camera.pose.center).norm();
    max_err[initial[i].platform] = std::max(max_err[initial[i].platform], e);
  }
  EXPECT_GT(max_err["aerial"], 0.01);
  EXPECT_LT(max_err["aerial"], 0.6);
  EXPECT_GT(max_err["mms"], 0.2);
  EXPECT_GT(max_err["backpack"], 0.5);
}

TEST_F(TinyBlock, GcpObservationsReprojectThroughTrueCamerasWithinTheirNoise) {
  const nlohmann::json b = ReadJson(*dir_ / "block.json");
  const nlohmann::json truth = ReadJson(*dir_ / "truth" / "gcps.json");
  std::map<std::string, Vec3> true_xyz;
  std::map<std::string, double> size;
  for (const auto& g : truth.at("gcps")) {
    true_xyz[g.at("id")] = Vec3(g["xyz"][0], g["xyz"][1], g["xyz"][2]) - origin_;
    size[g.at("id")] = g.at("size_m");
  }
  double sum2 = 0;
  int n = 0, checks = 0, controls = 0, pattern_tested = 0, pattern_ok = 0;
  std::set<std::string> platforms;
  for (const auto& g : b.at("gcps")) {
    const Vec3 x = true_xyz.at(g.at("id"));
    const Vec3 surveyed = Vec3(g["xyz"][0], g["xyz"][1], g["xyz"][2]) - origin_;
    EXPECT_LT((surveyed - x).norm(), 0.06) << "surveyed coordinates have sigma 1 cm";
    for (const auto& o : g.at("observations")) {
      const FileCamera& cam = Truth(o.at("image"));
      const auto uv = cam.camera.Project(x);
      ASSERT_TRUE(uv.has_value());
      const Vec2 r = Vec2(o.at("u").get<double>(), o.at("v").get<double>()) - *uv;
      EXPECT_LT(r.cwiseAbs().maxCoeff(), 5 * 0.3) << g.at("id") << " in " << o.at("image");
      sum2 += r.squaredNorm();
      n += 2;
      (g.at("role") == "check" ? checks : controls)++;
      platforms.insert(cam.platform);
      // The target is really in the image: a 2x2 checker around the observation. Sample the
      // four quadrant centres (targets lie flat, axes x and y) where they are a few pixels
      // apart in the image.
      const double q = 0.25 * size.at(g.at("id"));
      std::optional<Vec2> p[4];
      const double su[4] = {1, -1, 1, -1}, sv[4] = {1, -1, -1, 1};
      double min_sep = 1e9;
      for (int k = 0; k < 4; ++k) {
        p[k] = cam.camera.Project(x + Vec3(su[k] * q, sv[k] * q, 0));
        if (!p[k] || !cam.camera.InImage(*p[k]))
          min_sep = 0;
        else
          min_sep = std::min(min_sep, (*p[k] - *uv).norm());
      }
      if (min_sep >= 2.5) {
        const cv::Mat img =
            cv::imread((*dir_ / o.at("image").get<std::string>()).string(), cv::IMREAD_GRAYSCALE);
        auto at = [&](const Vec2& a) {
          return static_cast<double>(
              img.at<uint8_t>(static_cast<int>(a.y()), static_cast<int>(a.x())));
        };
        const double saddle = at(*p[0]) + at(*p[1]) - at(*p[2]) - at(*p[3]);
        ++pattern_tested;
        if (saddle > 80) ++pattern_ok;
      }
    }
  }
  ASSERT_GE(n / 2, 15);
  const double rms = std::sqrt(sum2 / n);
  EXPECT_GT(rms, 0.15);
  EXPECT_LT(rms, 0.45);
  EXPECT_GT(checks, 0);
  EXPECT_GT(controls, 0);
  EXPECT_TRUE(platforms.count("aerial"));
  EXPECT_TRUE(platforms.count("mms") || platforms.count("backpack"));
  ASSERT_GE(pattern_tested, 3);
  EXPECT_GE(pattern_ok, 0.8 * pattern_tested) << pattern_ok << "/" << pattern_tested;
}

struct LidarPly {
  std::vector<Vec3> points;  // block coordinates
};

LidarPly ReadLidar(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::string line;
  size_t n = 0;
  while (std::getline(f, line) && line != "end_header")
    if (line.rfind("element vertex ", 0) == 0) n = std::stoul(line.substr(15));
  LidarPly out;
  std::vector<char> rec(29);
  for (size_t i = 0; i < n; ++i) {
    f.read(rec.data(), 29);
    double xyz[3];
    std::memcpy(xyz, rec.data(), 24);
    out.points.emplace_back(xyz[0], xyz[1], xyz[2]);
  }
  return out;
}

TEST_F(TinyBlock, ReferenceLidarLooksTheSameInImagesThatSeeIt) {
  const LidarPly lidar = ReadLidar(*dir_ / "reference" / "lidar.ply");
  ASSERT_GT(lidar.points.size(), 50000u);
  // Consecutive images of one sensor; the point must be visible, unmasked and not covered by a
  // moving object in both, at similar scale; only textured patches count.
  std::map<std::string, std::vector<int>> by_sensor;
  for (size_t i = 0; i < truth_->size(); ++i)
    by_sensor[(*truth_)[i].sensor].push_back(static_cast<int>(i));
  std::map<int, cv::Mat> gray, moving;
  std::map<std::string, cv::Mat> masks;
  auto image = [&](int i) -> const cv::Mat& {
    if (!gray.count(i)) {
      gray[i] = cv::imread((*dir_ / (*truth_)[i].file).string(), cv::IMREAD_GRAYSCALE);
      moving[i] = Moving((*truth_)[i].file);
    }
    return gray[i];
  };
  auto visible = [&](int i, const Vec3& x, Vec2* uv_out) {
    const Camera& cam = (*truth_)[i].camera;
    const auto uv = cam.Project(x);
    if (!uv || !cam.InImage(*uv, 6)) return false;
    const Vec3 to = x - cam.pose.center;
    const double dist = to.norm();
    if (dist > 40) return false;
    if (tracer_->Intersect(cam.pose.center, to / dist, 0.f, static_cast<float>(dist - 0.05)).valid)
      return false;
    const std::string& sensor = (*truth_)[i].sensor;
    if (!masks.count(sensor)) masks[sensor] = Mask(sensor);
    const int px = static_cast<int>(uv->x()), py = static_cast<int>(uv->y());
    image(i);
    if (masks[sensor].at<uint8_t>(py, px) == 0 || moving[i].at<uint8_t>(py, px) != 0) return false;
    *uv_out = *uv;
    return true;
  };
  auto patch = [&](const cv::Mat& img, const Vec2& uv) {
    cv::Mat p;
    // getRectSubPix centres use pixel-centre coordinates: pixel (i, j) has its centre at
    // (i + 0.5, j + 0.5) in the block convention.
    cv::getRectSubPix(img, cv::Size(7, 7), cv::Point2f(uv.x() - 0.5, uv.y() - 0.5), p, CV_32F);
    return p;
  };
  std::vector<double> ncc;
  const size_t step = std::max<size_t>(1, lidar.points.size() / 6000);
  for (size_t k = 0; k < lidar.points.size(); k += step) {
    const Vec3 x = lidar.points[k] - origin_;
    for (const auto& [sensor, shots] : by_sensor) {
      if ((*truth_)[shots[0]].platform == "aerial") continue;
      for (size_t j = 0; j + 1 < shots.size(); ++j) {
        Vec2 a, b;
        const int ia = shots[j], ib = shots[j + 1];
        if (!visible(ia, x, &a) || !visible(ib, x, &b)) continue;
        const Camera& ca = (*truth_)[ia].camera;
        const Camera& cb = (*truth_)[ib].camera;
        const double ra = ca.Depth(x) / ca.k.fx, rb = cb.Depth(x) / cb.k.fx;
        if (ra / rb < 0.8 || ra / rb > 1.25) continue;
        // Views of the point from directions within 15°, as a matcher would pair them.
        const double cosang =
            (x - ca.pose.center).normalized().dot((x - cb.pose.center).normalized());
        if (cosang < std::cos(Deg2Rad(15))) continue;
        cv::Mat pa = patch(image(ia), a), pb = patch(image(ib), b);
        cv::Scalar ma, sa, mb, sb;
        cv::meanStdDev(pa, ma, sa);
        cv::meanStdDev(pb, mb, sb);
        if (sa[0] < 12 || sb[0] < 12) continue;  // textured surfaces only
        const double c = cv::sum((pa - ma[0]).mul(pb - mb[0]))[0] / (49.0 * sa[0] * sb[0]);
        ncc.push_back(c);
        break;  // one pair per point and sensor
      }
    }
  }
  ASSERT_GE(ncc.size(), 100u);
  std::nth_element(ncc.begin(), ncc.begin() + ncc.size() / 2, ncc.end());
  const double median = ncc[ncc.size() / 2];
  RecordProperty("median_ncc", std::to_string(median));
  EXPECT_GE(median, 0.8) << "over " << ncc.size() << " patch pairs";
}

TEST_F(TinyBlock, PlatformMasksCoverTheRigPixels) {
  const Preset preset = MakePreset("tiny", *scene_);
  const Survey survey =
      PlanSurvey(*scene_, preset.aerial, preset.mms, preset.backpack, BlockSeed(*dir_));
  ASSERT_EQ(survey.shots.size(), truth_->size());
  std::map<std::string, double> masked_fraction;
  std::map<std::string, int> checked;
  for (size_t i = 0; i < survey.shots.size(); ++i) {
    const Shot& shot = survey.shots[i];
    const Sensor& sensor = survey.sensors[shot.sensor];
    // The written truth is the camera the simulator rendered with.
    EXPECT_LT(((*truth_)[i].camera.pose.center - shot.camera.pose.center).norm(), 1e-3);
    const cv::Mat mask = Mask(sensor.id);
    ASSERT_FALSE(mask.empty()) << sensor.id;
    ASSERT_EQ(mask.cols, sensor.k.width);
    ASSERT_EQ(mask.rows, sensor.k.height);
    masked_fraction[sensor.id] = 1.0 - cv::countNonZero(mask) / static_cast<double>(mask.total());
    // The rig is fixed relative to its cameras: two stations per sensor suffice.
    if (checked[sensor.id]++ >= 2 && i + 5 < survey.shots.size()) continue;
    DynamicSet rig;
    AddRigBody(survey.stations[shot.station], &rig);
    if (rig.mesh.faces.empty()) continue;
    const Tracer::Dynamic dyn(*tracer_, rig);
    Camera cam = (*truth_)[i].camera;
    const cv::Mat cover = RenderCoverage(*tracer_, dyn, cam, DynamicKind::kRig, 4);
    cv::Mat leak;
    cv::bitwise_and(cover, mask, leak);
    std::vector<cv::Point> leaked;
    cv::findNonZero(leak, leaked);
    EXPECT_TRUE(leaked.empty()) << leaked.size() << " rig pixels not masked in " << shot.file
                                << ", first at " << leaked[0].x << "," << leaked[0].y;
  }
  EXPECT_GT(masked_fraction["mms-front"], 0.01);
  EXPECT_GT(masked_fraction["mms-rear"], 0.01);
  EXPECT_GT(masked_fraction["backpack-front"], 0.005);
  EXPECT_EQ(masked_fraction["uav-nadir"], 0.0);
  for (const auto& [id, f] : masked_fraction) EXPECT_LT(f, 0.4) << id;
}

TEST_F(TinyBlock, MovingObjectsOccupyDifferentPixelsInConsecutiveImages) {
  std::map<std::string, std::vector<int>> by_sensor;
  for (size_t i = 0; i < truth_->size(); ++i)
    by_sensor[(*truth_)[i].sensor].push_back(static_cast<int>(i));
  int pairs = 0, identical = 0;
  std::set<std::string> platforms;
  for (const auto& [sensor, shots] : by_sensor) {
    for (size_t j = 0; j + 1 < shots.size(); ++j) {
      const cv::Mat a = Moving((*truth_)[shots[j]].file), b = Moving((*truth_)[shots[j + 1]].file);
      ASSERT_FALSE(a.empty());
      if (cv::countNonZero(a) == 0 || cv::countNonZero(b) == 0) continue;
      ++pairs;
      platforms.insert((*truth_)[shots[j]].platform);
      cv::Mat x;
      cv::bitwise_xor(a, b, x);
      if (cv::countNonZero(x) == 0) ++identical;
      EXPECT_GT((*truth_)[shots[j + 1]].time_s, (*truth_)[shots[j]].time_s);
    }
  }
  EXPECT_GE(pairs, 10);
  EXPECT_EQ(identical, 0);
  EXPECT_TRUE(platforms.count("mms"));
}

TEST_F(TinyBlock, CoveredAlleyEndIsSeenByBackpackAndNoMmsImage) {
  const nlohmann::json b = ReadJson(*dir_ / "block.json");
  Box3 box;
  for (const auto& r : b.at("regions"))
    if (r.at("name") == "alley_covered") {
      box.min = Vec3(r["min"][0], r["min"][1], r["min"][2]) - origin_;
      box.max = Vec3(r["max"][0], r["max"][1], r["max"][2]) - origin_;
    }
  ASSERT_GT(box.max.x(), box.min.x());
  std::map<std::string, int> seeing;
  for (const FileCamera& c : *truth_) {
    int hits = 0;
    for (int y = 2; y < c.camera.k.height; y += 4)
      for (int x = 2; x < c.camera.k.width; x += 4) {
        const Vec3 d = c.camera.RayDirection(x + 0.5, y + 0.5);
        const Hit h = tracer_->Intersect(c.camera.pose.center, d, 0.f, 1e6f);
        if (h.valid && box.Contains(c.camera.pose.center + d * h.t)) ++hits;
      }
    if (hits >= 10) ++seeing[c.platform];
  }
  EXPECT_GE(seeing["backpack"], 2);
  EXPECT_EQ(seeing["mms"], 0);
  EXPECT_EQ(seeing["aerial"], 0);
}

}  // namespace
}  // namespace citymesh::sim::testing
