#include "worker/dense/stereo/dense.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>

#include "gtest/gtest.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"
#include "worker/dense/stereo/depth_map.h"
#include "worker/dense/stereo/test_scene.h"

namespace citymesh::dense {
namespace {
namespace fs = std::filesystem;
using testing::Camera;
using testing::LookAt;

// A wall 10 m away with a 3 × 3 m panel 2 m in front of it, seen by four backpack cameras on a
// 4.5 m line; the sensor mask hides the bottom 40 rows, image 2 has its own mask hiding a
// square instead. Written as a dataset folder plus a COLMAP text model with the true poses.
struct SyntheticBlock {
  fs::path root;
  api::Block block;
  std::vector<testing::TexturedPlane> planes;
  sfm::Intrinsics k = Camera(480, 360, 420, -0.05);
  std::vector<sfm::Pose> poses;
};

SyntheticBlock MakeBlock(const std::string& name) {
  SyntheticBlock b;
  b.root = fs::temp_directory_path() / ("citymesh_dense_" + name + "_" + std::to_string(getpid()));
  fs::remove_all(b.root);
  fs::create_directories(b.root / "images" / "bp");
  fs::create_directories(b.root / "masks");
  fs::create_directories(b.root / "sfm");
  b.planes = testing::Wall(11);
  testing::TexturedPlane panel;
  panel.axis_u = Eigen::Vector3d(1, 0, 0);
  panel.axis_v = Eigen::Vector3d(0, 1, 0);
  panel.texel_m = 0.01;
  panel.origin = Eigen::Vector3d(-1.0, -2.0, 8.0);
  panel.texture = sfm::testing::Texture(300, 300, 12, {1.5, 4.0});
  b.planes.push_back(panel);

  api::Sensor sensor;
  sensor.id = "bp";
  sensor.platform = api::Platform::kBackpack;
  sensor.width = b.k.width;
  sensor.height = b.k.height;
  sensor.fx = sensor.fy = b.k.fx();
  sensor.cx = b.k.cx();
  sensor.cy = b.k.cy();
  sensor.k1 = b.k.params[4];
  sensor.mask = "masks/bp.png";
  b.block.name = name;
  b.block.crs = "LOCAL";
  b.block.sensors.push_back(sensor);
  cv::Mat mask(b.k.height, b.k.width, CV_8U, cv::Scalar(255));
  mask.rowRange(b.k.height - 40, b.k.height).setTo(0);
  cv::imwrite((b.root / "masks/bp.png").string(), mask);
  cv::Mat own(b.k.height, b.k.width, CV_8U, cv::Scalar(255));
  own(cv::Rect(60, 60, 80, 80)).setTo(0);
  cv::imwrite((b.root / "masks/img2.png").string(), own);

  for (int i = 0; i < 4; ++i) {
    sfm::Pose pose;
    pose.center = Eigen::Vector3d(-1.5 + 1.5 * i, 0.1 * (i % 2), 0.05 * i);
    pose.world_from_cam = LookAt(pose.center, Eigen::Vector3d(0.2 * i - 0.3, 0, 10));
    b.poses.push_back(pose);
    api::Image image;
    image.file = "images/bp/000" + std::to_string(i) + ".png";
    image.sensor = "bp";
    image.center = pose.center;
    image.world_from_cam = pose.world_from_cam;
    if (i == 2) image.mask = "masks/img2.png";
    b.block.images.push_back(image);
    cv::imwrite((b.root / image.file).string(), testing::Render(b.k, pose, b.planes));
  }

  // COLMAP text model: sparse points on both planes, observed where they project inside.
  std::vector<Eigen::Vector3d> points;
  for (double u = 0.5; u < 16; u += 0.4) {
    for (double v = 0.5; v < 12; v += 0.4) {
      const auto& p = b.planes[0];
      points.push_back(p.origin + u * p.axis_u + v * p.axis_v);
    }
  }
  for (double u = 0.2; u < 3; u += 0.3) {
    for (double v = 0.2; v < 3; v += 0.3) points.push_back(panel.origin + Eigen::Vector3d(u, v, 0));
  }
  std::vector<std::vector<std::pair<int, int>>> tracks(points.size());  // (image id, idx)
  std::ofstream images(b.root / "sfm/images.txt");
  images << std::setprecision(17);
  for (int i = 0; i < 4; ++i) {
    const Eigen::Matrix3d cam_from_world = b.poses[i].world_from_cam.transpose();
    const Eigen::Quaterniond q(cam_from_world);
    const Eigen::Vector3d t = -cam_from_world * b.poses[i].center;
    images << i + 1 << " " << q.w() << " " << q.x() << " " << q.y() << " " << q.z() << " " << t.x()
           << " " << t.y() << " " << t.z() << " 1 " << b.block.images[i].file << "\n";
    int idx = 0;
    for (size_t p = 0; p < points.size(); ++p) {
      const auto px = sfm::ProjectWorldPoint(b.k, b.poses[i], points[p]);
      if (!px || px->x() < 0 || px->y() < 0 || px->x() >= b.k.width || px->y() >= b.k.height) {
        continue;
      }
      // The panel hides wall points behind it.
      Eigen::Vector3d hit;
      double value;
      testing::Intersect(b.planes, b.poses[i].center, (points[p] - b.poses[i].center).normalized(),
                         &hit, &value);
      if ((hit - points[p]).norm() > 1e-6) continue;
      images << px->x() << " " << px->y() << " " << p + 1 << " ";
      tracks[p].push_back({i + 1, idx++});
    }
    images << "\n";
  }
  std::ofstream points_file(b.root / "sfm/points3D.txt");
  points_file << std::setprecision(17);
  for (size_t p = 0; p < points.size(); ++p) {
    if (tracks[p].size() < 2) continue;
    points_file << p + 1 << " " << points[p].x() << " " << points[p].y() << " " << points[p].z()
                << " 128 128 128 0.5";
    for (const auto& [id, idx] : tracks[p]) points_file << " " << id << " " << idx;
    points_file << "\n";
  }
  std::ofstream cameras(b.root / "sfm/cameras.txt");
  cameras << std::setprecision(17) << "1 FULL_OPENCV 480 360 " << b.k.fx() << " " << b.k.fy() << " "
          << b.k.cx() << " " << b.k.cy() << " " << b.k.params[4] << " 0 0 0 0 0 0 0\n";
  return b;
}

DenseInputs Inputs(const SyntheticBlock& b, const std::string& out) {
  DenseInputs in;
  in.block = &b.block;
  in.dataset_dir = b.root;
  in.model_dir = b.root / "sfm";
  in.output_dir = b.root / out;
  return in;
}

TEST(Dense, DepthMapsOfASyntheticBlock) {
  const SyntheticBlock b = MakeBlock("run");
  RecordingProgress progress;
  absl::StatusOr<DenseSummary> summary = RunDense(DenseOptions(), Inputs(b, "out"), progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  std::cout << summary->ToJson().dump() << "\n";
  EXPECT_EQ(summary->images, 4);
  EXPECT_EQ(summary->images_with_depth, 4);
  EXPECT_FALSE(progress.entries().empty());
  for (int i = 0; i < 4; ++i) {
    const std::string& file = b.block.images[i].file;
    for (const char* suffix : {".depth.bin", ".sigma.bin", ".color.png", ".json"}) {
      EXPECT_TRUE(fs::exists(b.root / "out" / "depth" / (file + suffix))) << file << suffix;
    }
    absl::StatusOr<DepthMap> map = ReadDepthMap(b.root / "out", file);
    ASSERT_TRUE(map.ok()) << map.status();
    EXPECT_EQ(map->width, 480);
    EXPECT_EQ(map->height, 360);
    EXPECT_EQ(map->platform, api::Platform::kBackpack);
    EXPECT_FALSE(map->neighbors.empty());
    EXPECT_TRUE(map->world_from_cam.isApprox(b.poses[i].world_from_cam, 1e-9));
    EXPECT_NEAR(map->gsd_m, 10.0 / 420, 0.005);
    // Depth error against the rendered truth, along the grid's pinhole rays.
    std::vector<double> rel;
    int truth_pixels = 0;
    cv::Mat mask = cv::imread((b.root / (i == 2 ? "masks/img2.png" : "masks/bp.png")).string(),
                              cv::IMREAD_GRAYSCALE);
    StereoView view{b.k, b.poses[i]};
    PinholeGrid grid{map->width, map->height, map->fx, map->fy, map->cx, map->cy};
    cv::Mat ux, uy, grid_mask;
    UndistortMaps(view, grid, &ux, &uy);
    cv::remap(mask, grid_mask, ux, uy, cv::INTER_NEAREST, cv::BORDER_CONSTANT, cv::Scalar(255));
    int masked = 0;
    for (int r = 0; r < map->height; ++r) {
      for (int c = 0; c < map->width; ++c) {
        const float z = map->depth.at<float>(r, c);
        if (grid_mask.at<uint8_t>(r, c) == 0) {
          ++masked;
          ASSERT_EQ(z, 0.f) << file << " masked pixel " << r << "," << c;
          continue;
        }
        const double truth =
            testing::PinholeDepth(b.planes, b.poses[i], map->fx, map->fy, map->cx, map->cy, r, c);
        if (truth <= 0) continue;
        ++truth_pixels;
        if (z <= 0) continue;
        EXPECT_GT(map->sigma.at<float>(r, c), 0);
        rel.push_back(std::abs(z - truth) / truth);
      }
    }
    EXPECT_GT(masked, 5000) << file;
    ASSERT_GT(rel.size(), 0u);
    std::sort(rel.begin(), rel.end());
    const double valid = double(rel.size()) / truth_pixels;
    const double median = rel[rel.size() / 2], p95 = rel[rel.size() * 95 / 100];
    std::cout << file << " valid " << valid << " median_rel " << median << " p95_rel " << p95
              << "\n";
    EXPECT_GT(valid, 0.6) << file;
    EXPECT_LT(median, 0.004) << file;
    EXPECT_LT(p95, 0.03) << file;
  }
  fs::remove_all(b.root);
}

TEST(Dense, TerrestrialReferencesKeepPixelsThatOnePairSees) {
  // The synthetic block is a backpack block: min_agreeing_views_terrestrial rules it, and
  // min_agreeing_views (aerial) does not.
  const SyntheticBlock b = MakeBlock("agree");
  RecordingProgress progress;
  DenseOptions options;
  options.max_image_size_px = 240;  // half size, to keep the test quick
  auto valid = [&](const DenseOptions& o, const std::string& out) {
    absl::StatusOr<DenseSummary> summary = RunDense(o, Inputs(b, out), progress);
    EXPECT_TRUE(summary.ok()) << summary.status();
    std::vector<double> v;
    if (summary.ok()) {
      for (const DenseImageSummary& im : summary->per_image) v.push_back(im.valid_fraction);
    }
    return v;
  };
  const std::vector<double> one = valid(options, "one");
  DenseOptions two_pairs = options;
  two_pairs.min_agreeing_views_terrestrial = 2;
  const std::vector<double> two = valid(two_pairs, "two");
  DenseOptions strict_aerial = options;
  strict_aerial.min_agreeing_views = 3;
  const std::vector<double> aerial3 = valid(strict_aerial, "aerial3");
  ASSERT_EQ(one.size(), 4u);
  ASSERT_EQ(two.size(), 4u);
  double sum_one = 0, sum_two = 0;
  for (size_t i = 0; i < 4; ++i) {
    std::cout << b.block.images[i].file << " valid with 1 pair " << one[i] << ", with 2 pairs "
              << two[i] << "\n";
    EXPECT_GE(one[i], two[i]) << i;
    sum_one += one[i];
    sum_two += two[i];
  }
  EXPECT_GT(sum_one, sum_two + 0.2);  // measured: +0.44 over the four images
  EXPECT_EQ(aerial3, one);
  fs::remove_all(b.root);
}

TEST(Dense, GroundHeightIsTheDensestBandNotAPercentile) {
  // tiny7b's MMS 0005_right, in short: the ground at −2.4 m, wall points from −2 m up, and a few
  // stray points metres below (the 10th percentile of these is −4.3 m).
  std::vector<double> heights = {-5.6, -5.2, -4.7, -4.5, -4.3, -3.7, -3.5, -3.2, -3.0};
  for (int k = 0; k < 20; ++k) heights.push_back(-2.5 + 0.01 * k);   // the ground band
  for (int k = 0; k < 15; ++k) heights.push_back(-2.0 + 0.1 * k);    // a wall
  const std::optional<double> z = GroundHeight(heights);
  ASSERT_TRUE(z.has_value());
  EXPECT_NEAR(*z, -2.4, 0.06);
  // Too few points in any band: no ground.
  EXPECT_FALSE(GroundHeight({-3.0, -2.5, -2.0, -1.5, -1.0, -0.9, -0.8}).has_value());
  EXPECT_FALSE(GroundHeight({}).has_value());
}

TEST(Dense, TaskSplitAndErrors) {
  SyntheticBlock b = MakeBlock("split");
  RecordingProgress progress;
  DenseInputs in = Inputs(b, "half");
  in.task_index = 1;
  in.task_count = 2;
  DenseOptions options;
  options.max_image_size_px = 240;  // half size, to keep the test quick
  absl::StatusOr<DenseSummary> summary = RunDense(options, in, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->images, 2);
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ(fs::exists(b.root / "half" / "depth" / (b.block.images[i].file + ".depth.bin")),
              i % 2 == 1);
  }
  absl::StatusOr<DepthMap> map = ReadDepthMap(b.root / "half", b.block.images[1].file);
  ASSERT_TRUE(map.ok());
  EXPECT_EQ(map->width, 240);
  EXPECT_EQ(map->height, 180);
  EXPECT_NEAR(map->fx, 210, 1e-9);

  in.task_index = 2;
  EXPECT_NE(RunDense(options, in, progress).status().message().find("task_index"),
            std::string::npos);
  in.task_index = 0;
  api::Block other = b.block;
  other.images.pop_back();  // the model's image 4 is not in the block
  in.block = &other;
  EXPECT_EQ(RunDense(options, in, progress).status().code(), absl::StatusCode::kInvalidArgument);
  fs::remove_all(b.root);
}

TEST(Dense, CheckNamesTheField) {
  DenseOptions o;
  EXPECT_TRUE(o.Check().ok());
  o.max_neighbors = 0;
  EXPECT_NE(o.Check().message().find("max_neighbors"), std::string::npos);
  o = DenseOptions();
  o.max_triangulation_angle_deg = 2;
  EXPECT_NE(o.Check().message().find("max_triangulation_angle_deg"), std::string::npos);
  o = DenseOptions();
  o.sgm.p2 = 1;
  EXPECT_NE(o.Check().message().find("sgm.p2"), std::string::npos);
  o = DenseOptions();
  o.rectify.min_points = 0;
  EXPECT_NE(o.Check().message().find("rectify.min_points"), std::string::npos);
  o = DenseOptions();
  o.min_agreeing_views_terrestrial = 0;
  EXPECT_NE(o.Check().message().find("min_agreeing_views_terrestrial"), std::string::npos);
  o = DenseOptions();
  o.max_image_size_px = 10;
  EXPECT_NE(o.Check().message().find("max_image_size_px"), std::string::npos);
}

TEST(Dense, IntrinsicsFromColmapModels) {
  sfm::ColmapCamera c{
      1, "FULL_OPENCV", 100, 80, {500, 501, 50, 40, 0.1, 0.2, 0.01, 0.02, 0.3, 0, 0, 0}};
  absl::StatusOr<sfm::Intrinsics> k = IntrinsicsFromColmap(c);
  ASSERT_TRUE(k.ok());
  // Ours: fx fy cx cy k1 k2 k3 p1 p2.
  const double want[9] = {500, 501, 50, 40, 0.1, 0.2, 0.3, 0.01, 0.02};
  for (int i = 0; i < 9; ++i) EXPECT_EQ(k->params[i], want[i]) << i;
  c.params[9] = 0.5;
  EXPECT_FALSE(IntrinsicsFromColmap(c).ok());
  c = {2, "SIMPLE_PINHOLE", 100, 80, {300, 50, 40}};
  ASSERT_TRUE(IntrinsicsFromColmap(c).ok());
  EXPECT_EQ(IntrinsicsFromColmap(c)->fy(), 300);
  c.model = "FISHEYE";
  EXPECT_FALSE(IntrinsicsFromColmap(c).ok());
}

// A backpack side camera 1.5 m from an alley wall, with no triangulated point of its own: the
// wall's points (seen by the other views) are few next to the streets and roofs behind the wall.
// The fallback must choose the views 1 m along the wall, not the one 6 m on that sees what lies
// behind it.
TEST(DenseNeighbors, FallbackOfAViewWithoutPointsUsesTheSurfaceItSees) {
  sfm::ColmapModel model;
  model.cameras.push_back({1, "PINHOLE", 512, 384, {300, 300, 256, 192}});
  // Camera axes in the world: right +x, down −z, forward +y (towards the wall at y = 1.5).
  Eigen::Matrix3d world_from_cam;
  world_from_cam << 1, 0, 0, 0, 0, 1, 0, -1, 0;
  const std::vector<double> along = {0.0, 1.0, -1.0, 6.0};  // reference, two near, one far
  for (size_t i = 0; i < along.size(); ++i) {
    sfm::ColmapImage image;
    image.id = static_cast<int>(i) + 1;
    image.camera_id = 1;
    image.name = "view" + std::to_string(i);
    const Eigen::Vector3d center(along[i], 0, 1.5);
    image.cam_from_world = Eigen::Quaterniond(world_from_cam.transpose());
    image.translation = -(world_from_cam.transpose() * center);
    model.images.push_back(image);
  }
  int64_t id = 1;
  auto add_point = [&](const Eigen::Vector3d& xyz) {
    sfm::ColmapPoint3D point;
    point.id = id++;
    point.xyz = xyz;
    for (int image_id : {2, 3, 4}) point.track.push_back({image_id, 0});  // never the reference
    model.points.push_back(point);
  };
  for (double x = -2; x <= 8; x += 0.25) {
    for (double z = 0.2; z <= 2.8; z += 0.25) add_point({x, 1.5, z});  // the wall: 451 points
  }
  for (double x = -30; x <= 40; x += 1) {
    for (double z = 0; z <= 20; z += 1) add_point({x, 30, z});  // behind it: 1,491 points
  }
  const std::vector<api::Platform> platforms(model.images.size(), api::Platform::kBackpack);
  DenseOptions options;
  const std::vector<int> neighbors = DenseNeighbors(options, model, platforms, 0);
  ASSERT_FALSE(neighbors.empty());
  for (int j : neighbors) EXPECT_NE(j, 3) << "the view 6 m on sees the streets behind the wall";
  EXPECT_TRUE(std::find(neighbors.begin(), neighbors.end(), 1) != neighbors.end());
  EXPECT_TRUE(std::find(neighbors.begin(), neighbors.end(), 2) != neighbors.end());
}

}  // namespace
}  // namespace citymesh::dense
