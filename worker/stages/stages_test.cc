#include <unistd.h>

#include <filesystem>
#include <new>

#include "api/pipeline.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "worker/core/task_dir.h"
#include "worker/stages/registry.h"
#include "worker/stages/stage_exec.h"
#include "worker/stages/stage_io.h"

namespace citymesh::stages {
namespace {
namespace fs = std::filesystem;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

TEST(StageRegistry, BuiltinStagesAreInThePipeline) {
  EXPECT_THAT(BuiltinStages(false).Names(),
              ElementsAre("validate", "features", "match", "sfm", "select", "equalize", "mask",
                          "dense", "fuse", "mesh",
                          "texture", "export", "evaluate"));
  StageRegistry with_tests = BuiltinStages(true);
  EXPECT_THAT(with_tests.Names(),
              ElementsAre("validate", "features", "match", "sfm", "select", "equalize", "mask",
                          "dense", "fuse", "mesh",
                          "texture", "export", "evaluate", "testing_sleep"));
  EXPECT_TRUE(with_tests.Find("testing_sleep")->testing_only);
  for (const std::string& name : with_tests.Names()) {
    EXPECT_NE(api::FindStage(name), nullptr) << name;
  }
}

TEST(StageRegistry, RefusesUnknownAndDuplicateNames) {
  StageRegistry registry;
  auto noop = [](const core::StageContext&) -> absl::StatusOr<nlohmann::json> { return nullptr; };
  EXPECT_FALSE(registry.Register("no_such_stage", noop).ok());
  EXPECT_TRUE(registry.Register("validate", noop).ok());
  EXPECT_EQ(registry.Register("validate", noop).code(), absl::StatusCode::kAlreadyExists);
}

class StageExecTest : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() /
            ("citymesh_stages_test_" + std::to_string(::getpid()) + "_" +
             ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(root_);
    dir_ = *core::TaskDir::Create(root_);
    task_.id = "t1";
    task_.lease_id = "L";
  }
  void TearDown() override { fs::remove_all(root_); }
  int Exec(const StageRegistry& registry, std::string stage) {
    task_.stage = stage;
    EXPECT_TRUE(dir_->WriteTask(task_).ok());
    return RunStageExec(registry, stage, root_, progress_);
  }

  fs::path root_;
  std::optional<core::TaskDir> dir_;
  core::Task task_;
  RecordingProgress progress_;
};

TEST_F(StageExecTest, UnknownStageIsAUsageError) {
  EXPECT_EQ(Exec(BuiltinStages(false), "testing_sleep"), core::kStageUsageError);
}

TEST_F(StageExecTest, TestingSleepWritesSummaryAndOutput) {
  task_.index = 1;
  task_.count = 2;
  task_.options = {{"testing", {{"seconds", 0.2}}}};
  ASSERT_EQ(Exec(BuiltinStages(true), "testing_sleep"), core::kStageOk);
  EXPECT_EQ((*dir_->ReadSummary())["index"], 1);
  EXPECT_THAT(*dir_->ListOutputs(), ElementsAre("testing/sleep-1.json"));
  EXPECT_FALSE(progress_.entries().empty());
}

TEST_F(StageExecTest, TestingSleepFailuresMapToExitCodes) {
  task_.options = {{"testing", {{"seconds", 0}, {"fail", "boom"}}}};
  EXPECT_EQ(Exec(BuiltinStages(true), "testing_sleep"), core::kStageFailed);
  task_.options["testing"]["fail_data_error"] = true;
  EXPECT_EQ(Exec(BuiltinStages(true), "testing_sleep"), core::kStageDataError);
  task_.options = {{"testing", {{"seconds", "long"}}}};
  EXPECT_EQ(Exec(BuiltinStages(true), "testing_sleep"), core::kStageDataError);
}

TEST_F(StageExecTest, ValidateOfBrokenDatasetIsADataErrorWithItsSummary) {
  fs::create_directories(root_ / "inputs/dataset");
  core::WriteFileAtomically(root_ / "inputs/dataset/block.json", "{\"format\": 3}").IgnoreError();
  EXPECT_EQ(Exec(BuiltinStages(false), "validate"), core::kStageDataError);
  absl::StatusOr<nlohmann::json> summary = core::ReadJsonFile(root_ / "outputs/validate.json");
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ((*summary)["ok"], false);
  EXPECT_GE((*summary)["error_count"], 1);
}

TEST_F(StageExecTest, OutOfMemoryAndExceptionsBecomeExitCodes) {
  StageRegistry registry;
  ASSERT_TRUE(registry
                  .Register("validate",
                            [](const core::StageContext&) -> absl::StatusOr<nlohmann::json> {
                              throw std::bad_alloc();
                            })
                  .ok());
  EXPECT_EQ(Exec(registry, "validate"), core::kStageOutOfMemory);
  StageRegistry throwing;
  ASSERT_TRUE(throwing
                  .Register("validate",
                            [](const core::StageContext&) -> absl::StatusOr<nlohmann::json> {
                              throw std::runtime_error("library exploded");
                            })
                  .ok());
  EXPECT_EQ(Exec(throwing, "validate"), core::kStageFailed);
}

// Every task reports its time and peak memory (issue [G]): in the task summary and in the stage's
// summary artifact, which is all the evaluate stage receives of earlier stages.
TEST_F(StageExecTest, ResourcesGoIntoTheSummaryAndTheSummaryArtifact) {
  StageRegistry registry;
  ASSERT_TRUE(registry
                  .Register("validate",
                            [](const core::StageContext& context) {
                              std::vector<char> touched(64 << 20, 1);  // 64 MiB resident
                              return WriteSummaryArtifact(context.dir, "validate.json",
                                                          {{"touched", touched[12345]}});
                            })
                  .ok());
  ASSERT_EQ(Exec(registry, "validate"), core::kStageOk);
  const nlohmann::json summary = *dir_->ReadSummary();
  ASSERT_TRUE(summary.contains("resources")) << summary.dump();
  EXPECT_GE(summary["resources"]["peak_rss_mb"].get<double>(), 64.0);
  EXPECT_GE(summary["resources"]["seconds"].get<double>(), 0.0);
  EXPECT_GE(summary["resources"]["cpu_seconds"].get<double>(), 0.0);
  absl::StatusOr<nlohmann::json> artifact = core::ReadJsonFile(root_ / "outputs/validate.json");
  ASSERT_TRUE(artifact.ok());
  EXPECT_EQ((*artifact)["resources"], summary["resources"]);
  EXPECT_EQ((*artifact)["touched"], 1);
}

TEST_F(StageExecTest, EvaluateOptionsAreCheckedWithTheirPointer) {
  fs::create_directories(root_ / "inputs/dataset");
  task_.options = {{"evaluate", {{"histogram_bins", 0}}}};
  EXPECT_EQ(Exec(BuiltinStages(false), "evaluate"), core::kStageDataError);
  task_.options = {{"evaluate", {{"histogram_binz", 20}}}};
  EXPECT_EQ(Exec(BuiltinStages(false), "evaluate"), core::kStageDataError);
}

}  // namespace
}  // namespace citymesh::stages
