#include "worker/sfm/reconstruct/align.h"

#include <gtest/gtest.h>

#include <random>

namespace citymesh::sfm {
namespace {

// Points of a street block seen by rays from aerial cameras 120 m up; the terrestrial copy of the
// points is displaced by a known heading error and translation.
std::vector<RayLink> MakeLinks(const Eigen::Matrix3d& rotation, const Eigen::Vector3d& pivot,
                               const Eigen::Vector3d& translation, int count, double outliers,
                               std::mt19937& rng) {
  std::uniform_real_distribution<double> x(-30, 30), z(0, 20), unit(0, 1);
  std::normal_distribution<double> noise(0, 0.03);
  std::vector<RayLink> links;
  for (int i = 0; i < count; ++i) {
    const Eigen::Vector3d truth(x(rng), x(rng), z(rng));
    const Eigen::Vector3d camera(x(rng) * 2, x(rng) * 2, 120);
    RayLink link;
    link.ray_origin = camera;
    link.ray_direction = (truth - camera).normalized();
    // source such that rotation · (source − pivot) + pivot + translation = truth
    link.terrestrial_point = rotation.transpose() * (truth - pivot - translation) + pivot +
                             Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
    if (unit(rng) < outliers) link.terrestrial_point += Eigen::Vector3d(x(rng), x(rng), z(rng));
    links.push_back(link);
  }
  return links;
}

TEST(AlignPointsToRays, RecoversTranslationAndHeadingDespiteOutliers) {
  std::mt19937 rng(5);
  const Eigen::Matrix3d rotation =
      Eigen::AngleAxisd(1.0 * M_PI / 180, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  const Eigen::Vector3d translation(1.8, -2.4, 0.9);
  std::vector<RayLink> links =
      MakeLinks(rotation, Eigen::Vector3d::Zero(), translation, 200, 0.2, rng);
  RayAlignment alignment = AlignPointsToRays(links, {});
  ASSERT_TRUE(alignment.ok);
  EXPECT_GT(alignment.inliers, 140);
  EXPECT_LT(alignment.inliers, 180);  // the 20 % outliers stay out
  EXPECT_NEAR(alignment.heading_deg, 1.0, 0.05);
  // The pivot is the links' centroid; the motion must map the true points, whatever the pivot.
  for (int i = 0; i < 20; ++i) {
    const Eigen::Vector3d p(i, -i, 3);
    const Eigen::Vector3d expected = rotation * p + translation;
    EXPECT_LT((alignment.Apply(p) - expected).norm(), 0.1) << i;
  }
  EXPECT_LT(alignment.rms_distance_m, 0.1);
}

TEST(AlignPointsToRays, RefusesTooFewOrInconsistentLinks) {
  std::mt19937 rng(9);
  std::vector<RayLink> few = MakeLinks(Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero(),
                                       Eigen::Vector3d(1, 1, 0), 4, 0, rng);
  EXPECT_FALSE(AlignPointsToRays(few, {}).ok);
  std::vector<RayLink> random = MakeLinks(Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero(),
                                          Eigen::Vector3d(1, 1, 0), 100, 1.0, rng);
  RayAlignment r = AlignPointsToRays(random, {.inlier_distance_m = 0.05});
  EXPECT_FALSE(r.ok) << r.inliers;
}

// A street's links: façade points seen by the one oblique direction that looks at them, so the
// rays are nearly parallel and say little about the move along them. The prior keeps that part
// of the move near zero (where GNSS put the part) while the links fix the rest.
TEST(AlignPointsToRays, PriorHoldsTheMoveAlongNearlyParallelRays) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> along(-15, 15), up(1, 12), jitter(-0.005, 0.005);
  std::normal_distribution<double> noise(0, 0.03);
  const Eigen::Vector3d truth_translation(0.4, -0.3, 0.2);
  const Eigen::Vector3d view = Eigen::Vector3d(0, 1, -1).normalized();  // from the south, 45° down
  std::vector<RayLink> links;
  for (int i = 0; i < 60; ++i) {
    const Eigen::Vector3d truth(along(rng), 10, up(rng));  // on the façade y = 10
    const Eigen::Vector3d direction =
        (view + Eigen::Vector3d(jitter(rng), jitter(rng), jitter(rng))).normalized();
    RayLink link;
    link.ray_origin = truth - 100 * direction;
    link.ray_direction = direction;
    link.terrestrial_point =
        truth - truth_translation + Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
    links.push_back(link);
  }
  RayAlignmentOptions options;
  options.translation_sigma_m = Eigen::Vector3d(1.0, 1.0, 1.5);
  options.heading_sigma_deg = 0.15;
  const RayAlignment alignment = AlignPointsToRays(links, options);
  ASSERT_TRUE(alignment.ok);
  EXPECT_GT(alignment.inliers, 55);
  const Eigen::Vector3d error = alignment.translation - truth_translation;
  // Across the rays the links decide, to a few centimetres ...
  EXPECT_LT((error - view * view.dot(error)).norm(), 0.05) << error.transpose();
  // ... along them the move stays of the order of the prior, not metres.
  EXPECT_LT(std::abs(view.dot(alignment.translation)), 0.5) << alignment.translation.transpose();
  // The a-posteriori σ says so: east (across the rays) fixed, north and up (along) not.
  EXPECT_LT(alignment.translation_sigma_m.x(), 0.05);
  EXPECT_GT(alignment.translation_sigma_m.y(), 0.3);
  EXPECT_GT(alignment.translation_sigma_m.z(), 0.3);
  EXPECT_LT(std::abs(alignment.heading_deg), 0.5);
}

}  // namespace
}  // namespace citymesh::sfm
