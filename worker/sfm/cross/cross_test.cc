#include "worker/sfm/cross/cross.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "worker/sfm/cross/dsm.h"

namespace citymesh::sfm::cross {
namespace {

// A street scene of analytic surfaces: ground z = 0 and one building box, textured with blobs of
// 0.4–2 m that both a 10 cm aerial camera and a 2 cm street camera resolve.
struct Scene {
  Eigen::Vector3d box_min{0, 10, 0}, box_max{24, 30, 15};
  cv::Mat texture;  // CV_32F, 10 cm per texel, 160 m square
  static constexpr double kTexelM = 0.1;

  Scene() {
    std::mt19937 rng(3);
    texture = cv::Mat::zeros(1600, 1600, CV_32F);
    for (double blob_m : {2.0, 0.8, 0.4}) {
      const int n = static_cast<int>(160 / blob_m);
      cv::Mat coarse(n, n, CV_32F);
      cv::randu(coarse, 0, 1);
      cv::Mat fine;
      cv::resize(coarse, fine, texture.size(), 0, 0, cv::INTER_CUBIC);
      texture += fine * (blob_m > 1 ? 60.0 : 50.0);
    }
  }

  double Texel(double u_m, double v_m) const {
    const double x = std::fmod(u_m / kTexelM + 800.0 + 16000.0, 1600.0);
    const double y = std::fmod(v_m / kTexelM + 800.0 + 16000.0, 1600.0);
    cv::Mat out;
    cv::getRectSubPix(texture, cv::Size(1, 1),
                      cv::Point2f(static_cast<float>(x), static_cast<float>(y)), out);
    return out.at<float>(0, 0);
  }

  // Grey value seen along a ray; `gain`/`offset` make the platforms' radiometry differ.
  double Shade(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double gain,
               double offset) const {
    double best_t = 1e18;
    int face = -1;  // 0 ground, 1 roof, 2 façade y = box_min.y, 3 façade x = box_max.x, 4 other
    if (d.z() < 0) {
      const double t = -o.z() / d.z();
      const Eigen::Vector3d p = o + t * d;
      const bool under_box =
          p.x() > box_min.x() && p.x() < box_max.x() && p.y() > box_min.y() && p.y() < box_max.y();
      if (!under_box) best_t = t, face = 0;
    }
    // Slab intersection with the box.
    double t0 = -1e18, t1 = 1e18;
    int axis_in = -1;
    for (int k = 0; k < 3; ++k) {
      if (std::abs(d[k]) < 1e-12) {
        if (o[k] < box_min[k] || o[k] > box_max[k]) t0 = 1e18;
        continue;
      }
      double a = (box_min[k] - o[k]) / d[k], b = (box_max[k] - o[k]) / d[k];
      if (a > b) std::swap(a, b);
      if (a > t0) t0 = a, axis_in = k;
      t1 = std::min(t1, b);
    }
    if (t0 <= t1 && t0 > 0 && t0 < best_t) {
      best_t = t0;
      const Eigen::Vector3d p = o + t0 * d;
      face = axis_in == 2 ? 1 : (axis_in == 1 && std::abs(p.y() - box_min.y()) < 1e-6) ? 2 : 4;
      if (axis_in == 0 && std::abs(p.x() - box_max.x()) < 1e-6) face = 3;
    }
    if (face < 0) return 200;  // sky
    const Eigen::Vector3d p = o + best_t * d;
    double v = 0;
    switch (face) {
      case 0:
        v = 0.8 * Texel(p.x(), p.y()) + 10;
        break;
      case 1:
        v = 0.9 * Texel(p.x() + 50, p.y() + 50) + 30;
        break;
      case 2:
        v = Texel(p.x() - 40, p.z() - 40);
        break;
      case 3:
        v = Texel(p.y() + 30, p.z() - 30);
        break;
      default:
        v = 0.7 * Texel(p.x() + p.y(), p.z() + 60) + 20;
        break;
    }
    return gain * v + offset;
  }

  // Every surface point visible from above the scene on a grid: the "sparse aerial cloud".
  std::vector<Eigen::Vector3d> AerialPoints(double spacing_m, double noise_m) const {
    std::mt19937 rng(5);
    std::normal_distribution<double> g(0, noise_m);
    std::vector<Eigen::Vector3d> out;
    auto add = [&](double x, double y, double z) {
      out.emplace_back(x + g(rng), y + g(rng), z + g(rng));
    };
    for (double x = -40; x <= 60; x += spacing_m) {
      for (double y = -40; y <= 60; y += spacing_m) {
        const bool on_roof =
            x > box_min.x() && x < box_max.x() && y > box_min.y() && y < box_max.y();
        add(x, y, on_roof ? box_max.z() : 0.0);
      }
    }
    for (double x = box_min.x(); x <= box_max.x(); x += spacing_m) {
      for (double z = 0; z <= box_max.z(); z += spacing_m) add(x, box_min.y(), z);
    }
    return out;
  }
};

Pose LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target) {
  Pose pose;
  pose.center = center;
  const Eigen::Vector3d z = (target - center).normalized();
  Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ());
  if (x.norm() < 1e-6) x = Eigen::Vector3d::UnitX();
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);  // image down = world down-ish
  pose.world_from_cam.col(0) = x;
  pose.world_from_cam.col(1) = y;
  pose.world_from_cam.col(2) = z;
  return pose;
}

cv::Mat Render(const Scene& scene, const Intrinsics& k, const Pose& pose, double gain,
               double offset) {
  cv::Mat image(k.height, k.width, CV_8U);
  for (int y = 0; y < k.height; ++y) {
    for (int x = 0; x < k.width; ++x) {
      double sum = 0;
      for (int s = 0; s < 4; ++s) {  // 2 × 2 supersampling, as a lens integrates
        const Eigen::Vector2d px(x + 0.25 + 0.5 * (s & 1), y + 0.25 + 0.5 * (s >> 1));
        sum += scene.Shade(pose.center, WorldRayFromPixel(k, pose, px), gain, offset);
      }
      image.at<uint8_t>(y, x) = cv::saturate_cast<uint8_t>(sum / 4);
    }
  }
  return image;
}

Intrinsics MakeIntrinsics(int w, int h, double f) {
  Intrinsics k;
  k.width = w;
  k.height = h;
  k.params[0] = k.params[1] = f;
  k.params[2] = w / 2.0;
  k.params[3] = h / 2.0;
  return k;
}

double RayDistance(const Pose& pa, const Intrinsics& ka, const Eigen::Vector2d& a, const Pose& pb,
                   const Intrinsics& kb, const Eigen::Vector2d& b) {
  return sfm::RayDistance(pa.center, WorldRayFromPixel(ka, pa, a), pb.center,
                          WorldRayFromPixel(kb, pb, b));
}

TEST(CrossMatchOptions, DefaultsAreValid) { EXPECT_TRUE(CrossMatchOptions().Check().ok()); }

TEST(CrossMatchOptions, NamesTheBadField) {
  CrossMatchOptions options;
  options.ratio = 1.5;
  const auto status = options.Check();
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("ratio"), std::string::npos);
  CrossMatchOptions repair;
  repair.dsm_repair.ground_percentile = 2;
  EXPECT_NE(repair.Check().message().find("dsm_repair.ground_percentile"), std::string::npos);
}

TEST(Dsm, RayFindsTheFacadeWithinACell) {
  Scene scene;
  auto dsm = Dsm::Build(scene.AerialPoints(0.5, 0.0), 0.5);
  ASSERT_TRUE(dsm.ok()) << dsm.status();
  // Horizontal ray from the street towards the façade at y = 10.
  const auto hit = dsm->CastRay({10, 0, 2}, Eigen::Vector3d(0, 1, 0), 100);
  ASSERT_TRUE(hit.has_value());
  EXPECT_NEAR(hit->y(), 10.0, 0.5);
  EXPECT_NEAR(hit->z(), 2.0, 1e-6);
  // Down onto the street.
  const auto ground = dsm->CastRay({10, 0, 2}, Eigen::Vector3d(0, 0.6, -0.8), 100);
  ASSERT_TRUE(ground.has_value());
  EXPECT_NEAR(ground->z(), 0.0, 0.05);
  // The façade is seen from the south, not from the north behind the building.
  EXPECT_TRUE(dsm->Visible(*hit, {10, -40, 50}));
  EXPECT_FALSE(dsm->Visible(*hit, {10, 60, 30}));
  EXPECT_FALSE(Dsm::Build({}, 0.5).ok());
}

// A sparse aerial cloud as the tie points of a small block give it: two roofs 20 m high at
// x < 10 and x > 30, a street between them with no point, and one mismatch 15 m above the street.
std::vector<Eigen::Vector3d> SparseRoofsAndStray() {
  std::vector<Eigen::Vector3d> points;
  for (double y = 0; y <= 40; y += 1.5) {
    for (double x = 0; x <= 40; x += 1.5) {
      if (x < 10 || x > 30) points.push_back({x, y, 20.0});
    }
  }
  points.push_back({21.3, 21.3, 15.0});  // the mismatch, alone in the street
  return points;
}

TEST(Dsm, RepairedPutsTheStreetAtTheTerrestrialGround) {
  const auto aerial = SparseRoofsAndStray();
  // Without the repair the street between the roofs is filled at roof height and the stray point
  // stands in it.
  auto plain = Dsm::Build(aerial, 1.0, 0.5);
  ASSERT_TRUE(plain.ok()) << plain.status();
  EXPECT_GT(*plain->HeightAt(21.5, 21.5), 14.0);
  EXPECT_GT(*plain->HeightAt(20.5, 5.5), 14.0);
  // The terrestrial block's road points, 0.3 m off (its own error), put the street at the ground;
  // the stray cell is gone, the roofs stay.
  std::vector<Eigen::Vector3d> road;
  for (double y = 0; y <= 40; y += 0.5) {
    for (double x = 12; x <= 28; x += 0.5) road.push_back({x + 0.3, y, 0.3});
  }
  auto repaired = Dsm::BuildRepaired(aerial, road, 1.0, 0.5, Dsm::RepairOptions{});
  ASSERT_TRUE(repaired.ok()) << repaired.status();
  EXPECT_NEAR(*repaired->HeightAt(21.5, 21.5), 0.3, 1e-6);
  EXPECT_NEAR(*repaired->HeightAt(20.5, 5.5), 0.3, 1e-6);
  EXPECT_NEAR(*repaired->HeightAt(4.5, 20.5), 20.0, 1e-6);
  EXPECT_NEAR(*repaired->HeightAt(35.5, 20.5), 20.0, 1e-6);
  // A camera in the street now sees the façade ahead of it (the first roof points are at
  // x = 31.5), not a wall of roof around it.
  const auto hit = repaired->CastRay({20, 20, 2}, Eigen::Vector3d(1, 0, 0), 100);
  ASSERT_TRUE(hit.has_value());
  EXPECT_NEAR(hit->x(), 31.5, 1.0);
}

TEST(Dsm, RepairedWithoutGroundStillDropsStrayCells) {
  auto aerial = SparseRoofsAndStray();
  // Street-level points (road marks) that the stray point stands above.
  for (double y = 0; y <= 40; y += 2) {
    for (double x = 12; x <= 28; x += 2) aerial.push_back({x, y, 0.0});
  }
  auto plain = Dsm::Build(aerial, 1.0, 0.5);
  ASSERT_TRUE(plain.ok());
  EXPECT_NEAR(*plain->HeightAt(21.5, 21.5), 15.0, 1e-6);
  auto repaired = Dsm::BuildRepaired(aerial, {}, 1.0, 0.5, Dsm::RepairOptions{});
  ASSERT_TRUE(repaired.ok());
  EXPECT_LT(*repaired->HeightAt(21.5, 21.5), 1.0);
  EXPECT_NEAR(*repaired->HeightAt(4.5, 20.5), 20.0, 1e-6);
  EXPECT_FALSE(Dsm::BuildRepaired({}, {}, 1.0, 0.5, Dsm::RepairOptions{}).ok());
}

class CrossMatchScene : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::current_path() / "cross_test_scene";
    std::filesystem::create_directories(dir_ / "images");
    block_.name = "cross-test";
    block_.crs = "LOCAL";
    auto sensor = [&](const std::string& id, api::Platform platform, const Intrinsics& k) {
      api::Sensor s;
      s.id = id;
      s.platform = platform;
      s.width = k.width;
      s.height = k.height;
      s.fx = k.fx();
      s.fy = k.fy();
      s.cx = k.cx();
      s.cy = k.cy();
      block_.sensors.push_back(s);
      intrinsics_.push_back(k);
    };
    sensor("uav-nadir", api::Platform::kAerial, MakeIntrinsics(640, 480, 600));
    sensor("uav-oblique", api::Platform::kAerial, MakeIntrinsics(640, 480, 800));
    sensor("mms", api::Platform::kMms, MakeIntrinsics(512, 384, 400));

    std::mt19937 rng(11);
    std::normal_distribution<double> g(0, 1);
    auto image = [&](const std::string& file, int sensor_index, const Pose& truth, bool perturb) {
      api::Image im;
      im.file = "images/" + file;
      im.sensor = block_.sensors[sensor_index].id;
      block_.images.push_back(im);
      truth_.push_back(truth);
      Pose given = truth;
      if (perturb) {
        // ~1 m and ~1°: what a terrestrial-only adjustment leaves in a street canyon.
        given.center += Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
        given.world_from_cam =
            Eigen::AngleAxisd(M_PI / 180, Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized())
                .toRotationMatrix() *
            given.world_from_cam;
      }
      poses_.push_back(given);
      const bool aerial = sensor_index < 2;
      const cv::Mat pixels =
          Render(scene_, intrinsics_[sensor_index], truth, aerial ? 1.0 : 0.8, aerial ? 0.0 : 25.0);
      ASSERT_TRUE(cv::imwrite((dir_ / im.file).string(), pixels));
    };
    image("nadir.png", 0, LookAt({12, 5, 60}, {12, 5, 0}), false);
    image("oblique.png", 1, LookAt({12, -35, 45}, {12, 10, 0}), false);
    for (int i = 0; i < 3; ++i) {
      const double x = 6 + 6 * i;
      image("mms" + std::to_string(i) + ".png", 2, LookAt({x, 1, 2.2}, {x + 1, 10, 3}), true);
    }
    // Terrestrial features as the features stage makes them, so links can join their tracks.
    features_.resize(block_.images.size());
    auto sift = cv::SIFT::create(4000);
    for (size_t i = 0; i < block_.images.size(); ++i) {
      features_[i].width = intrinsics_[i < 2 ? i : 2].width;
      features_[i].height = intrinsics_[i < 2 ? i : 2].height;
      if (i < 2) continue;
      const cv::Mat gray =
          cv::imread((dir_ / block_.images[i].file).string(), cv::IMREAD_GRAYSCALE);
      std::vector<cv::KeyPoint> kps;
      sift->detect(gray, kps);
      for (const auto& kp : kps) {
        const Eigen::Vector2d p = PixelFromOpenCv(kp.pt.x, kp.pt.y);
        features_[i].keypoints.push_back(
            {static_cast<float>(p.x()), static_cast<float>(p.y()), kp.size, 0});
      }
      features_[i].descriptors.assign(kps.size() * ImageFeatures::kDescriptorDim, 0);
    }
  }

  CrossMatchInputs Inputs() const {
    return CrossMatchInputs{.block = block_,
                            .dataset_dir = dir_,
                            .intrinsics = {intrinsics_[0], intrinsics_[1], intrinsics_[2]},
                            .poses = poses_,
                            .usable = std::vector<bool>(block_.images.size(), true),
                            .origin = Eigen::Vector3d::Zero(),
                            .aerial_points = scene_.AerialPoints(1.0, 0.05),
                            .terrestrial_points = {},
                            .tracked_keypoints = {},
                            .candidates = {}};
  }

  const Intrinsics& IntrinsicsOf(int image) const { return intrinsics_[image < 2 ? image : 2]; }

  Scene scene_;
  std::filesystem::path dir_;
  api::Block block_;
  std::vector<Intrinsics> intrinsics_;
  std::vector<Pose> truth_, poses_;
  std::vector<ImageFeatures> features_;
};

TEST_F(CrossMatchScene, LinksAreTrueCorrespondencesDespitePoseError) {
  const CrossMatchInputs in = Inputs();
  std::vector<size_t> sizes_before;
  for (const auto& f : features_) sizes_before.push_back(f.size());
  std::vector<PairMatches> out;
  RecordingProgress progress;
  auto summary = RunCrossMatch(CrossMatchOptions(), in, features_, out, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->terrestrial_images, 3);
  EXPECT_GT(summary->synthetic_views, 0);
  EXPECT_FALSE(progress.entries().empty());

  std::vector<int> links(block_.images.size(), 0);
  int total = 0, wrong = 0, snapped = 0;
  for (const auto& pair : out) {
    EXPECT_EQ(pair.kind, PairKind::kCross);
    ASSERT_GE(pair.image_a, 2) << "image_a is the terrestrial image";
    ASSERT_LT(pair.image_b, 2) << "image_b is the aerial image";
    for (const auto& m : pair.matches) {
      ASSERT_LT(m.feature_a, features_[pair.image_a].size());
      ASSERT_LT(m.feature_b, features_[pair.image_b].size());
      if (m.feature_a < sizes_before[pair.image_a]) ++snapped;
      const double d =
          RayDistance(truth_[pair.image_a], IntrinsicsOf(pair.image_a),
                      features_[pair.image_a].xy(m.feature_a), truth_[pair.image_b],
                      IntrinsicsOf(pair.image_b), features_[pair.image_b].xy(m.feature_b));
      // Aerial GSD is 10 cm (nadir) to 13 cm (oblique on the façade): 3 GSD.
      if (d > 0.3) ++wrong;
      ++links[pair.image_a];
      ++total;
    }
  }
  std::printf("links per terrestrial image %d %d %d, wrong %d of %d, snapped %d\n", links[2],
              links[3], links[4], wrong, total, snapped);
  for (int t = 2; t < 5; ++t) EXPECT_GE(links[t], 15) << "terrestrial image " << t;
  EXPECT_LE(wrong, total / 50) << wrong << " of " << total << " links are not true correspondences";
  EXPECT_GT(snapped, 0) << "no link joined an existing terrestrial keypoint";
  EXPECT_EQ(summary->linked_images, 3);
  EXPECT_EQ(summary->total_links, total);
  // Appended aerial keypoints carry all-zero descriptors and consistent sizes.
  for (int a = 0; a < 2; ++a) {
    EXPECT_EQ(features_[a].descriptors.size(), features_[a].size() * ImageFeatures::kDescriptorDim);
  }
  const nlohmann::json json = summary->ToJson();
  EXPECT_EQ(json["linked_images"], 3);
  EXPECT_EQ(json["images"].size(), 3u);
}

// Links at keypoints the terrestrial block has already tracked join those tracks. With the
// tracked keypoints as seeds of the guided matching, more links must land exactly on them than
// with the corners alone (the scene's images have only ~50 SIFT keypoints each, half of them
// tracked: 20 → 27 when written), and they must still be true correspondences.
TEST_F(CrossMatchScene, TrackedKeypointsSeedLinksThatJoinTheTracks) {
  CrossMatchInputs in = Inputs();
  in.tracked_keypoints.resize(block_.images.size());
  for (size_t t = 2; t < block_.images.size(); ++t) {
    for (uint32_t k = 0; k < features_[t].size(); k += 2) in.tracked_keypoints[t].push_back(k);
  }
  const std::vector<ImageFeatures> pristine = features_;
  auto links_on_tracks = [&](bool seed, int& wrong, int& total) {
    features_ = pristine;
    CrossMatchOptions options;
    options.seed_tracked_keypoints = seed;
    std::vector<PairMatches> out;
    RecordingProgress progress;
    auto summary = RunCrossMatch(options, in, features_, out, progress);
    EXPECT_TRUE(summary.ok()) << summary.status();
    int on_tracks = 0;
    wrong = total = 0;
    for (const auto& pair : out) {
      for (const auto& m : pair.matches) {
        ++total;
        on_tracks += m.feature_a < pristine[pair.image_a].size() && m.feature_a % 2 == 0;
        const double d =
            RayDistance(truth_[pair.image_a], IntrinsicsOf(pair.image_a),
                        features_[pair.image_a].xy(m.feature_a), truth_[pair.image_b],
                        IntrinsicsOf(pair.image_b), features_[pair.image_b].xy(m.feature_b));
        wrong += d > 0.3;
      }
    }
    return on_tracks;
  };
  int wrong_corners = 0, total_corners = 0, wrong_seeded = 0, total_seeded = 0;
  const int corners_only = links_on_tracks(false, wrong_corners, total_corners);
  const int seeded = links_on_tracks(true, wrong_seeded, total_seeded);
  std::printf("links on tracked keypoints: corners only %d of %d, seeded %d of %d (wrong %d)\n",
              corners_only, total_corners, seeded, total_seeded, wrong_seeded);
  EXPECT_GE(seeded, corners_only + 5);
  EXPECT_LE(wrong_seeded, total_seeded / 50);
}

TEST_F(CrossMatchScene, RejectsInconsistentInputs) {
  CrossMatchInputs in = Inputs();
  in.poses.pop_back();
  std::vector<PairMatches> out;
  RecordingProgress progress;
  auto summary = RunCrossMatch(CrossMatchOptions(), in, features_, out, progress);
  EXPECT_FALSE(summary.ok());
  EXPECT_TRUE(out.empty());
}

}  // namespace
}  // namespace citymesh::sfm::cross
