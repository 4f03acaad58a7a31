// ctest dense/middlebury: the issue-5 goal on the real Aloe pair — our bad-2.0 (invalid counted
// as bad) at most 0.8 × OpenCV StereoSGBM's, both computed in this run.
#include "tests/bench/dense/middlebury.h"

#include <cstdlib>
#include <filesystem>
#include <iostream>

#include "gtest/gtest.h"

namespace citymesh::dense::bench {
namespace {

std::filesystem::path DataDir() {
  if (const char* dir = std::getenv("CITYMESH_MIDDLEBURY_DIR")) return dir;
  const char* source = std::getenv("CITYMESH_SOURCE_DIR");
  return std::filesystem::path(source ? source : ".") / ".." / "shared" / "data" /
         "middlebury-aloe";
}

TEST(Middlebury, OursBeatsOpenCvSgbmByTheIssueMargin) {
  MiddleburyOptions options;
  options.data_dir = DataDir();
  if (!std::filesystem::exists(options.data_dir / "aloeGT.png")) {
    GTEST_SKIP() << "no Middlebury data at " << options.data_dir;
  }
  options.downsample = 1;
  auto result = RunMiddlebury(options);
  ASSERT_TRUE(result.ok()) << result.status();
  std::cout << result->dump() << "\n";
  const auto& j = *result;
  EXPECT_LE(j["ratio_bad2_ours_over_opencv"].get<double>(), 0.8);
  // Guards against winning by a broken baseline: OpenCV's figure is ~32 % (DESIGN.md §7).
  EXPECT_GT(j["opencv"]["bad2_all"].get<double>(), 0.2);
  EXPECT_LT(j["opencv"]["bad2_all"].get<double>(), 0.45);
  // Without the hole filling our measured pixels must still be mostly right.
  EXPECT_LT(j["ours"]["bad2_valid_unfilled"].get<double>(), 0.08);
}

}  // namespace
}  // namespace citymesh::dense::bench
