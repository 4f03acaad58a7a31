#include "worker/sfm/adjust/georeference.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include "worker/sfm/adjust/synthetic_scene.h"

namespace citymesh::sfm {
namespace {

testing::Scene Scene(double noise_px = 0.3) {
  testing::AerialOptions options;
  options.scene.noise_px = noise_px;
  options.stations_x = options.stations_y = 3;
  options.scene.points = 300;
  options.scene.control_gcps = 5;
  return testing::MakeAerialScene(options);
}

// The true cameras, so that the only error is the similarity under test.
Reconstruction TrueModel(const testing::Scene& scene) {
  return *ReconstructionFromBlock(scene.truth, ChooseLocalOrigin(scene.truth));
}

TEST(GeoreferenceTest, RecoversAKnownSimilarity) {
  // Exact measurements: the similarity itself must then be exact (with 0.3 px noise the GCPs
  // triangulate to ~1 cm over a 30 m ring, i.e. ~0.04° of rotation, as a survey would see).
  const testing::Scene scene = Scene(0.0);
  Reconstruction rec = TrueModel(scene);
  Similarity3 truth;  // target_from_model
  truth.scale = 1.7;
  truth.rotation = Eigen::AngleAxisd(0.6, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  truth.translation = Eigen::Vector3d(120, -40, 7);
  ApplySimilarity(truth.Inverse(), rec);  // the model is now in an arbitrary frame
  GeoreferenceOptions options;
  options.check_prior_frame = false;  // a relative model: any similarity is fine
  RecordingProgress progress;
  const auto summary = RunGeoreference(options, rec, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  const Similarity3& s = summary->model_to_target;
  std::printf("scale %.8f (true %.1f), rotation error %.2e deg, RMSE %.4f m\n", s.scale,
              truth.scale, RotationAngleDeg(s.rotation, truth.rotation), summary->rmse_m);
  EXPECT_NEAR(s.scale, truth.scale, 1e-6);
  EXPECT_LT(RotationAngleDeg(s.rotation, truth.rotation), 1e-4);
  EXPECT_EQ(summary->used, 5);
  EXPECT_LT(summary->rmse_m, 1e-4);
  const testing::PoseErrors e = testing::ComparePoses(rec, scene.truth);
  EXPECT_LT(e.center_rmse_m, 1e-4);
  EXPECT_LT(e.rotation_rmse_deg, 1e-4);
  EXPECT_EQ(summary->ToJson()["gcps"].size(), 5u);
}

TEST(GeoreferenceTest, ModelInThePriorFrameNeedsNearlyNothing) {
  const testing::Scene scene = Scene();
  Reconstruction rec = TrueModel(scene);
  RecordingProgress progress;
  const auto summary = ComputeGeoreference(GeoreferenceOptions(), rec, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_NEAR(summary->model_to_target.scale, 1.0, 1e-3);
  EXPECT_LT(summary->max_shift_m, 0.05);  // GCPs triangulated to ~1 cm over a 30 m ring
}

TEST(GeoreferenceTest, FewerThanThreeTriangulableControlPointsIsAnError) {
  testing::Scene scene = Scene();
  // Keep two control points; a third one is seen by a single image only.
  std::vector<api::Gcp> control;
  for (const api::Gcp& g : scene.truth.gcps) {
    if (g.role == api::GcpRole::kControl && control.size() < 3) control.push_back(g);
  }
  control[2].observations.resize(1);
  scene.truth.gcps = control;
  Reconstruction rec = TrueModel(scene);
  RecordingProgress progress;
  const auto summary = ComputeGeoreference(GeoreferenceOptions(), rec, progress);
  ASSERT_FALSE(summary.ok());
  EXPECT_EQ(summary.status().code(), absl::StatusCode::kFailedPrecondition);
  const std::string message(summary.status().message());
  std::printf("%s\n", message.c_str());
  EXPECT_NE(message.find("at least 3"), std::string::npos);
  EXPECT_NE(message.find(control[2].id + " (1 observation"), std::string::npos);
}

TEST(GeoreferenceTest, GcpsInAnotherCrsAreReported) {
  testing::Scene scene = Scene();
  // GCP coordinates from another datum: ~100 m shift and a little rotation of the grid.
  const Eigen::Matrix3d r = Eigen::AngleAxisd(0.002, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  const Eigen::Vector3d center = scene.truth.gcps[0].xyz;
  for (api::Gcp& g : scene.truth.gcps)
    g.xyz = center + r * (g.xyz - center) + Eigen::Vector3d(-93.2, 141.7, -5.1);
  Reconstruction rec = TrueModel(scene);
  RecordingProgress progress;
  const auto summary = ComputeGeoreference(GeoreferenceOptions(), rec, progress);
  ASSERT_FALSE(summary.ok());
  const std::string message(summary.status().message());
  std::printf("%s\n", message.c_str());
  EXPECT_NE(message.find("priors in a CRS that does not fit the GCPs"), std::string::npos);
  EXPECT_NE(message.find("GCP1"), std::string::npos);
}

TEST(GeoreferenceTest, AMismeasuredGcpIsNamedOrLeftOut) {
  testing::Scene scene = Scene();
  scene.truth.gcps[2].xyz.z() += 1.5;  // a typo in the survey
  Reconstruction rec = TrueModel(scene);
  RecordingProgress progress;
  auto summary = ComputeGeoreference(GeoreferenceOptions(), rec, progress);
  ASSERT_FALSE(summary.ok());
  const std::string message(summary.status().message());
  std::printf("%s\n", message.c_str());
  EXPECT_NE(message.find("priors in a CRS that does not fit the GCPs"), std::string::npos);
  EXPECT_NE(message.find("worst: " + scene.truth.gcps[2].id), std::string::npos);

  GeoreferenceOptions tolerant;
  tolerant.allow_outlier_gcps = true;
  summary = ComputeGeoreference(tolerant, rec, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->used, 4);
  EXPECT_FALSE(summary->gcps[2].inlier);
  EXPECT_LT(summary->rmse_m, 0.02);
}

}  // namespace
}  // namespace citymesh::sfm
