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
  // DESIGN.md §3, plus the testing-only stage.
  const std::vector<std::string_view> allowed = {
      "validate", "select", "equalize", "mask",    "features", "match",    "sfm",
      "dense",    "fuse",   "mesh",     "texture", "export",   "evaluate", "testing_sleep"};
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

TEST(PipelineTest, CheckPipelineRejectsBrokenLists) {
  EXPECT_FALSE(CheckPipeline({{"a", {"b"}, 1, false}, {"b", {}, 1, false}}).ok());
  EXPECT_FALSE(CheckPipeline({{"a", {}, 1, false}, {"a", {}, 1, false}}).ok());
  EXPECT_FALSE(CheckPipeline({{"a", {}, 0, false}}).ok());
  EXPECT_FALSE(CheckPipeline({{"t", {}, 1, true}, {"a", {"t"}, 1, false}}).ok());
  EXPECT_TRUE(CheckPipeline({{"a", {}, 1, false}, {"b", {"a"}, 2, false}}).ok());
}

}  // namespace
}  // namespace citymesh::api
