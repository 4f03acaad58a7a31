#include "worker/dense/fuse/fuse.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <random>

namespace citymesh::dense {
namespace {

// A scene of axis-aligned boxes, ray-cast exactly: ground, one building, and a parked car that
// only some views see (it drove off before the others were taken).
struct Box {
  Eigen::Vector3d min, max;
};
const Box kGround{{-40, -40, -1}, {40, 40, 0}};
const Box kBuilding{{10, -12, 0}, {14, 12, 8}};
const Box kCar{{6, -1, 0}, {7.5, 1, 1.5}};

double RayBox(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, const Box& box) {
  double t0 = 0, t1 = 1e9;
  for (int k = 0; k < 3; ++k) {
    if (std::abs(dir[k]) < 1e-12) {
      if (origin[k] < box.min[k] || origin[k] > box.max[k]) return -1;
      continue;
    }
    double a = (box.min[k] - origin[k]) / dir[k], b = (box.max[k] - origin[k]) / dir[k];
    if (a > b) std::swap(a, b);
    t0 = std::max(t0, a);
    t1 = std::min(t1, b);
  }
  return t0 <= t1 && t0 > 1e-9 ? t0 : -1;
}

double DistanceToBoxSurface(const Eigen::Vector3d& p, const Box& box) {
  const Eigen::Vector3d outside =
      (box.min - p).cwiseMax(p - box.max).cwiseMax(Eigen::Vector3d::Zero());
  if (outside.norm() > 0) return outside.norm();
  return (p - box.min).cwiseMin(box.max - p).minCoeff();
}

double DistanceToScene(const Eigen::Vector3d& p, bool with_car) {
  double d = std::min(DistanceToBoxSurface(p, kGround), DistanceToBoxSurface(p, kBuilding));
  return with_car ? std::min(d, DistanceToBoxSurface(p, kCar)) : d;
}

// world_from_cam for a camera looking along `forward` with image y pointing along `down`.
Eigen::Matrix3d LookRotation(Eigen::Vector3d forward, Eigen::Vector3d down) {
  forward.normalize();
  down = (down - down.dot(forward) * forward).normalized();
  Eigen::Matrix3d r;
  r.col(0) = down.cross(forward);
  r.col(1) = down;
  r.col(2) = forward;
  return r;
}

FuseView Render(api::Platform platform, const Eigen::Vector3d& center, const Eigen::Matrix3d& r,
                double f, int width, int height, bool car, double relative_noise,
                std::mt19937* rng) {
  FuseView view;
  view.image = "view";
  view.platform = platform;
  view.width = width;
  view.height = height;
  view.fx = view.fy = f;
  view.cx = width / 2.0;
  view.cy = height / 2.0;
  view.world_from_cam = r;
  view.center = center;
  view.depth_m.assign(width * height, 0);
  view.sigma_m.assign(width * height, 0);
  view.rgb.assign(width * height, {200, 100, 50});
  std::normal_distribution<double> noise(0, 1);
  for (int row = 0; row < height; ++row) {
    for (int col = 0; col < width; ++col) {
      const Eigen::Vector3d ray_cam((col + 0.5 - view.cx) / f, (row + 0.5 - view.cy) / f, 1);
      const Eigen::Vector3d dir = r * ray_cam;
      double t = 1e9;
      for (const Box* box : {&kGround, &kBuilding, car ? &kCar : nullptr}) {
        if (box == nullptr) continue;
        const double hit = RayBox(center, dir, *box);
        if (hit > 0) t = std::min(t, hit);
      }
      if (t > 200) continue;
      const double depth = t;  // ray_cam has z = 1, so t is the depth along z
      const double sigma = relative_noise * depth;
      view.depth_m[row * width + col] = static_cast<float>(depth + sigma * noise(*rng));
      view.sigma_m[row * width + col] = static_cast<float>(sigma);
    }
  }
  return view;
}

// Terrestrial views along the street in front of the building (the car is seen by the three
// middle ones only), and nadir aerial views over it.
std::vector<FuseView> MakeScene(std::mt19937* rng) {
  std::vector<FuseView> views;
  for (int y = -6; y <= 6; ++y) {
    const bool sees_car = std::abs(y) <= 1;
    views.push_back(Render(y % 2 == 0 ? api::Platform::kMms : api::Platform::kBackpack,
                           {2, double(y), 2}, LookRotation({1, 0, -0.15}, {0, 0, -1}), 200, 320,
                           240, sees_car, 0.002, rng));
  }
  for (int x = -4; x <= 20; x += 6) {
    for (int y = -8; y <= 8; y += 8) {
      views.push_back(Render(api::Platform::kAerial, {double(x), double(y), 50},
                             LookRotation({0, 0, -1}, {0, -1, 0}), 500, 320, 240, false, 0.001,
                             rng));
    }
  }
  return views;
}

bool InCar(const Eigen::Vector3f& p) {
  return p.x() > 5.9 && p.x() < 7.6 && std::abs(p.y()) < 1.1 && p.z() > 0.1 && p.z() < 1.6;
}

class FuseTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::mt19937 rng(5);
    views_ = MakeScene(&rng);
  }
  std::vector<FuseView> views_;
  RecordingProgress progress_;
};

TEST_F(FuseTest, FusedPointsLieOnTheTrueSurfaceAndTheCarIsGone) {
  FuseOptions options;
  DenseCloud cloud;
  absl::StatusOr<FuseSummary> summary = RunFuse(options, {.views = views_, .output_file = {}}, progress_, &cloud);
  ASSERT_TRUE(summary.ok()) << summary.status();
  ASSERT_GT(cloud.points.size(), 5000u);
  std::vector<double> distances;
  int car_points = 0;
  for (const CloudPoint& p : cloud.points) {
    distances.push_back(DistanceToScene(p.position.cast<double>(), false));
    car_points += InCar(p.position);
    EXPECT_NEAR(p.normal.norm(), 1.0, 1e-3);
  }
  std::sort(distances.begin(), distances.end());
  // Terrestrial σ ≈ 2 mm · depth ≈ 1–2 cm; averaging over views makes it smaller.
  EXPECT_LT(distances[distances.size() / 2], 0.01);
  EXPECT_LT(distances[distances.size() * 95 / 100], 0.05);
  EXPECT_EQ(car_points, 0) << summary->ToJson().dump();
  EXPECT_GT(summary->removed_depth_conflict, 500);
  // The nadir views see the façade at a grazing angle; those points go.
  EXPECT_GT(summary->removed_aerial_grazing, 0);
  // The ground in front of the building is seen by both platforms; the terrestrial points are
  // the more accurate and stay.
  EXPECT_GT(summary->removed_redundant_aerial, 0);
  EXPECT_GT(summary->points_per_platform[0], 100);  // roofs and far ground stay aerial
  EXPECT_GT(summary->points_per_platform[1], 1000);
  EXPECT_GT(summary->points_per_platform[2], 1000);
  EXPECT_FALSE(progress_.entries().empty());
  EXPECT_DOUBLE_EQ(progress_.entries().back().fraction, 1.0);
}

TEST_F(FuseTest, WithoutTheDepthConflictTestTheMovingCarStays) {
  FuseOptions options;
  options.terrestrial_depth_conflict = false;
  DenseCloud cloud;
  ASSERT_TRUE(RunFuse(options, {.views = views_, .output_file = {}}, progress_, &cloud).ok());
  int car_points = 0;
  for (const CloudPoint& p : cloud.points) car_points += InCar(p.position);
  // The three views that saw the car agree with each other, so consistency alone keeps it.
  EXPECT_GT(car_points, 50);
}

TEST_F(FuseTest, ConsistencyRemovesPointsOnlyOneViewMeasured) {
  // Wrong depths in one view (a blob 2 m in front of the wall) agree with no other view.
  FuseView& view = views_[6];
  for (int row = 100; row < 140; ++row) {
    for (int col = 140; col < 180; ++col) view.depth_m[row * view.width + col] *= 0.7f;
  }
  FuseOptions options;
  options.terrestrial_depth_conflict = false;
  DenseCloud cloud;
  absl::StatusOr<FuseSummary> summary = RunFuse(options, {.views = views_, .output_file = {}}, progress_, &cloud);
  ASSERT_TRUE(summary.ok());
  int off_surface = 0;
  for (const CloudPoint& p : cloud.points) {
    if (!InCar(p.position) && DistanceToScene(p.position.cast<double>(), true) > 0.3) ++off_surface;
  }
  EXPECT_LT(off_surface, 5);
  EXPECT_GT(summary->removed_inconsistent, 300);
}

TEST_F(FuseTest, WritesTheCloudFile) {
  const std::filesystem::path file =
      std::filesystem::temp_directory_path() / ("fuse_test_" + std::to_string(::getpid()) + ".ply");
  absl::StatusOr<FuseSummary> summary =
      RunFuse(FuseOptions{}, {.views = views_, .output_file = file}, progress_);
  ASSERT_TRUE(summary.ok());
  absl::StatusOr<DenseCloud> read = ReadCloudPly(file);
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(static_cast<int64_t>(read->points.size()), summary->points);
  std::filesystem::remove(file);
}

TEST(FuseOptionsTest, CheckNamesTheField) {
  FuseOptions options;
  options.pixel_step = 0;
  EXPECT_NE(options.Check().message().find("pixel_step"), std::string::npos);
  options = FuseOptions{};
  options.max_grazing_angle_deg = 120;
  EXPECT_NE(options.Check().message().find("max_grazing_angle_deg"), std::string::npos);
  EXPECT_TRUE(FuseOptions{}.Check().ok());
}

TEST(FuseInputsTest, AMismatchedViewIsAnErrorNamingIt) {
  FuseView view;
  view.image = "images/mms/0001.jpg";
  view.width = 4;
  view.height = 4;
  view.fx = view.fy = 10;
  view.depth_m.assign(15, 1.0f);
  RecordingProgress progress;
  absl::Status status = RunFuse(FuseOptions{}, {.views = {view}, .output_file = {}}, progress).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(status.message().find("images/mms/0001.jpg"), std::string::npos) << status;
}

}  // namespace
}  // namespace citymesh::dense
