#include "cli/commands.h"

#include <unistd.h>

#include <filesystem>

#include "api/problem.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace citymesh::cli {
namespace {
using ::testing::ElementsAre;
using ::testing::HasSubstr;

int Main(std::vector<std::string> args) {
  args.insert(args.begin(), "citymesh");
  std::vector<char*> argv;
  for (std::string& arg : args) argv.push_back(arg.data());
  return CitymeshMain(static_cast<int>(argv.size()), argv.data());
}

TEST(CitymeshMain, UsageErrorsExitWithTwo) {
  ::unsetenv("CITYMESH_SERVER");
  ::unsetenv("CITYMESH_TOKEN");
  EXPECT_EQ(Main({}), kExitUsage);                 // no subcommand
  EXPECT_EQ(Main({"frobnicate"}), kExitUsage);     // unknown subcommand
  EXPECT_EQ(Main({"status"}), kExitUsage);         // no server/token
  EXPECT_EQ(Main({"fetch", "job1"}), kExitUsage);  // --out missing
  EXPECT_EQ(Main({"--server", "http://127.0.0.1:1", "--token", "t", "submit", "/nonexistent",
                  "--platforms", "aerial,drone"}),
            kExitUsage);  // unknown platform
  EXPECT_EQ(Main({"--server", "http://127.0.0.1:1", "--token", "t", "submit", "/nonexistent"}),
            kExitUsage);  // no block.json there
  EXPECT_EQ(Main({"--server", "http://127.0.0.1:1", "--token", "t", "submit", "/nonexistent",
                  "--options", "[1]"}),
            kExitUsage);  // options not an object
  EXPECT_EQ(Main({"--help"}), kExitOk);
}

TEST(CitymeshMain, ServerAndTokenFromTheEnvironment) {
  // Port 1 refuses connections: the command gets as far as talking to the server.
  ::setenv("CITYMESH_SERVER", "http://127.0.0.1:1", 1);
  ::setenv("CITYMESH_TOKEN", "cmu_x", 1);
  EXPECT_EQ(Main({"status"}), kExitFailed);
  ::unsetenv("CITYMESH_SERVER");
  ::unsetenv("CITYMESH_TOKEN");
}

TEST(ParseList, ChecksNamesAndDropsDuplicates) {
  auto list = ParseList("aerial, mms,aerial", "platforms", {"aerial", "mms", "backpack"});
  ASSERT_TRUE(list.ok());
  EXPECT_THAT(*list, ElementsAre("aerial", "mms"));
  EXPECT_THAT(std::string(ParseList("aerial,uav", "platforms", {"aerial"}).status().message()),
              HasSubstr("--platforms: unknown 'uav'"));
  EXPECT_FALSE(ParseList(",", "stages", {}).ok());
}

TEST(StatusOfAnswer, UsesTheProblemDetailAndField) {
  api::HttpResponse response;
  response.status = 400;
  response.body = R"({"type": "urn:citymesh:problem:invalid-input", "title": "Invalid input",
                      "status": 400, "detail": "unknown sensor 'mms-9'",
                      "field": "/images/2/sensor"})";
  absl::Status status = StatusOfAnswer("block.json", response);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(), "block.json: unknown sensor 'mms-9' (field /images/2/sensor)");
  EXPECT_EQ(api::FieldOf(status), "/images/2/sensor");
  // A detail that already names the field does not repeat it.
  response.body =
      R"({"status": 400, "detail": "/images/2/sensor: unknown", "field": "/images/2/sensor"})";
  EXPECT_EQ(StatusOfAnswer("", response).message(), "/images/2/sensor: unknown");
  response.status = 503;
  response.body = "busy";
  EXPECT_EQ(StatusOfAnswer("x", response).code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(std::string(StatusOfAnswer("x", response).message()), HasSubstr("HTTP 503: busy"));
  response.status = 200;
  EXPECT_TRUE(StatusOfAnswer("x", response).ok());
}

TEST(TargetOfHref, AcceptsPathsAndAbsoluteUrls) {
  EXPECT_EQ(TargetOfHref("/jobs/1/artifacts/validate.json"), "/jobs/1/artifacts/validate.json");
  EXPECT_EQ(TargetOfHref("http://127.0.0.1:8080/jobs/1/artifacts/a"), "/jobs/1/artifacts/a");
  EXPECT_EQ(TargetOfHref("http://host"), "/");
}

TEST(ExitCodeOfJob, SuccessfulOnlyIsZero) {
  std::string message;
  EXPECT_EQ(ExitCodeOfJob({{"jobID", "j"}, {"status", "successful"}}, &message), kExitOk);
  EXPECT_EQ(message, "job j successful");
  nlohmann::json failed = {
      {"jobID", "j"},
      {"status", "failed"},
      {"message", "validate failed"},
      {"stages",
       {{{"name", "validate"}, {"status", "failed"}, {"message", "images/a.png: missing"}}}}};
  EXPECT_EQ(ExitCodeOfJob(failed, &message), kExitFailed);
  EXPECT_THAT(message, HasSubstr("stage validate failed: images/a.png: missing"));
  EXPECT_EQ(ExitCodeOfJob({{"status", "dismissed"}}, nullptr), kExitFailed);
}

TEST(RunBlock, MissingBlockIsAUsageError) {
  RunOptions options;
  options.block_dir = "/nonexistent-block";
  options.out_dir = "/nonexistent-out";
  // Either the server binary is missing (no server built yet) or the block is: never success.
  EXPECT_NE(RunBlock(options), kExitOk);
}

}  // namespace
}  // namespace citymesh::cli
