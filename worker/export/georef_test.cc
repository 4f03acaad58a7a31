#include "worker/export/georef.h"

#include <gtest/gtest.h>
#include <proj.h>
#include <unistd.h>

#include <cmath>
#include <fstream>
#include <numbers>

namespace citymesh::exporter {
namespace {

// PROJ's direct EPSG:2326 → EPSG:4978 transform, built here independently of georef.cc.
Eigen::Vector3d ProjDirect(const Eigen::Vector3d& hk1980) {
  PJ_CONTEXT* ctx = proj_context_create();
  PJ* raw = proj_create_crs_to_crs(ctx, "EPSG:2326", "EPSG:4978", nullptr);
  PJ* pj = proj_normalize_for_visualization(ctx, raw);
  PJ_COORD r = proj_trans(pj, PJ_FWD, proj_coord(hk1980.x(), hk1980.y(), hk1980.z(), 0));
  proj_destroy(pj);
  proj_destroy(raw);
  proj_context_destroy(ctx);
  return {r.xyz.x, r.xyz.y, r.xyz.z};
}

Eigen::Vector3d Apply(const std::array<double, 16>& m, const Eigen::Vector3d& p) {
  Eigen::Vector3d out;
  for (int r = 0; r < 3; ++r)
    out[r] = m[r] * p.x() + m[4 + r] * p.y() + m[8 + r] * p.z() + m[12 + r];
  return out;
}

TEST(EcefPlacement, MatchesProjForHongKong1980GridPoints) {
  // Kowloon Bay, a block 600 m × 500 m × 80 m around the origin.
  Origin origin{"EPSG:2326", {839850.0, 819930.0, 5.0}};
  Eigen::AlignedBox3d box(Eigen::Vector3d(-300, -250, -5), Eigen::Vector3d(300, 250, 75));
  absl::StatusOr<EcefPlacement> placement = ComputeEcefPlacement(origin, box);
  ASSERT_TRUE(placement.ok()) << placement.status();
  const std::array<double, 16> t = placement->ColumnMajor();
  EXPECT_EQ(t[3], 0);
  EXPECT_EQ(t[7], 0);
  EXPECT_EQ(t[11], 0);
  EXPECT_EQ(t[15], 1);
  // A GCP (the block.json example's GCP01) and the box corners.
  std::vector<Eigen::Vector3d> points = {{839900.12, 819950.33, 5.21}, origin.origin_m};
  for (double x : {-300.0, 300.0}) {
    for (double y : {-250.0, 250.0}) points.push_back(origin.origin_m + Eigen::Vector3d(x, y, 60));
  }
  double worst = 0;
  for (const Eigen::Vector3d& block : points) {
    const Eigen::Vector3d via_transform = Apply(t, block - origin.origin_m);
    const Eigen::Vector3d direct = ProjDirect(block);
    worst = std::max(worst, (via_transform - direct).norm());
  }
  std::printf(
      "root transform vs PROJ: worst %.2f mm (reported %.2f mm), scale %.8f, convergence "
      "%.5f deg, centre lon/lat/h %.6f %.6f %.2f\n",
      worst * 1e3, placement->max_error_m * 1e3, placement->scale, placement->convergence_deg,
      placement->center_lon_lat_h.x(), placement->center_lon_lat_h.y(),
      placement->center_lon_lat_h.z());
  EXPECT_LT(worst, 0.01);
  // GCP01 through the transform within 1 cm of PROJ's direct transform (issue [E]).
  const Eigen::Vector3d gcp(839900.12, 819950.33, 5.21);
  EXPECT_LT((Apply(t, gcp - origin.origin_m) - ProjDirect(gcp)).norm(), 0.01);
  // Kowloon Bay is at about 114.21° E, 22.32° N.
  EXPECT_NEAR(placement->center_lon_lat_h.x(), 114.21, 0.02);
  EXPECT_NEAR(placement->center_lon_lat_h.y(), 22.32, 0.02);
  // The local z axis is the ellipsoid's up at the centre, to 10 µrad, and the scale near 1.
  const double lon = placement->center_lon_lat_h.x() * std::numbers::pi / 180;
  const double lat = placement->center_lon_lat_h.y() * std::numbers::pi / 180;
  const Eigen::Vector3d up(std::cos(lat) * std::cos(lon), std::cos(lat) * std::sin(lon),
                           std::sin(lat));
  const Eigen::Vector3d z(t[8], t[9], t[10]);
  EXPECT_NEAR(z.normalized().dot(up), 1.0, 1e-8);
  EXPECT_NEAR(placement->scale, 1.0, 2e-4);
  EXPECT_LT(std::abs(placement->convergence_deg), 0.1);
}

// Over a 2 km block the affine root transform alone misses PROJ by centimetres (curvature);
// the export bends tile content to compensate (ExportOptions::tiles_exact_georeference).
TEST(EcefPlacement, ReportsTheCurvatureErrorOfLargeBlocks) {
  Origin origin{"EPSG:2326", {839850.0, 819930.0, 5.0}};
  Eigen::AlignedBox3d box(Eigen::Vector3d(-1000, -1000, 0), Eigen::Vector3d(1000, 1000, 100));
  absl::StatusOr<EcefPlacement> placement = ComputeEcefPlacement(origin, box);
  ASSERT_TRUE(placement.ok());
  std::printf("2 km block: affine root transform max error %.1f mm\n",
              placement->max_error_m * 1e3);
  EXPECT_GT(placement->max_error_m, 0.02);
  EXPECT_LT(placement->max_error_m, 0.2);
}

TEST(EcefPlacement, LocalFrameHasNoPlacement) {
  Origin origin{"LOCAL", {0, 0, 0}};
  Eigen::AlignedBox3d box(Eigen::Vector3d(-1, -1, -1), Eigen::Vector3d(1, 1, 1));
  EXPECT_FALSE(ComputeEcefPlacement(origin, box).ok());
  EXPECT_FALSE(CrsToEcef::Create("EPSG:999999").ok());
}

TEST(ReadOriginJson, ErrorsNameFileAndField) {
  const std::string path = "/tmp/citymesh_origin_test_" + std::to_string(::getpid()) + ".json";
  auto write = [&](const char* text) { std::ofstream(path) << text; };
  write(R"({"crs": "EPSG:2326", "origin": [839850.5, 819930.25, 5]})");
  absl::StatusOr<Origin> o = ReadOriginJson(path);
  ASSERT_TRUE(o.ok()) << o.status();
  EXPECT_EQ(o->crs, "EPSG:2326");
  EXPECT_EQ(o->origin_m, Eigen::Vector3d(839850.5, 819930.25, 5));
  EXPECT_TRUE(o->georeferenced());
  write(R"({"crs": "EPSG:2326", "origin": [1, 2]})");
  EXPECT_NE(ReadOriginJson(path).status().message().find("'origin'"), std::string::npos);
  write(R"({"origin": [1, 2, 3]})");
  EXPECT_NE(ReadOriginJson(path).status().message().find("'crs'"), std::string::npos);
  write("not json");
  EXPECT_NE(ReadOriginJson(path).status().message().find(path), std::string::npos);
  std::remove(path.c_str());
  EXPECT_EQ(ReadOriginJson(path).status().code(), absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace citymesh::exporter
