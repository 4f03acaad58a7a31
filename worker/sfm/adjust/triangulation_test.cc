#include "worker/sfm/adjust/triangulation.h"

#include <gtest/gtest.h>

#include "worker/sfm/adjust/synthetic_scene.h"

namespace citymesh::sfm {
namespace {

// The scene with the TRUE cameras as current estimate.
Reconstruction TrueReconstruction(const testing::Scene& scene) {
  return *ReconstructionFromBlock(scene.truth, ChooseLocalOrigin(scene.truth));
}

TEST(TriangulationTest, TrueCamerasGiveAccuratePoints) {
  testing::AerialOptions options;
  options.stations_x = options.stations_y = 3;
  options.scene.points = 800;
  const testing::Scene scene = testing::MakeAerialScene(options);
  Reconstruction rec = TrueReconstruction(scene);
  RecordingProgress progress;
  const auto summary = TriangulateTracks(TriangulationOptions(), scene.tracks, rec, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->tracks, scene.tracks.size());
  EXPECT_GT(summary->triangulated, 0.9 * scene.tracks.size());
  EXPECT_EQ(summary->triangulated + summary->rejected.size(), summary->tracks);
  // Points are appended in track order, skipping the rejected ones.
  double sum_sq = 0;
  std::vector<double> errors;
  size_t p = 0, r = 0;
  for (size_t t = 0; t < scene.tracks.size(); ++t) {
    if (r < summary->rejected.size() && summary->rejected[r] == t) {
      ++r;
      continue;
    }
    errors.push_back((rec.points[p++].xyz + rec.origin - scene.points[t]).norm());
    sum_sq += errors.back() * errors.back();
  }
  const double rmse = std::sqrt(sum_sq / p);
  std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
  const double median = errors[errors.size() / 2];
  std::printf("triangulated %zu of %zu, point error median %.4f m, RMSE %.4f m, %s\n",
              summary->triangulated, summary->tracks, median, rmse,
              summary->ToJson().dump().c_str());
  // GSD 3.75 cm (nadir) and 0.3 px noise; the RMSE holds far oblique points with small angles.
  EXPECT_LT(median, 0.02);
  EXPECT_LT(rmse, 0.15);
  EXPECT_LT(ComputeReprojectionStats(rec).rmse_px, 0.45);
}

// Two cameras 10 m apart looking down from 50 m at the origin.
Reconstruction TwoCameras(double baseline_m) {
  Reconstruction rec;
  ReconSensor sensor;
  sensor.intrinsics.width = 1000, sensor.intrinsics.height = 1000;
  sensor.intrinsics.params[0] = sensor.intrinsics.params[1] = 1000;
  sensor.intrinsics.params[2] = sensor.intrinsics.params[3] = 500;
  sensor.calibration = sensor.intrinsics;
  rec.sensors.push_back(sensor);
  for (double x : {-baseline_m / 2, baseline_m / 2}) {
    ReconImage image;
    image.sensor = 0;
    image.pose.center = Eigen::Vector3d(x, 0, 50);
    image.pose.world_from_cam = Eigen::Vector3d(1, -1, -1).asDiagonal();  // nadir
    rec.images.push_back(image);
  }
  return rec;
}

std::vector<Observation> Project(const Reconstruction& rec, const Eigen::Vector3d& x) {
  std::vector<Observation> obs;
  for (int i = 0; i < static_cast<int>(rec.images.size()); ++i) {
    obs.push_back({i, 0, *ProjectWorldPoint(rec.IntrinsicsOf(i), rec.images[i].pose, x)});
  }
  return obs;
}

// The σ of a check point's intersection follows the ray geometry: two nadir views from 50 m
// (f 1000 px, 0.5 px per measurement) give σZ ≈ H²/(f·B)·√2·σ = 0.177 m at B = 10 m and four
// times less at B = 40 m, σX ≈ H/f·σ/√2 = 0.018 m for both.
TEST(TriangulationTest, CheckPointSigmaFollowsTheBaseline) {
  for (double baseline : {10.0, 40.0}) {
    Reconstruction rec = TwoCameras(baseline);
    for (ReconImage& image : rec.images) image.registered = true;
    ReconGcp gcp;
    gcp.id = "CHK";
    gcp.role = api::GcpRole::kCheck;
    gcp.xyz = Eigen::Vector3d(0.5, -0.3, 0);
    for (const Observation& o : Project(rec, gcp.xyz)) gcp.observations.push_back({o.image, o.uv_px});
    rec.gcps.push_back(gcp);
    const std::vector<GcpResidual> r =
        TriangulateGcps(TriangulationOptions(), rec, api::GcpRole::kCheck, 0.5);
    ASSERT_EQ(r.size(), 1u);
    ASSERT_TRUE(r[0].estimated);
    EXPECT_LT(r[0].delta_m.norm(), 1e-6);
    const double want_z = 2500.0 / (1000.0 * baseline) * std::sqrt(2.0) * 0.5;
    EXPECT_NEAR(r[0].sigma_m.z(), want_z, 0.1 * want_z) << baseline;
    EXPECT_NEAR(r[0].sigma_m.x(), 0.05 * 0.5 / std::sqrt(2.0), 0.004) << baseline;
    const GcpRmse rmse = ComputeGcpRmse(r);
    EXPECT_NEAR(rmse.expected_rmse_3d_m, r[0].sigma_m.norm(), 1e-12);
  }
}

TEST(TriangulationTest, RejectionReasons) {
  TriangulationOptions options;
  options.drop_outlier_observations = false;
  TriangulatedPoint point;
  Reconstruction rec = TwoCameras(10.0);
  const Eigen::Vector3d x(1, 2, 3);
  EXPECT_EQ(TriangulateObservations(options, rec, Project(rec, x), &point),
            TriangulationOutcome::kOk);
  EXPECT_LT((point.xyz - x).norm(), 1e-6);
  EXPECT_GT(point.max_angle_deg, 10.0);

  EXPECT_EQ(TriangulateObservations(options, rec, {Project(rec, x)[0]}, &point),
            TriangulationOutcome::kTooFewViews);

  std::vector<Observation> bad = Project(rec, x);
  bad[1].uv_px.y() += 30;  // inconsistent with the epipolar geometry
  EXPECT_EQ(TriangulateObservations(options, rec, bad, &point), TriangulationOutcome::kLargeError);

  // Mirrored measurements make the rays diverge: the lines meet above (behind) the cameras.
  std::vector<Observation> mirrored = Project(rec, Eigen::Vector3d(0, 0, 20));
  for (Observation& o : mirrored) o.uv_px = Eigen::Vector2d(1000, 1000) - o.uv_px;
  EXPECT_EQ(TriangulateObservations(options, rec, mirrored, &point),
            TriangulationOutcome::kNegativeDepth);

  Reconstruction narrow = TwoCameras(0.2);  // 0.2 m baseline at ~47 m: 0.24°
  EXPECT_EQ(TriangulateObservations(options, narrow, Project(narrow, x), &point),
            TriangulationOutcome::kSmallAngle);

  Reconstruction same = TwoCameras(0.0);  // identical rays: nothing to intersect
  EXPECT_EQ(TriangulateObservations(options, same, Project(same, x), &point),
            TriangulationOutcome::kSmallAngle);
  TriangulationOptions any_angle = options;
  any_angle.min_angle_deg = 0;
  EXPECT_EQ(TriangulateObservations(any_angle, same, Project(same, x), &point),
            TriangulationOutcome::kDegenerate);

  // An unregistered image does not count.
  rec.images[1].registered = false;
  EXPECT_EQ(TriangulateObservations(options, rec, Project(rec, x), &point),
            TriangulationOutcome::kTooFewViews);
}

TEST(TriangulationTest, OutlyingObservationsAreDroppedAndCounted) {
  Reconstruction rec = TwoCameras(10.0);
  ReconImage third = rec.images[0];
  third.pose.center = Eigen::Vector3d(0, 8, 50);
  rec.images.push_back(third);
  const Eigen::Vector3d x(1, 2, 3);
  std::vector<Observation> obs = Project(rec, x);
  obs[2].uv_px.x() += 40;
  RecordingProgress progress;
  const auto summary = TriangulateTracks(TriangulationOptions(), {obs}, rec, progress);
  ASSERT_TRUE(summary.ok());
  EXPECT_EQ(summary->triangulated, 1u);
  EXPECT_EQ(summary->observations_dropped, 1u);
  ASSERT_EQ(rec.points.size(), 1u);
  EXPECT_EQ(rec.points[0].track.size(), 2u);
  EXPECT_LT((rec.points[0].xyz - x).norm(), 1e-6);
}

TEST(TriangulationTest, FilterAndRetriangulateAfterPosesMoved) {
  Reconstruction rec = TwoCameras(10.0);
  ReconImage third = rec.images[0];
  third.pose.center = Eigen::Vector3d(0, 8, 50);
  rec.images.push_back(third);
  RecordingProgress progress;
  std::vector<std::vector<Observation>> tracks;
  for (int i = 0; i < 10; ++i) tracks.push_back(Project(rec, Eigen::Vector3d(i, -i, 0.5 * i)));
  ASSERT_TRUE(TriangulateTracks(TriangulationOptions(), tracks, rec, progress).ok());
  ASSERT_EQ(rec.points.size(), 10u);
  // An "adjustment" moves image 2 by 1 m: its observations no longer fit.
  rec.images[2].pose.center.x() += 1.0;
  FilterOptions filter;
  filter.max_reprojection_error_px = 4.0;
  const FilterSummary f = FilterObservations(filter, rec);
  EXPECT_EQ(f.observations_removed, 10u);
  EXPECT_EQ(f.points_removed, 0u);
  for (const Point3D& p : rec.points) EXPECT_EQ(p.track.size(), 2u);
  // Re-triangulation from the two consistent views keeps every point.
  const auto again = RetriangulatePoints(TriangulationOptions(), rec);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->triangulated, 10u);
  EXPECT_EQ(rec.points.size(), 10u);
  TriangulationOptions bad;
  bad.max_reprojection_error_px = 0;
  EXPECT_NE(bad.Check().message().find("max_reprojection_error_px"), std::string::npos);
}

}  // namespace
}  // namespace citymesh::sfm
