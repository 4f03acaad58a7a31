#include "worker/sfm/adjust/bundle_adjustment.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdio>

#include "worker/sfm/adjust/georeference.h"
#include "worker/sfm/adjust/synthetic_scene.h"

namespace citymesh::sfm {
namespace {

using testing::AerialOptions;
using testing::ComparePoses;
using testing::MakeAerialScene;
using testing::MakeStreetScene;
using testing::PoseErrors;
using testing::Scene;
using testing::StartReconstruction;
using testing::StreetOptions;

void Print(const char* what, const PoseErrors& e) {
  std::printf(
      "%-28s images %3d centre RMSE %.4f m (max %.4f, vertical %.4f, mean %.4f %.4f %.4f) "
      "rotation RMSE %.5f deg (max %.5f)\n",
      what, e.images, e.center_rmse_m, e.center_max_m, e.center_rmse_vertical_m,
      e.mean_center_error_m.x(), e.mean_center_error_m.y(), e.mean_center_error_m.z(),
      e.rotation_rmse_deg, e.rotation_max_deg);
}

double MaxFocalError(const Reconstruction& rec, const api::Block& truth) {
  double worst = 0;
  for (size_t s = 0; s < rec.sensors.size(); ++s) {
    worst = std::max(worst, std::abs(rec.sensors[s].intrinsics.fx() - truth.sensors[s].fx));
    worst = std::max(worst, std::abs(rec.sensors[s].intrinsics.cx() - truth.sensors[s].cx));
    worst = std::max(worst, std::abs(rec.sensors[s].intrinsics.cy() - truth.sensors[s].cy));
  }
  return worst;
}

// The σ of the simulated measurements: weights as a survey would set them. The synthetic
// scenes' calibration is 1 % off (a factory calibration), so the focal prior is loose.
BundleOptions SimulatedNoise() {
  BundleOptions options;
  options.observation_sigma_px = 0.3;
  options.gcp_sigma_px = 0.3;
  options.focal_sigma_px = 100;
  return options;
}

TEST(BundleAdjustmentTest, AerialWithGcpsAndPriorsRecoversPosesAndIntrinsics) {
  AerialOptions options;
  options.scene.points = 6000;
  options.scene.control_gcps = 10;  // the datum (height) comes from them: 6 leave ~5 mm
  const Scene scene = MakeAerialScene(options);
  const Reconstruction start = StartReconstruction(scene);
  const PoseErrors before = ComparePoses(start, scene.truth);
  const double focal_before = MaxFocalError(start, scene.truth);
  Print("aerial before (GNSS)", before);
  EXPECT_GT(focal_before, 5.0);
  RecordingProgress progress;
  for (bool rig : {false, true}) {
    Reconstruction rec = start;
    BundleOptions ba = SimulatedNoise();
    ba.rig_constraint = rig;
    const auto summary = RunBundleAdjustment(ba, rec, progress);
    ASSERT_TRUE(summary.ok()) << summary.status();
    const PoseErrors after = ComparePoses(rec, scene.truth);
    Print(rig ? "aerial after, rig" : "aerial after, free cameras", after);
    std::printf(
        "  intrinsics max |error| fx/cx/cy: before %.2f px, after %.3f px; %s; check RMSE "
        "%.4f m; %zu observations, %.2f s\n",
        focal_before, MaxFocalError(rec, scene.truth), summary->brief_report.c_str(),
        summary->check.rmse_3d_m, summary->observations, summary->seconds);
    // Deterministic scene; both stay just under 1 cm, dominated by a common vertical offset of
    // 5-7 mm (focal length / flying height correlation against the GCP and GNSS datum).
    EXPECT_LT(after.center_rmse_m, 0.01);
    EXPECT_LT(after.rotation_rmse_deg, 0.01);
    EXPECT_LT(MaxFocalError(rec, scene.truth), 1.0);
    EXPECT_LT(summary->after.rmse_px, 0.5);
    EXPECT_EQ(summary->control_points, 10);
    EXPECT_EQ(summary->check_points, 3);
    EXPECT_EQ(summary->check.points, 3);
    EXPECT_LT(summary->check.rmse_3d_m, 0.02);
  }
  EXPECT_FALSE(progress.entries().empty());
}

Scene SmallAerial(uint64_t seed = 2) {
  AerialOptions options;
  options.stations_x = 3, options.stations_y = 3;
  options.scene.points = 1200;
  options.scene.seed = seed;
  return MakeAerialScene(options);
}

TEST(BundleAdjustmentTest, RobustLossCopesWithGrossOutliers) {
  AerialOptions options;
  options.scene.points = 6000;
  options.scene.outlier_fraction = 0.05;
  const Scene scene = MakeAerialScene(options);
  ASSERT_GT(scene.outliers, 1000u);
  // A loose first triangulation keeps the outliers in the tracks: the adjustment must cope.
  const Reconstruction start = StartReconstruction(scene, 100.0);
  RecordingProgress progress;

  Reconstruction plain = start;
  BundleOptions least_squares = SimulatedNoise();
  least_squares.loss = RobustLoss::kNone;
  least_squares.filter_max_error_px = 0;
  ASSERT_TRUE(RunBundleAdjustment(least_squares, plain, progress).ok());

  Reconstruction robust = start;
  const auto summary = RunBundleAdjustment(SimulatedNoise(), robust, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  const PoseErrors e_plain = ComparePoses(plain, scene.truth);
  const PoseErrors e_robust = ComparePoses(robust, scene.truth);
  Print("outliers, least squares", e_plain);
  Print("outliers, Cauchy + filter", e_robust);
  std::printf("outliers injected %zu, observations removed %zu, RMSE after %.3f px\n",
              scene.outliers, summary->filtered.observations_removed, summary->after.rmse_px);
  EXPECT_LT(e_robust.center_rmse_m, 0.02);
  EXPECT_LT(e_robust.rotation_rmse_deg, 0.012);
  EXPECT_LT(e_robust.center_rmse_m, 0.5 * e_plain.center_rmse_m);
  EXPECT_GT(summary->filtered.observations_removed, scene.outliers / 2);
  EXPECT_LT(summary->after.rmse_px, 0.5);
}

TEST(BundleAdjustmentTest, RigConstraintImprovesStreetPoses) {
  StreetOptions options;
  options.stations = 15;
  options.scene.points = 700;  // sparse tie points: where a rig helps most
  options.scene.control_gcps = 3;
  const Scene scene = MakeStreetScene(options);
  Reconstruction start = StartReconstruction(scene);
  const PoseErrors initial = ComparePoses(start, scene.truth);
  // As the sfm stage does: the similarity to the control points first (GNSS is metres off), so
  // that the adjustment starts near its solution.
  RecordingProgress georeference_progress;
  const auto georeference = RunGeoreference(GeoreferenceOptions(), start, georeference_progress);
  ASSERT_TRUE(georeference.ok()) << georeference.status();
  const PoseErrors georeferenced = ComparePoses(start, scene.truth);
  std::printf("street: %zu tracks, %zu points, %zu observations, RMSE %.2f px; GCP obs:",
              scene.tracks.size(), start.points.size(), start.NumObservations(),
              ComputeReprojectionStats(start).rmse_px);
  for (const api::Gcp& g : scene.block.gcps)
    std::printf(" %s %zu", g.id.c_str(), g.observations.size());
  std::printf("\n");
  RecordingProgress progress;
  Reconstruction free_cameras = start, rig = start;
  BundleOptions ba = SimulatedNoise();
  const auto s_free = RunBundleAdjustment(ba, free_cameras, progress);
  ASSERT_TRUE(s_free.ok()) << s_free.status();
  ba.rig_constraint = true;
  const auto s_rig = RunBundleAdjustment(ba, rig, progress);
  ASSERT_TRUE(s_rig.ok()) << s_rig.status();
  const PoseErrors e_free = ComparePoses(free_cameras, scene.truth);
  const PoseErrors e_rig = ComparePoses(rig, scene.truth);
  Print("street initial (GNSS)", initial);
  Print("street after similarity", georeferenced);
  Print("street, cameras free", e_free);
  Print("street, rig constraint", e_rig);
  std::printf("street: %d stations, %d rig cameras, check RMSE free %.4f m, rig %.4f m\n",
              s_rig->rig_stations, s_rig->rig_cameras, s_free->check.rmse_3d_m,
              s_rig->check.rmse_3d_m);
  std::printf("free: %s\nrig: %s\n", s_free->ToJson()["ceres"].dump().c_str(),
              s_rig->ToJson()["ceres"].dump().c_str());
  EXPECT_EQ(s_rig->rig_stations, options.stations);
  EXPECT_EQ(s_rig->rig_cameras, 4);
  EXPECT_LT(e_free.center_rmse_m, 0.1 * initial.center_rmse_m);
  EXPECT_LT(e_rig.center_rmse_m, e_free.center_rmse_m);
  EXPECT_LT(e_rig.rotation_rmse_deg, e_free.rotation_rmse_deg);
  EXPECT_LT(s_rig->check.rmse_3d_m, 0.02);
  EXPECT_LT(s_free->check.rmse_3d_m, 0.02);
}

// A rig camera without a single tie point (the backpack's front camera deep in the alley) is in
// no residual; it must still follow its station with the calibrated extrinsic, and its stale
// pose must not leak into that extrinsic (it did: 2.9 m off on tiny seed 7).
TEST(BundleAdjustmentTest, RigCameraWithoutObservationsFollowsItsStation) {
  StreetOptions options;
  options.stations = 12;
  options.scene.points = 700;
  options.scene.control_gcps = 3;
  const Scene scene = MakeStreetScene(options);
  Reconstruction rec = StartReconstruction(scene);
  RecordingProgress progress;
  ASSERT_TRUE(RunGeoreference(GeoreferenceOptions(), rec, progress).ok());
  const int blind_sensor = rec.images[1].sensor;
  ASSERT_NE(blind_sensor, rec.images[0].sensor);
  for (Point3D& point : rec.points) {
    std::erase_if(point.track,
                  [&](const Observation& o) { return rec.images[o.image].sensor == blind_sensor; });
  }
  int blind = 0;
  for (ReconImage& image : rec.images) {
    if (image.sensor != blind_sensor) continue;
    image.pose.center += Eigen::Vector3d(3.0, -2.0, 1.0);  // where an earlier step left it
    ++blind;
  }
  ASSERT_GT(blind, 5);
  BundleOptions ba = SimulatedNoise();
  ba.rig_constraint = true;
  const auto summary = RunBundleAdjustment(ba, rec, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  // Each blind camera against a station mate with tie points: the true offset between them.
  int compared = 0;
  for (size_t i = 0; i < rec.images.size(); ++i) {
    if (rec.images[i].sensor != blind_sensor) continue;
    for (size_t j = 0; j < rec.images.size(); ++j) {
      if (rec.images[j].sensor == blind_sensor || rec.images[j].time != rec.images[i].time ||
          rec.images[j].rig != rec.images[i].rig) {
        continue;
      }
      const Eigen::Vector3d estimated = rec.images[i].pose.center - rec.images[j].pose.center;
      const Eigen::Vector3d truth = scene.truth.images[i].center - scene.truth.images[j].center;
      EXPECT_LT((estimated - truth).norm(), 0.02) << rec.images[i].file;
      const Eigen::Matrix3d relative = rec.images[j].pose.world_from_cam.transpose() *
                                       rec.images[i].pose.world_from_cam;
      const Eigen::Matrix3d true_relative = scene.truth.images[j].world_from_cam.transpose() *
                                            scene.truth.images[i].world_from_cam;
      EXPECT_LT(Eigen::AngleAxisd(relative * true_relative.transpose()).angle() * 180 / M_PI, 0.2)
          << rec.images[i].file;
      ++compared;
      break;
    }
  }
  EXPECT_EQ(compared, blind);
}

TEST(BundleAdjustmentTest, CheckPointsAreNotUsedByTheAdjustment) {
  const Scene scene = SmallAerial();
  Scene moved = scene;
  int check = -1;
  for (size_t g = 0; g < moved.block.gcps.size(); ++g) {
    if (moved.block.gcps[g].role == api::GcpRole::kCheck) {
      check = static_cast<int>(g);
      moved.block.gcps[g].xyz += Eigen::Vector3d(1.0, -0.5, 0.25);  // a wrong check point
      break;
    }
  }
  ASSERT_GE(check, 0);
  Reconstruction a = StartReconstruction(scene), b = StartReconstruction(moved);
  RecordingProgress progress;
  BundleOptions options = SimulatedNoise();
  options.num_threads = 1;  // one summation order: the two runs agree to rounding
  const auto sa = RunBundleAdjustment(options, a, progress);
  const auto sb = RunBundleAdjustment(options, b, progress);
  ASSERT_TRUE(sa.ok() && sb.ok());
  for (size_t i = 0; i < a.images.size(); ++i) {
    EXPECT_LT((a.images[i].pose.center - b.images[i].pose.center).norm(), 1e-9);
    // (not RotationAngleDeg: its acos cannot resolve below ~1e-6°)
    EXPECT_LT((a.images[i].pose.world_from_cam - b.images[i].pose.world_from_cam).norm(), 1e-10);
  }
  // A 1 m error at σ 5 mm would change the cost by ~10⁴ if the check point were in it.
  EXPECT_NEAR(sa->final_cost, sb->final_cost, 1e-9 * sa->final_cost);
  // ... while its residual moves by exactly the displacement.
  const std::string id = scene.block.gcps[check].id;
  const auto find = [&](const BundleSummary& s) {
    for (const GcpResidual& r : s.check_residuals) {
      if (r.id == id) return r;
    }
    return GcpResidual();
  };
  ASSERT_TRUE(find(*sa).estimated && find(*sb).estimated);
  EXPECT_LT((find(*sa).delta_m - find(*sb).delta_m - Eigen::Vector3d(1.0, -0.5, 0.25)).norm(),
            1e-9);
  EXPECT_LT(find(*sa).delta_m.norm(), 0.03);
  EXPECT_GT(sa->check.rmse_3d_m, 0.0);
  EXPECT_GT(sb->check.rmse_3d_m, 0.3);
  EXPECT_GE(sa->check.rmse_3d_m, sa->check.rmse_horizontal_m);
  EXPECT_GE(sa->check.rmse_3d_m, sa->check.rmse_vertical_m);
}

TEST(BundleAdjustmentTest, RelativeBlockWithoutPriorsOrGcpsFixesTheGauge) {
  const Scene scene = SmallAerial(3);
  Reconstruction rec = StartReconstruction(scene);
  // Known calibration: without priors and GCPs the focal length would be (nearly) free.
  for (size_t s = 0; s < rec.sensors.size(); ++s) {
    rec.sensors[s].intrinsics = Intrinsics::FromSensor(scene.truth.sensors[s]);
  }
  BundleOptions options = SimulatedNoise();
  options.use_pose_priors = false;
  options.use_control_points = false;
  options.refine_intrinsics = false;
  RecordingProgress progress;
  const Pose first = rec.images[0].pose;
  const auto summary = RunBundleAdjustment(options, rec, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  std::printf("gauge: %s; RMSE %.3f px\n", summary->gauge.c_str(), summary->after.rmse_px);
  EXPECT_NE(summary->gauge.find("first pose fixed"), std::string::npos);
  EXPECT_EQ(summary->center_priors, 0);
  EXPECT_EQ(summary->control_points, 0);
  EXPECT_LT((rec.images[0].pose.center - first.center).norm(), 1e-12);
  EXPECT_EQ(summary->termination, "CONVERGENCE");
  EXPECT_LT(summary->after.rmse_px, 0.5);
}

TEST(BundleAdjustmentTest, EverySolverReachesTheSameSolution) {
  const Scene scene = SmallAerial(4);
  const Reconstruction start = StartReconstruction(scene);
  RecordingProgress progress;
  std::vector<Reconstruction> results;
  for (BundleLinearSolver solver :
       {BundleLinearSolver::kDenseSchur, BundleLinearSolver::kSparseSchur,
        BundleLinearSolver::kIterativeSchur}) {
    Reconstruction rec = start;
    BundleOptions options = SimulatedNoise();
    options.linear_solver = solver;
    const auto summary = RunBundleAdjustment(options, rec, progress);
    ASSERT_TRUE(summary.ok()) << summary.status();
    EXPECT_EQ(summary->linear_solver, BundleLinearSolverName(solver));
    std::printf("%s: %d iterations, %.2f s, final cost %.6f\n", summary->linear_solver.c_str(),
                summary->iterations, summary->solver_seconds, summary->final_cost);
    results.push_back(std::move(rec));
  }
  for (size_t r = 1; r < results.size(); ++r) {
    for (size_t i = 0; i < start.images.size(); ++i) {
      EXPECT_LT((results[r].images[i].pose.center - results[0].images[i].pose.center).norm(), 1e-4);
    }
  }
  // kAuto picks by size.
  Reconstruction rec = start;
  BundleOptions options = SimulatedNoise();
  options.dense_schur_max_poses = 5;
  const auto summary = RunBundleAdjustment(options, rec, progress);
  ASSERT_TRUE(summary.ok());
  EXPECT_EQ(summary->linear_solver, "SPARSE_SCHUR");
}

TEST(BundleAdjustmentTest, OptionsAreChecked) {
  BundleOptions options;
  EXPECT_TRUE(options.Check().ok());
  options.observation_sigma_px = 0;
  EXPECT_NE(options.Check().message().find("observation_sigma_px"), std::string::npos);
  options = BundleOptions();
  options.sparse_schur_max_poses = 1;
  EXPECT_NE(options.Check().message().find("sparse_schur_max_poses"), std::string::npos);
  options = BundleOptions();
  options.passes = 0;
  EXPECT_FALSE(options.Check().ok());
  // Calibration prior σ: 0 turns a group's prior off; negative or NaN is an error naming it.
  options = BundleOptions();
  options.focal_sigma_px = 0;
  EXPECT_TRUE(options.Check().ok());
  options.radial_sigma = -0.01;
  EXPECT_NE(options.Check().message().find("radial_sigma"), std::string::npos);
  options = BundleOptions();
  options.principal_point_sigma_px = std::nan("");
  EXPECT_NE(options.Check().message().find("principal_point_sigma_px"), std::string::npos);
  Reconstruction empty;
  RecordingProgress progress;
  EXPECT_EQ(RunBundleAdjustment(BundleOptions(), empty, progress).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

TEST(BundleAdjustmentTest, SummaryJsonHasTheReportFields) {
  const Scene scene = SmallAerial(5);
  Reconstruction rec = StartReconstruction(scene);
  RecordingProgress progress;
  const auto summary = RunBundleAdjustment(SimulatedNoise(), rec, progress);
  ASSERT_TRUE(summary.ok());
  const nlohmann::json j = summary->ToJson();
  EXPECT_EQ(j["registered_by_platform"]["aerial"], 45);
  EXPECT_TRUE(j["ceres"]["brief_report"].get<std::string>().starts_with("Ceres Solver Report"));
  EXPECT_GT(j["reprojection_before"]["rmse_px"].get<double>(),
            j["reprojection_after"]["rmse_px"].get<double>());
  EXPECT_TRUE(j["reprojection_after"]["by_platform"].contains("aerial"));
  EXPECT_EQ(j["check_residuals"].size(), 3u);
  EXPECT_EQ(j["check_residuals"][0]["delta_m"].size(), 3u);
}

// A ~1000-image block with each solver; run by hand:
//   sfm_bundle_adjustment_test --gtest_also_run_disabled_tests --gtest_filter='*Timing*'
TEST(BundleAdjustmentTest, DISABLED_Timing1000Images) {
  AerialOptions options;
  options.stations_x = 20, options.stations_y = 10;  // 200 stations × 5 cameras
  options.scene.points = 40000;
  const Scene scene = MakeAerialScene(options);
  const Reconstruction start = StartReconstruction(scene);
  std::printf("images %zu points %zu observations %zu\n", start.images.size(), start.points.size(),
              start.NumObservations());
  RecordingProgress progress;
  for (BundleLinearSolver solver :
       {BundleLinearSolver::kSparseSchur, BundleLinearSolver::kIterativeSchur,
        BundleLinearSolver::kDenseSchur}) {
    Reconstruction rec = start;
    BundleOptions ba = SimulatedNoise();
    ba.linear_solver = solver;
    ba.passes = 1;
    const auto summary = RunBundleAdjustment(ba, rec, progress);
    ASSERT_TRUE(summary.ok());
    const PoseErrors e = ComparePoses(rec, scene.truth);
    std::printf("%s: %d iterations, solver %.1f s, total %.1f s, centre RMSE %.4f m, %s\n",
                summary->linear_solver.c_str(), summary->iterations, summary->solver_seconds,
                summary->seconds, e.center_rmse_m, summary->termination.c_str());
  }
}

}  // namespace
}  // namespace citymesh::sfm
