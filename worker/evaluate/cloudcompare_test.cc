// Our unsigned cloud-to-mesh distance (surface_distance.h) against CloudCompare's C2M_DIST on
// the same cloud and mesh (issue [G] "Must show": mean absolute difference ≤ 1 mm). CloudCompare
// is the tool the paper measured with (3.2). Skipped when CloudCompare is not installed
// (deploy/install-deps.sh installs Debian's cloudcompare).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <random>
#include <sstream>

#include "worker/dense/cloud/cloud.h"
#include "worker/dense/cloud/ply.h"
#include "worker/evaluate/surface_distance.h"

namespace citymesh::evaluate {
namespace {

namespace fs = std::filesystem;

// A wavy 30 m × 30 m terrain with a 6 m block standing on it: slopes, creases, edges and
// corners, where nearest-triangle search is easiest to get wrong.
dense::TriangleMesh Terrain() {
  dense::TriangleMesh mesh;
  const int n = 60;
  const double step = 30.0 / n;
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) {
      const double x = i * step, y = j * step;
      mesh.vertices.emplace_back(x, y, 1.5 * std::sin(0.4 * x) * std::cos(0.3 * y));
    }
  }
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      const uint32_t a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
      mesh.faces.push_back({a, b, d});
      mesh.faces.push_back({a, d, c});
    }
  }
  const uint32_t base = static_cast<uint32_t>(mesh.vertices.size());
  for (double z : {-2.0, 6.0}) {
    for (auto [x, y] : {std::pair{12.0, 12.0}, {18.0, 12.0}, {18.0, 18.0}, {12.0, 18.0}}) {
      mesh.vertices.emplace_back(x, y, z);
    }
  }
  const std::vector<std::array<uint32_t, 3>> box = {{4, 5, 6}, {4, 6, 7}, {0, 1, 5}, {0, 5, 4},
                                                    {1, 2, 6}, {1, 6, 5}, {2, 3, 7}, {2, 7, 6},
                                                    {3, 0, 4}, {3, 4, 7}};
  for (const auto& f : box) mesh.faces.push_back({base + f[0], base + f[1], base + f[2]});
  return mesh;
}

TEST(CloudCompare, UnsignedCloudToMeshDistanceAgreesWithinOneMillimetre) {
  if (std::system("command -v CloudCompare > /dev/null 2>&1") != 0) {
    GTEST_SKIP() << "CloudCompare not installed (deploy/install-deps.sh installs cloudcompare)";
  }
  const fs::path dir =
      fs::temp_directory_path() / ("citymesh_cloudcompare_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const dense::TriangleMesh mesh = Terrain();
  ASSERT_TRUE(dense::WriteMeshPly(dir / "mesh.ply", mesh).ok());
  // Points scattered 0–1.2 m around the surface (both sides), like LiDAR against a mesh with
  // errors, and some over the block's roof and beside its walls.
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> xy(0.5, 29.5), off(-1.2, 1.2), h(-1.5, 7.0);
  std::vector<Eigen::Vector3d> points;
  for (int k = 0; k < 20000; ++k) {
    const double x = xy(rng), y = xy(rng);
    points.emplace_back(x, y, 1.5 * std::sin(0.4 * x) * std::cos(0.3 * y) + off(rng));
  }
  for (int k = 0; k < 2000; ++k) points.emplace_back(11.0 + 8.0 * (k % 100) / 100, 11.5, h(rng));
  std::vector<dense::PlyColumn> columns = {{"x", dense::PlyType::kFloat32, {}},
                                           {"y", dense::PlyType::kFloat32, {}},
                                           {"z", dense::PlyType::kFloat32, {}}};
  for (Eigen::Vector3d& p : points) {
    p = p.cast<float>().cast<double>();  // what the float file holds is what both measure
    for (int k = 0; k < 3; ++k) columns[k].values.push_back(p[k]);
  }
  ASSERT_TRUE(dense::WritePly(dir / "cloud.ply", columns).ok());

  const std::string cmd = "cd " + dir.string() +
                          " && QT_QPA_PLATFORM=offscreen CloudCompare -SILENT -NO_TIMESTAMP "
                          "-C_EXPORT_FMT ASC -PREC 8 -SEP SPACE -ADD_HEADER -O cloud.ply -O "
                          "mesh.ply -C2M_DIST > cloudcompare.log 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << "see " << (dir / "cloudcompare.log");
  std::ifstream asc(dir / "cloud_C2M_DIST.asc");
  ASSERT_TRUE(asc) << "CloudCompare wrote no cloud_C2M_DIST.asc in " << dir;
  std::string line;
  std::getline(asc, line);  // header: //X Y Z C2M absolute distances...
  std::vector<double> theirs;
  std::vector<Eigen::Vector3d> their_points;
  while (std::getline(asc, line)) {
    std::istringstream row(line);
    double x, y, z, d;
    if (row >> x >> y >> z >> d) {
      their_points.emplace_back(x, y, z);
      theirs.push_back(std::abs(d));  // CloudCompare 2.11 signs by the triangle's normal
    }
  }
  ASSERT_EQ(theirs.size(), points.size());
  absl::StatusOr<std::vector<double>> ours = PointToMeshDistances(points, mesh);
  ASSERT_TRUE(ours.ok()) << ours.status();
  double sum = 0, worst = 0;
  for (size_t i = 0; i < points.size(); ++i) {
    ASSERT_LT((their_points[i] - points[i]).norm(), 1e-4) << "CloudCompare reordered points";
    const double diff = std::abs((*ours)[i] - theirs[i]);
    sum += diff;
    worst = std::max(worst, diff);
  }
  const double mean_abs_diff = sum / points.size();
  std::cout << "{\"points\": " << points.size() << ", \"mean_abs_diff_m\": " << mean_abs_diff
            << ", \"max_abs_diff_m\": " << worst << "}\n";
  EXPECT_LE(mean_abs_diff, 0.001);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace citymesh::evaluate
