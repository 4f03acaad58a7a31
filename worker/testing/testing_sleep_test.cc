#include "worker/testing/testing_sleep.h"

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace citymesh::testing_stage {
namespace {
using ::testing::HasSubstr;

TEST(TestingSleepOptions, ReadsJobOptions) {
  auto options = TestingSleepOptionsFromJson(
      {{"seconds", 0.2}, {"fail", "boom"}, {"fail_attempts", 1}, {"memory_mb", 3}, {"tasks", 2}});
  ASSERT_TRUE(options.ok()) << options.status();
  EXPECT_DOUBLE_EQ(options->seconds, 0.2);
  EXPECT_EQ(options->fail_message, "boom");
  EXPECT_EQ(options->memory_mb, 3);
  EXPECT_TRUE(TestingSleepOptionsFromJson(nullptr).ok());
  EXPECT_EQ(TestingSleepOptionsFromJson({{"fail", true}})->fail_message,
            "testing_sleep failed on request");
}

TEST(TestingSleepOptions, NamesTheBadField) {
  EXPECT_THAT(TestingSleepOptionsFromJson({{"seconds", "x"}}).status().message(),
              HasSubstr("testing.seconds"));
  EXPECT_THAT(TestingSleepOptionsFromJson({{"seconds", -1}}).status().message(),
              HasSubstr("testing.seconds"));
  EXPECT_THAT(TestingSleepOptionsFromJson({{"fail", 3}}).status().message(),
              HasSubstr("testing.fail"));
  EXPECT_THAT(TestingSleepOptionsFromJson({{"crash", 1}}).status().message(),
              HasSubstr("testing.crash"));
}

TEST(RunTestingSleep, SleepsReportingProgress) {
  TestingSleepOptions options;
  options.seconds = 0.35;
  options.memory_mb = 2;
  RecordingProgress progress;
  auto summary = RunTestingSleep(options, {.index = 1, .count = 2, .attempt = 1}, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_GE(summary->slept_s, 0.35);
  EXPECT_EQ(summary->allocated_mb, 2);
  auto entries = progress.entries();
  ASSERT_GE(entries.size(), 4u);
  EXPECT_DOUBLE_EQ(entries.back().fraction, 1.0);
  EXPECT_THAT(entries.front().message, HasSubstr("task 2/2"));
  EXPECT_EQ(summary->ToJson()["stage"], "testing_sleep");
}

TEST(RunTestingSleep, FailsOnRequestOnlyInTheGivenAttempts) {
  TestingSleepOptions options;
  options.seconds = 0;
  options.fail_message = "asked to fail";
  options.fail_attempts = 1;
  RecordingProgress progress;
  absl::Status first = RunTestingSleep(options, {.attempt = 1}, progress).status();
  EXPECT_EQ(first.code(), absl::StatusCode::kInternal);
  EXPECT_EQ(first.message(), "asked to fail");
  EXPECT_TRUE(RunTestingSleep(options, {.attempt = 2}, progress).ok());
  options.fail_as_data_error = true;
  EXPECT_EQ(RunTestingSleep(options, {.attempt = 1}, progress).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(RunTestingSleepDeathTest, CrashesOnRequest) {
  TestingSleepOptions options;
  options.seconds = 0;
  options.crash = true;
  RecordingProgress progress;
  EXPECT_DEATH(RunTestingSleep(options, {}, progress).IgnoreError(), "");
}

}  // namespace
}  // namespace citymesh::testing_stage
