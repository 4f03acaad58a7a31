#include <cstdio>
#include <filesystem>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "worker/core/progress.h"
#include "worker/core/stage.h"
#include "worker/core/task.h"
#include "worker/core/task_dir.h"

namespace citymesh::core {
namespace {
namespace fs = std::filesystem;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

fs::path FreshDir(const std::string& name) {
  fs::path dir =
      fs::temp_directory_path() / ("citymesh_core_test_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  return dir;
}

TEST(ProgressLine, IsOneJsonObjectWithClampedFraction) {
  EXPECT_EQ(ProgressLine(0.5, "image 3/6"), R"({"message":"image 3/6","progress":0.5})");
  EXPECT_EQ(ProgressLine(1.7, ""), R"({"message":"","progress":1.0})");
  EXPECT_EQ(ProgressLine(-1, "x"), R"({"message":"x","progress":0.0})");
  EXPECT_EQ(ProgressLine(std::nan(""), "x"), R"({"message":"x","progress":0.0})");
  // Invalid UTF-8 in a message must not throw.
  EXPECT_THAT(ProgressLine(0.1, "bad \xff byte"), HasSubstr("bad "));
}

TEST(JsonLinesProgress, WritesOneLinePerReport) {
  std::FILE* file = std::tmpfile();
  ASSERT_NE(file, nullptr);
  JsonLinesProgress progress(file);
  progress.Report(0.25, "a");
  progress.Report(0.5, "b \"quoted\"\nnewline");
  std::rewind(file);
  char buffer[512] = {};
  size_t n = std::fread(buffer, 1, sizeof(buffer) - 1, file);
  std::fclose(file);
  std::string text(buffer, n);
  EXPECT_EQ(text,
            "{\"message\":\"a\",\"progress\":0.25}\n"
            "{\"message\":\"b \\\"quoted\\\"\\nnewline\",\"progress\":0.5}\n");
}

TEST(SubProgress, MapsOntoParentRange) {
  RecordingProgress parent;
  SubProgress sub(parent, 0.5, 0.75);
  sub.Report(0.0, "start");
  sub.Report(1.0, "end");
  sub.Report(2.0, "beyond");
  auto entries = parent.entries();
  ASSERT_EQ(entries.size(), 3u);
  EXPECT_DOUBLE_EQ(entries[0].fraction, 0.5);
  EXPECT_DOUBLE_EQ(entries[1].fraction, 0.75);
  EXPECT_DOUBLE_EQ(entries[2].fraction, 0.75);
}

TEST(Task, RoundTripsThroughJson) {
  nlohmann::json json = {{"id", "t1"},
                         {"job_id", "j1"},
                         {"stage", "validate"},
                         {"index", 0},
                         {"count", 1},
                         {"attempt", 2},
                         {"lease_id", "L"},
                         {"lease_expires", "2026-01-01T00:00:00Z"},
                         {"heartbeat_interval_s", 2.5},
                         {"options", {{"platforms", {"aerial"}}}},
                         {"inputs",
                          {{{"name", "dataset/block.json"},
                            {"href", "/v1/worker/tasks/t1/inputs/dataset/block.json"},
                            {"sha256", "ab"},
                            {"size", 12}}}}};
  absl::StatusOr<Task> task = TaskFromJson(json);
  ASSERT_TRUE(task.ok()) << task.status();
  EXPECT_EQ(task->attempt, 2);
  EXPECT_DOUBLE_EQ(task->heartbeat_interval_s, 2.5);
  ASSERT_EQ(task->inputs.size(), 1u);
  EXPECT_EQ(task->inputs[0].size, 12);
  absl::StatusOr<Task> again = TaskFromJson(ToJson(*task));
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(ToJson(*again), ToJson(*task));
}

TEST(Task, NamesTheBadField) {
  EXPECT_THAT(TaskFromJson({{"stage", "validate"}, {"lease_id", "L"}}).status().message(),
              HasSubstr("/id is missing"));
  EXPECT_THAT(TaskFromJson({{"id", "t"}, {"stage", "v"}, {"lease_id", "L"}, {"inputs", {1}}})
                  .status()
                  .message(),
              HasSubstr("/inputs/0 must be an object"));
  EXPECT_THAT(
      TaskFromJson({{"id", "t"}, {"stage", "v"}, {"lease_id", "L"}, {"heartbeat_interval_s", 0}})
          .status()
          .message(),
      HasSubstr("heartbeat_interval_s must be positive"));
}

TEST(CheckSafeRelativeName, RejectsEscapes) {
  EXPECT_TRUE(CheckSafeRelativeName("dataset/images/a.jpg").ok());
  for (std::string_view bad : {"", "/etc/passwd", "a/../b", "..", "a//b", "a\\b", "./a", "a/"}) {
    EXPECT_FALSE(CheckSafeRelativeName(bad).ok()) << bad;
  }
  EXPECT_FALSE(CheckSafeRelativeName(std::string_view("a\0b", 3)).ok());
}

TEST(TaskDir, LaysOutInputsOutputsAndSummary) {
  fs::path root = FreshDir("layout");
  absl::StatusOr<TaskDir> dir = TaskDir::Create(root);
  ASSERT_TRUE(dir.ok()) << dir.status();
  EXPECT_TRUE(fs::is_directory(root / "inputs"));
  EXPECT_EQ(*dir->InputPath("dataset/block.json"), root / "inputs/dataset/block.json");
  EXPECT_FALSE(dir->InputPath("../x").ok());
  absl::StatusOr<fs::path> out = dir->OutputPath("sfm/cameras.txt");
  ASSERT_TRUE(out.ok());
  EXPECT_TRUE(fs::is_directory(root / "outputs/sfm"));
  ASSERT_TRUE(WriteFileAtomically(*out, "x").ok());
  ASSERT_TRUE(WriteFileAtomically(*dir->OutputPath("validate.json"), "{}").ok());
  EXPECT_THAT(*dir->ListOutputs(), ElementsAre("sfm/cameras.txt", "validate.json"));

  EXPECT_EQ(*dir->ReadSummary(), nlohmann::json::object());
  ASSERT_TRUE(dir->WriteSummary({{"images", 3}}).ok());
  EXPECT_EQ((*dir->ReadSummary())["images"], 3);

  Task task;
  task.id = "t";
  task.stage = "validate";
  task.lease_id = "L";
  ASSERT_TRUE(dir->WriteTask(task).ok());
  EXPECT_EQ(dir->ReadTask()->stage, "validate");
  fs::remove_all(root);
}

TEST(ExitCodes, DataErrorsAreNotRetryable) {
  EXPECT_EQ(ExitCodeFor(absl::OkStatus()), kStageOk);
  EXPECT_EQ(ExitCodeFor(absl::InvalidArgumentError("x")), kStageDataError);
  EXPECT_EQ(ExitCodeFor(absl::ResourceExhaustedError("x")), kStageOutOfMemory);
  EXPECT_EQ(ExitCodeFor(absl::InternalError("x")), kStageFailed);
  EXPECT_FALSE(IsRetryableExitCode(kStageDataError));
  EXPECT_TRUE(IsRetryableExitCode(kStageFailed));
  EXPECT_TRUE(IsRetryableExitCode(kStageOutOfMemory));
}

}  // namespace
}  // namespace citymesh::core
