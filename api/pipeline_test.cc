#include "api/pipeline.h"

#include <gtest/gtest.h>

namespace citymesh::api {
namespace {

TEST(PipelineTest, StagesAreAValidDagInOrder) {
  EXPECT_TRUE(CheckPipeline(PipelineStages()).ok()) << CheckPipeline(PipelineStages());
  ASSERT_FALSE(PipelineStages().empty());
  EXPECT_EQ(PipelineStages().front().name, "validate");
}

TEST(PipelineTest, FindStage) {
  const StageSpec* v = FindStage("validate");
  ASSERT_NE(v, nullptr);
  EXPECT_FALSE(v->testing_only);
  EXPECT_TRUE(v->depends_on.empty());
  const StageSpec* t = FindStage("testing_sleep");
  ASSERT_NE(t, nullptr);
  EXPECT_TRUE(t->testing_only);
  EXPECT_EQ(t->depends_on, std::vector<std::string_view>{"validate"});
  EXPECT_EQ(FindStage("sfm_typo"), nullptr);
}

TEST(PipelineTest, NamesAreFromTheDesign) {
  // DESIGN.md §3's names, plus the testing-only stage, in DAG order: the pre-processing
  // stages run after sfm (issue [F]: selection needs the sparse aerial cloud, moving objects
  // and colour tie points need the poses), although the design's table lists them first.
  const std::vector<std::string_view> allowed = {
      "validate", "features", "match", "sfm",     "select", "equalize",  "mask",
      "dense",    "fuse",     "mesh",  "texture", "export", "evaluate", "testing_sleep"};
  std::size_t last = 0;
  for (const StageSpec& s : PipelineStages()) {
    auto it = std::find(allowed.begin(), allowed.end(), s.name);
    ASSERT_NE(it, allowed.end()) << s.name;
    std::size_t index = static_cast<std::size_t>(it - allowed.begin());
    if (!s.testing_only) {
      EXPECT_GE(index, last) << s.name << " out of DESIGN.md order";
      last = index;
    }
  }
}

// Dense and texture read the pre-processing artifacts (kept images, colour tables, masks);
// features must not, because it is reused per dataset keyed by its own options member only
// (server/app/scheduler.cc ReuseStage): depending on select/equalize/mask options would make a
// reused features result stale.
TEST(PipelineTest, PreprocessingFeedsDenseAndTextureButNotFeatures) {
  for (std::string_view consumer : {"dense", "texture"}) {
    const StageSpec* s = FindStage(consumer);
    ASSERT_NE(s, nullptr);
    for (std::string_view pre : {"select", "equalize", "mask"}) {
      EXPECT_NE(std::find(s->depends_on.begin(), s->depends_on.end(), pre), s->depends_on.end())
          << consumer << " does not depend on " << pre;
    }
  }
  const StageSpec* features = FindStage("features");
  ASSERT_NE(features, nullptr);
  EXPECT_TRUE(features->reusable_per_dataset);
  EXPECT_EQ(features->depends_on, std::vector<std::string_view>{"validate"});
  for (std::string_view pre : {"select", "equalize", "mask"}) {
    const StageSpec* s = FindStage(pre);
    ASSERT_NE(s, nullptr);
    EXPECT_EQ(s->depends_on, std::vector<std::string_view>{"sfm"}) << pre;
  }
}

TEST(PipelineTest, CheckPipelineRejectsBrokenLists) {
  EXPECT_FALSE(CheckPipeline({{"a", {"b"}, 1, false}, {"b", {}, 1, false}}).ok());
  EXPECT_FALSE(CheckPipeline({{"a", {}, 1, false}, {"a", {}, 1, false}}).ok());
  EXPECT_FALSE(CheckPipeline({{"a", {}, 0, false}}).ok());
  EXPECT_FALSE(CheckPipeline({{"t", {}, 1, true}, {"a", {"t"}, 1, false}}).ok());
  EXPECT_TRUE(CheckPipeline({{"a", {}, 1, false}, {"b", {"a"}, 2, false}}).ok());
}

}  // namespace
}  // namespace citymesh::api
