// The presets plan what issue 3 asks of them, checked on the plan alone (--dry-run, seconds):
// `city` has >= 2,000 images of all three platforms and GCP targets large enough to be measured
// at its coarser aerial GSD.
#include <gtest/gtest.h>

#include "tests/sim/simulate.h"

namespace citymesh::sim::testing {
namespace {

SimulateSummary DryRun(const std::string& preset, double aerial_resolution_scale = 1.0) {
  SimulateOptions o;
  o.preset = preset;
  o.seed = 1;
  o.dry_run = true;
  o.quiet = true;
  o.aerial_resolution_scale = aerial_resolution_scale;
  return Simulate(o);
}

TEST(Presets, CityHasTwoThousandImagesOfEveryPlatform) {
  const SimulateSummary s = DryRun("city");
  EXPECT_GE(s.images, 2000);
  EXPECT_EQ(s.images, s.aerial + s.mms + s.backpack);
  EXPECT_GT(s.aerial, 500);
  EXPECT_GT(s.mms, 500);
  EXPECT_GT(s.backpack, 500);
}

TEST(Presets, CityLotTargetsAreMeasurable) {
  // Most city GCPs lie on lots no street platform passes, so the aerial images must resolve
  // them: with the 0.8 m targets of the small presets only 8 of 153 were seen twice.
  const SimulateSummary s = DryRun("city");
  ASSERT_GT(s.gcps, 100);
  EXPECT_GE(s.gcps_observed, s.gcps * 95 / 100) << s.gcps_observed << " of " << s.gcps;
  EXPECT_GT(s.gcp_observations, 10 * s.gcps);
}

TEST(Presets, TinyAndSmallObserveMostTargets) {
  for (const char* preset : {"tiny", "small"}) {
    const SimulateSummary s = DryRun(preset);
    EXPECT_GE(s.gcps_observed, s.gcps / 2) << preset;
    EXPECT_LE(s.gcps_observed, s.gcps) << preset;
  }
}

TEST(Presets, AerialResolutionKeepsThePlanAndResolvesMoreTargets) {
  // Same footprint, twice the pixels: the same images, and targets of twice the pixel size.
  const SimulateSummary base = DryRun("tiny"), fine = DryRun("tiny", 2.0);
  EXPECT_EQ(fine.images, base.images);
  EXPECT_EQ(fine.aerial, base.aerial);
  EXPECT_GE(fine.gcps_observed, base.gcps_observed);
  SimulateOptions bad;
  bad.dry_run = true;
  bad.aerial_resolution_scale = 10;
  EXPECT_THROW(bad.Check(), std::invalid_argument);
}

}  // namespace
}  // namespace citymesh::sim::testing
