#include "worker/preprocess/preprocess.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "worker/sfm/features/features.h"

namespace citymesh::preprocess {
namespace {

// A camera at `center` looking along `forward` (z up in the world, image y down).
sfm::Pose LookAlong(const Eigen::Vector3d& center, const Eigen::Vector3d& forward) {
  const Eigen::Vector3d z = forward.normalized();
  const Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ()).normalized();
  const Eigen::Vector3d y = z.cross(x);
  sfm::Pose pose;
  pose.world_from_cam.col(0) = x;
  pose.world_from_cam.col(1) = y;
  pose.world_from_cam.col(2) = z;
  pose.center = center;
  return pose;
}

sfm::Intrinsics Camera(int width, int height, double f) {
  sfm::Intrinsics k;
  k.width = width;
  k.height = height;
  k.params[0] = k.params[1] = f;
  k.params[2] = width / 2.0;
  k.params[3] = height / 2.0;
  return k;
}

// The sparse cloud of a 20 m (x) × 30 m (y) × 11 m box on a ground plane: 0.5 m grid, 3 cm noise;
// per point the direction to the cameras that would see it (its outward normal).
void BoxCloud(std::vector<Eigen::Vector3d>* points, std::vector<Eigen::Vector3d>* toward) {
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0, 0.03);
  auto add = [&](const Eigen::Vector3d& p, const Eigen::Vector3d& n) {
    points->push_back(p + Eigen::Vector3d(noise(rng), noise(rng), noise(rng)));
    toward->push_back(n);
  };
  for (double a = 0.25; a < 20; a += 0.5) {
    for (double z = 0.25; z < 11; z += 0.5) {
      add({a, 0, z}, -Eigen::Vector3d::UnitY());
      add({a, 30, z}, Eigen::Vector3d::UnitY());
    }
  }
  for (double a = 0.25; a < 30; a += 0.5) {
    for (double z = 0.25; z < 11; z += 0.5) {
      add({0, a, z}, -Eigen::Vector3d::UnitX());
      add({20, a, z}, Eigen::Vector3d::UnitX());
    }
  }
  for (double x = 0.25; x < 20; x += 0.5) {
    for (double y = 0.25; y < 30; y += 0.5) add({x, y, 11}, Eigen::Vector3d::UnitZ());
  }
}

TEST(SpecifyHistogram, MapsAShiftedHistogramBack) {
  std::array<double, 256> reference{}, source{};
  for (int i = 60; i < 160; ++i) reference[i] = 1 + (i % 7);
  for (int i = 0; i < 256; ++i) source[i] = (i - 40 >= 0) ? reference[i - 40] : 0;
  const std::array<uint8_t, 256> t = SpecifyHistogram(source, reference);
  for (int i = 101; i < 199; ++i) EXPECT_NEAR(t[i], i - 40, 1) << i;
  for (int i = 1; i < 256; ++i) EXPECT_GE(t[i], t[i - 1]) << "not monotone at " << i;
}

TEST(FindPlanes, FindsTheFourFacadesAndTheRoofOfABox) {
  std::vector<Eigen::Vector3d> points, toward;
  BoxCloud(&points, &toward);
  const std::vector<Plane> planes = FindPlanes(PlaneOptions{}, points, toward);
  const std::vector<Eigen::Vector3d> normals = {-Eigen::Vector3d::UnitY(), Eigen::Vector3d::UnitY(),
                                                -Eigen::Vector3d::UnitX(), Eigen::Vector3d::UnitX()};
  for (const Eigen::Vector3d& n : normals) {
    int matches = 0;
    for (const Plane& p : planes) {
      if (!p.facade || p.normal.dot(n) < std::cos(2 * M_PI / 180)) continue;
      ++matches;
      // The rectangle spans the wall: 11 m high, 20 or 30 m long.
      EXPECT_NEAR((p.corners[3] - p.corners[0]).norm(), 10.5, 1.0);
      const double length = (p.corners[1] - p.corners[0]).norm();
      EXPECT_NEAR(length, std::abs(n.y()) > 0.5 ? 19.5 : 29.5, 1.0);
    }
    EXPECT_EQ(matches, 1) << n.transpose();
  }
  int roofs = 0;
  for (const Plane& p : planes) roofs += !p.facade && p.normal.z() > 0.99 && std::abs(p.d - 11) < 0.2;
  EXPECT_EQ(roofs, 1);
}

TEST(FindPlanes, FindsTheFacadesBesideAGroundThatOutnumbersThem) {
  // The box on 100 m × 100 m of ground, 0.5 m grid (40,000 points against ~5,000 on the walls),
  // with room for only four planes of a kind: one RANSAC over everything spent its planes on the
  // ground and the roof first.
  std::vector<Eigen::Vector3d> points, toward;
  BoxCloud(&points, &toward);
  for (double x = -40; x < 60; x += 0.5) {
    for (double y = -35; y < 65; y += 0.5) {
      if (x > 0 && x < 20 && y > 0 && y < 30) continue;  // under the box
      points.push_back({x, y, 0.02 * std::sin(x + y)});
      toward.push_back(Eigen::Vector3d::UnitZ());
    }
  }
  PlaneOptions options;
  options.max_planes = 4;
  const std::vector<Plane> planes = FindPlanes(options, points, toward);
  int facades = 0, ground = 0, roofs = 0;
  for (const Plane& p : planes) {
    facades += p.facade;
    ground += !p.facade && std::abs(p.d) < 0.2;
    roofs += !p.facade && std::abs(p.d - 11) < 0.2;
  }
  EXPECT_EQ(facades, 4);
  EXPECT_EQ(ground, 1);
  EXPECT_EQ(roofs, 1);
}

TEST(RunSelect, AppliesTheCriteriaInOrder) {
  std::vector<Eigen::Vector3d> points, toward;
  BoxCloud(&points, &toward);
  Model model;
  auto view = [&](const std::string& file, api::Platform platform, const sfm::Pose& pose) {
    model.views.push_back({.file = file,
                           .sensor = "s",
                           .platform = platform,
                           .time = std::nullopt,
                           .intrinsics = Camera(640, 480, 500),
                           .pose = pose,
                           .observations = {}});
  };
  // 0: aerial south of the box, 45° down onto the south façade: kept.
  view("aerial_south", api::Platform::kAerial, LookAlong({10, -30, 40}, {0, 1, -1}));
  // 1: aerial far north looking further north: sees no plane.
  view("aerial_away", api::Platform::kAerial, LookAlong({10, 80, 40}, {0, 1, -0.2}));
  // 2: terrestrial 10 m in front of the south façade, facing it: kept.
  view("mms_facing", api::Platform::kMms, LookAlong({10, -10, 2}, {0, 1, 0}));
  // 3: terrestrial in front of the south façade looking along it (parallel to the wall); the
  // other façades are farther than max_distance_m.
  view("mms_along", api::Platform::kMms, LookAlong({10, -3, 2}, {1, 0, 0}));
  // 4: terrestrial 200 m away.
  view("mms_far", api::Platform::kMms, LookAlong({10, -200, 2}, {0, 1, 0}));
  for (size_t i = 0; i < points.size(); ++i) {
    model.points.push_back({.xyz = points[i], .views = {0}});  // every point is aerial
  }
  SelectOptions options;
  options.enabled = true;
  options.min_covered_points = 0;  // no "uncovered" exception here
  options.max_distance_m = 12;
  RecordingProgress progress;
  absl::StatusOr<SelectSummary> summary = RunSelect(options, model, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  ASSERT_EQ(summary->images.size(), 5u);
  EXPECT_TRUE(summary->images[0].kept);
  EXPECT_FALSE(summary->images[1].kept);
  EXPECT_EQ(summary->images[1].reason, "corners_inside");
  EXPECT_TRUE(summary->images[2].kept);
  EXPECT_FALSE(summary->images[3].kept);
  EXPECT_EQ(summary->images[3].reason, "view_angle");
  EXPECT_FALSE(summary->images[4].kept);
  EXPECT_EQ(summary->images[4].reason, "distance");
  EXPECT_EQ(summary->images_kept, 2);
  EXPECT_EQ(summary->image_rejections["distance"], 1);
  // The view looking along the wall sees, by its own tie points, a wall 3 m in front of the box
  // that no plane holds: kept as "uncovered", not rejected (min_plane_share).
  for (double y = -4; y <= -2; y += 0.5) {
    for (double z = 0; z <= 4; z += 0.5) {
      model.views[3].observations.emplace_back(Eigen::Vector2d(100, 100),
                                               static_cast<int>(model.points.size()));
      model.points.push_back({.xyz = {15, y, z}, .views = {3}});
    }
  }
  summary = RunSelect(options, model, progress);
  ASSERT_TRUE(summary.ok());
  EXPECT_TRUE(summary->images[3].kept);
  EXPECT_EQ(summary->images[3].reason, "uncovered");
  EXPECT_EQ(summary->images_uncovered, 1);
  options.min_plane_share = 0;
  summary = RunSelect(options, model, progress);
  ASSERT_TRUE(summary.ok());
  EXPECT_EQ(summary->images[3].reason, "view_angle");
  // Disabled: everything kept.
  options.enabled = false;
  summary = RunSelect(options, model, progress);
  ASSERT_TRUE(summary.ok());
  EXPECT_EQ(summary->images_kept, 5);
}

// A textured wall y = 10 seen by one camera at three stations 1.5 m apart; a red "car" is in the
// middle image only.
cv::Vec3b WallColour(double x, double z) {
  auto ch = [](double v) { return cv::saturate_cast<uint8_t>(128 + 90 * v); };
  return {ch(std::sin(3.1 * x) * std::cos(2.3 * z)), ch(std::sin(1.7 * x + 2.9 * z)),
          ch(std::cos(4.3 * x - 1.1 * z))};
}

// pattern_m stretches the wall's colour pattern (1: periods of 1.5-4 m).
cv::Mat RenderWall(const sfm::Intrinsics& k, const sfm::Pose& pose, double pattern_m = 1) {
  cv::Mat image(k.height, k.width, CV_8UC3);
  for (int r = 0; r < k.height; ++r) {
    for (int c = 0; c < k.width; ++c) {
      const Eigen::Vector3d ray = sfm::WorldRayFromPixel(k, pose, {c + 0.5, r + 0.5});
      const double t = (10 - pose.center.y()) / ray.y();
      const Eigen::Vector3d x = pose.center + t * ray;
      image.at<cv::Vec3b>(r, c) = WallColour(x.x() / pattern_m, x.z() / pattern_m);
    }
  }
  return image;
}

TEST(DetectMoving, FindsTheObjectOnlyOneStationSeesAndFeaturesAvoidIt) {
  const sfm::Intrinsics k = Camera(320, 240, 250);
  Model model;
  const std::vector<double> xs = {-1.5, 0, 1.5};
  for (int i = 0; i < 3; ++i) {
    model.views.push_back({.file = "mms/" + std::to_string(i) + ".jpg",
                           .sensor = "mms-front",
                           .platform = api::Platform::kMms,
                           .time = "T" + std::to_string(i),
                           .intrinsics = k,
                           .pose = LookAlong({xs[i], 0, 2}, {0, 1, -0.15}),
                           .observations = {}});
  }
  // Tie points on the wall, observed by the reference (view 1).
  for (double x = -6; x <= 6; x += 0.4) {
    for (double z = -1; z <= 4; z += 0.4) {
      const Eigen::Vector3d p(x, 10, z);
      std::optional<Eigen::Vector2d> px = sfm::ProjectWorldPoint(k, model.views[1].pose, p);
      if (!px || px->x() < 0 || px->y() < 0 || px->x() >= k.width || px->y() >= k.height) continue;
      model.views[1].observations.emplace_back(*px, static_cast<int>(model.points.size()));
      model.points.push_back({.xyz = p, .views = {1}});
    }
  }
  std::vector<cv::Mat> images;
  for (const ModelView& v : model.views) images.push_back(RenderWall(k, v.pose));
  const cv::Rect car(120, 170, 70, 40);  // below the horizon (row ~ 120 - 250·0.15)
  images[1](car).setTo(cv::Scalar(20, 20, 230));
  MaskOptions options;
  const cv::Mat moving = DetectMoving(options, model, 1, {0, 2}, images[1], {images[0], images[2]}, 1.0);
  ASSERT_EQ(moving.size(), images[1].size());
  const double inside = cv::countNonZero(moving(car)) / double(car.area());
  const double outside =
      (cv::countNonZero(moving) - cv::countNonZero(moving(car))) / double(moving.total() - car.area());
  EXPECT_GT(inside, 0.9);
  EXPECT_LT(outside, 0.02);

  // Masked pixels produce no features: the features stage's extractor with this mask.
  cv::Mat usable = moving == 0;
  sfm::FeaturesOptions features;
  absl::StatusOr<sfm::ImageFeatures> f = sfm::ExtractFeatures(features, images[1], usable);
  ASSERT_TRUE(f.ok()) << f.status();
  absl::StatusOr<sfm::ImageFeatures> unmasked = sfm::ExtractFeatures(features, images[1], cv::Mat());
  ASSERT_TRUE(unmasked.ok());
  int in_car_unmasked = 0;
  for (const sfm::Keypoint& kp : unmasked->keypoints) in_car_unmasked += car.contains(cv::Point(kp.x, kp.y));
  EXPECT_GT(in_car_unmasked, 0) << "the car's corners should make keypoints without the mask";
  ASSERT_GT(f->size(), 20u);
  for (const sfm::Keypoint& kp : f->keypoints) {
    EXPECT_EQ(moving.at<uint8_t>(static_cast<int>(kp.y), static_cast<int>(kp.x)), 0)
        << "keypoint inside the moving mask at " << kp.x << ", " << kp.y;
  }
}

// A campaign's colour response: per-channel gain and gamma (BGR), monotone, unclipped.
cv::Mat CampaignResponse(const cv::Mat& bgr) {
  cv::Mat out = bgr.clone();
  const double gain[3] = {0.8, 0.95, 1.1}, gamma[3] = {1.1, 0.9, 0.8};
  out.forEach<cv::Vec3b>([&](cv::Vec3b& px, const int*) {
    for (int ch = 0; ch < 3; ++ch) {
      px[ch] = cv::saturate_cast<uint8_t>(255 * gain[ch] * std::pow(px[ch] / 255.0, gamma[ch]) * 0.9);
    }
  });
  return out;
}

TEST(RunEqualize, LinksGiveTablesThatUndoTheCampaignResponse) {
  const std::filesystem::path dir =
      std::filesystem::path(::testing::TempDir()) / "preprocess_equalize";
  std::filesystem::create_directories(dir / "images");
  const sfm::Intrinsics k = Camera(320, 240, 250);
  api::Block block;
  Model model;
  // An aerial view 30 m and a terrestrial one 10 m in front of the wall at y = 10 (its colours
  // averaged over the same 0.5 m on the wall in both), the terrestrial one with another response.
  const std::pair<std::string, Eigen::Vector3d> views[] = {{"images/aerial.png", {0, -20, 2}},
                                                           {"images/mms.png", {0, 0, 2}}};
  for (const auto& [file, centre] : views) {
    const bool aerial = file == "images/aerial.png";
    model.views.push_back({.file = file,
                           .sensor = aerial ? "a" : "m",
                           .platform = aerial ? api::Platform::kAerial : api::Platform::kMms,
                           .time = std::nullopt,
                           .intrinsics = k,
                           .pose = LookAlong(centre, {0, 1, 0}),
                           .observations = {}});
    api::Image image;
    image.file = file;
    image.sensor = aerial ? "a" : "m";
    block.images.push_back(image);
    // A coarse pattern (periods of 6-16 m): the colour varies little within the 0.5 m footprint
    // and the pixel the two views sample it at.
    const cv::Mat wall = RenderWall(k, model.views.back().pose, 4);
    ASSERT_TRUE(cv::imwrite((dir / file).string(), aerial ? wall : CampaignResponse(wall)));
  }
  // Tie points on the wall both views observe: the cross-platform links.
  for (double x = -6; x <= 6; x += 0.25) {
    for (double z = -1; z <= 5; z += 0.25) {
      const Eigen::Vector3d p(x, 10, z);
      std::vector<int> seen_by;
      for (int v = 0; v < 2; ++v) {
        std::optional<Eigen::Vector2d> px = sfm::ProjectWorldPoint(k, model.views[v].pose, p);
        if (!px || px->x() < 8 || px->y() < 8 || px->x() >= k.width - 8 || px->y() >= k.height - 8) {
          continue;
        }
        model.views[v].observations.emplace_back(*px, static_cast<int>(model.points.size()));
        seen_by.push_back(v);
      }
      model.points.push_back({.xyz = p, .views = seen_by});
    }
  }
  EqualizeOptions options;
  RecordingProgress progress;
  std::map<std::string, ColourLut> luts;
  absl::StatusOr<EqualizeSummary> summary = RunEqualize(options, block, dir, model, &luts, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->source_used, "links");
  EXPECT_GT(summary->link_points, 200);
  EXPECT_GT(summary->evaluation_points, 100);
  EXPECT_GT(summary->delta_e76_before, 5);
  EXPECT_GT(summary->delta_e76_reduction, 0.8) << summary->delta_e76_before << " → "
                                               << summary->delta_e76_after;
  // The table of the terrestrial image inverts its response where the wall has colours.
  ASSERT_EQ(luts.count("images/mms.png"), 1u);
  const cv::Mat one(1, 1, CV_8UC3, cv::Scalar(128, 128, 128));
  const cv::Vec3b responded = CampaignResponse(one).at<cv::Vec3b>(0, 0);
  for (int ch = 0; ch < 3; ++ch) {
    EXPECT_NEAR(luts["images/mms.png"].at<cv::Vec3b>(0, responded[ch])[ch], 128, 6) << ch;
  }
  // Too few links for a table: the projection test instead, and it says so.
  options.min_link_points = summary->link_points + 1;
  absl::StatusOr<EqualizeSummary> fallback = RunEqualize(options, block, dir, model, &luts, progress);
  ASSERT_TRUE(fallback.ok()) << fallback.status();
  EXPECT_EQ(fallback->source_used, "surface_points");
  EXPECT_EQ(fallback->link_points, summary->link_points);
}

TEST(Luts, RoundTrip) {
  const std::filesystem::path file =
      std::filesystem::path(::testing::TempDir()) / "preprocess_luts.json";
  std::map<std::string, ColourLut> luts;
  ColourLut lut(1, 256, CV_8UC3);
  for (int i = 0; i < 256; ++i) lut.at<cv::Vec3b>(0, i) = cv::Vec3b(i, 255 - i, i / 2);
  luts["images/mms/0001_front.jpg"] = lut;
  ASSERT_TRUE(WriteLuts(file, luts).ok());
  absl::StatusOr<std::map<std::string, ColourLut>> read = ReadLuts(file);
  ASSERT_TRUE(read.ok()) << read.status();
  ASSERT_EQ(read->size(), 1u);
  EXPECT_EQ(cv::norm(read->at("images/mms/0001_front.jpg"), lut, cv::NORM_INF), 0);
  EXPECT_TRUE(ReadLuts(file.string() + ".missing")->empty());
}

}  // namespace
}  // namespace citymesh::preprocess
