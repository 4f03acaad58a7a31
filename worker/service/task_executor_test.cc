// Runs real `citymesh-worker stage-exec` children (testing_sleep, validate) under the executor,
// against an in-process fake of the worker endpoints.
#include "worker/service/task_executor.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <map>
#include <mutex>

#include "api/http_client.h"
#include "api/sha256.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/sanitizer.h"
#include "worker/core/task_dir.h"
#include "worker/service/lease_loop.h"

namespace citymesh::service {
namespace {
namespace fs = std::filesystem;
using ::testing::Contains;
using ::testing::HasSubstr;
using ::testing::IsEmpty;

class FakeWorkerApi : public WorkerApi {
 public:
  absl::StatusOr<std::optional<core::Task>> Lease(const LeaseRequest&) override {
    std::lock_guard lock(mutex);
    ++leases;
    if (lease_answers.empty()) return std::optional<core::Task>();
    absl::StatusOr<std::optional<core::Task>> answer = lease_answers.front();
    lease_answers.erase(lease_answers.begin());
    return answer;
  }
  std::vector<absl::StatusOr<std::optional<core::Task>>> lease_answers;
  int leases = 0;
  absl::StatusOr<HeartbeatAnswer> Heartbeat(const core::Task&,
                                            const HeartbeatRequest& request) override {
    std::lock_guard lock(mutex);
    ++heartbeats;
    if (heartbeats <= unreachable_heartbeats) return absl::UnavailableError("connection refused");
    progress.push_back(request.progress);
    for (const std::string& line : request.log) log.push_back(line);
    HeartbeatAnswer answer;
    answer.cancel = cancel_after > 0 && heartbeats >= cancel_after;
    answer.lease_lost = lose_after > 0 && heartbeats >= lose_after;
    return answer;
  }
  absl::Status Download(const core::Task&, const core::TaskInput& input,
                        const fs::path& destination) override {
    if (download_failures-- > 0) return absl::UnavailableError("connection reset");
    auto it = inputs.find(input.href);
    if (it == inputs.end()) return absl::NotFoundError("no such input");
    return core::WriteFileAtomically(destination, it->second);
  }
  absl::Status Upload(const core::Task&, const OutputFile& output,
                      const fs::path& source) override {
    absl::StatusOr<std::string> bytes = core::ReadFileToString(source);
    if (!bytes.ok()) return bytes.status();
    if (api::Sha256Hex(*bytes) != output.sha256) return absl::InternalError("sha mismatch");
    uploaded[output.name] = *bytes;
    return absl::OkStatus();
  }
  // Shared storage: reads the placed file where the executor wrote it, as the server would.
  absl::Status Place(const core::Task& task, const OutputFile& output,
                     const std::string& file) override {
    ++place_calls;
    if (refuse_place) return absl::FailedPreconditionError("422 output-missing");
    absl::StatusOr<std::string> bytes =
        core::ReadFileToString(shared_root / task.placed_dir / file);
    if (!bytes.ok()) return bytes.status();
    if (api::Sha256Hex(*bytes) != output.sha256) return absl::InternalError("sha mismatch");
    placed[output.name] = *bytes;
    return absl::OkStatus();
  }
  absl::Status Complete(const core::Task&, const nlohmann::json& s,
                        const std::vector<OutputFile>& outputs) override {
    completed = true;
    summary = s;
    completed_outputs = outputs;
    return absl::OkStatus();
  }
  absl::Status Fail(const core::Task&, std::string_view message, bool retryable) override {
    failed = true;
    fail_message = message;
    fail_retryable = retryable;
    return absl::OkStatus();
  }

  std::mutex mutex;
  std::map<std::string, std::string> inputs;  // href → bytes
  int download_failures = 0;
  int heartbeats = 0, unreachable_heartbeats = 0, cancel_after = 0, lose_after = 0;
  std::vector<double> progress;
  std::vector<std::string> log;
  std::map<std::string, std::string> uploaded;
  fs::path shared_root;
  bool refuse_place = false;
  int place_calls = 0;
  std::map<std::string, std::string> placed;
  bool completed = false, failed = false, fail_retryable = false;
  std::string fail_message;
  nlohmann::json summary;
  std::vector<OutputFile> completed_outputs;
};

class TaskExecutorTest : public ::testing::Test {
 protected:
  void SetUp() override {
    // The scratch directory is set first: TearDown removes it, and it must never be the default
    // (the system temporary directory itself).
    options_.scratch_dir = fs::temp_directory_path() /
                           ("citymesh_executor_test_" + std::to_string(::getpid()) + "_" +
                            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(options_.scratch_dir);
    fs::create_directories(options_.scratch_dir);
    const char* bin = std::getenv("CITYMESH_BIN_DIR");
    ASSERT_NE(bin, nullptr) << "run through ctest (CITYMESH_BIN_DIR)";
    options_.stage_executable = fs::path(bin) / "citymesh-worker";
    ASSERT_TRUE(fs::exists(options_.stage_executable)) << options_.stage_executable;
    options_.enable_test_stages = true;
    options_.retry_delay = std::chrono::milliseconds(10);
    task_.id = "task-1";
    task_.job_id = "job-1";
    task_.stage = "testing_sleep";
    task_.lease_id = "lease-1";
    task_.heartbeat_interval_s = 0.1;
    AddInput("dataset/block.json", "{}");
  }
  void TearDown() override {
    if (options_.scratch_dir.filename().string().starts_with("citymesh_executor_test_")) {
      fs::remove_all(options_.scratch_dir);
    }
  }

  void AddInput(const std::string& name, const std::string& bytes, bool with_sha = true) {
    std::string href = "/v1/worker/tasks/task-1/inputs/" + name;
    api_.inputs[href] = bytes;
    task_.inputs.push_back(
        {name, href, with_sha ? api::Sha256Hex(bytes) : "", static_cast<int64_t>(bytes.size()), ""});
  }
  TaskOutcome Run() {
    TaskExecutor executor(api_, options_, &abandon_);
    return executor.Run(task_);
  }
  bool ScratchIsEmpty() { return fs::is_empty(options_.scratch_dir); }

  FakeWorkerApi api_;
  ExecutorOptions options_;
  core::Task task_;
  std::atomic<bool> abandon_{false};
};

TEST_F(TaskExecutorTest, RunsStageUploadsOutputsAndCompletes) {
  task_.options = {{"testing", {{"seconds", 0.6}}}};
  api_.download_failures = 1;  // one dropped connection while downloading is retried
  EXPECT_EQ(Run(), TaskOutcome::kCompleted);
  EXPECT_TRUE(api_.completed);
  EXPECT_EQ(api_.summary["stage"], "testing_sleep");
  ASSERT_EQ(api_.completed_outputs.size(), 1u);
  EXPECT_EQ(api_.completed_outputs[0].name, "testing/sleep-0.json");
  EXPECT_TRUE(api_.uploaded.count("testing/sleep-0.json"));
  // Heartbeats carried the stage's progress as it went.
  ASSERT_GE(api_.progress.size(), 3u);
  EXPECT_GT(*std::max_element(api_.progress.begin(), api_.progress.end()), 0.3);
  EXPECT_TRUE(ScratchIsEmpty());
}

// A worker that mounts the server's data directory (--shared-data) reads the inputs where they
// are and writes the outputs into the lease's placed_dir: nothing is downloaded or uploaded.
TEST_F(TaskExecutorTest, SharedDataDirectoryIsReadAndWrittenInPlace) {
  const fs::path shared = options_.scratch_dir.string() + "-data";
  fs::remove_all(shared);
  fs::create_directories(shared / "datasets/d1/files");
  ASSERT_TRUE(core::WriteFileAtomically(shared / "datasets/d1/files/block.json", "{}").ok());
  options_.shared_data_dir = shared;
  api_.shared_root = shared;
  api_.inputs.clear();  // a download would fail
  task_.inputs[0].path = "datasets/d1/files/block.json";
  task_.placed_dir = "jobs/job-1/staging/task-1/lease-1.placed";
  task_.options = {{"testing", {{"seconds", 0.2}}}};
  EXPECT_EQ(Run(), TaskOutcome::kCompleted) << api_.fail_message;
  EXPECT_TRUE(api_.uploaded.empty());
  ASSERT_EQ(api_.placed.count("testing/sleep-0.json"), 1u);
  EXPECT_EQ(api_.completed_outputs.size(), 1u);
  // The input is still there, untouched, and the scratch space is clean.
  EXPECT_TRUE(fs::is_regular_file(shared / "datasets/d1/files/block.json"));
  EXPECT_TRUE(ScratchIsEmpty());
  fs::remove_all(shared);
}

// What the mount does not show as announced (missing file, other size, unsafe path) is
// downloaded; an output the server will not take from the mount is uploaded.
TEST_F(TaskExecutorTest, SharedDataDirectoryFallsBackToHttp) {
  const fs::path shared = options_.scratch_dir.string() + "-data";
  fs::remove_all(shared);
  fs::create_directories(shared / "datasets/d1/files");
  ASSERT_TRUE(core::WriteFileAtomically(shared / "datasets/d1/files/block.json", "{ }").ok());
  options_.shared_data_dir = shared;
  api_.shared_root = shared;
  api_.refuse_place = true;
  task_.inputs[0].path = "datasets/d1/files/block.json";  // 3 bytes there, 2 announced
  AddInput("dataset/other.json", "[]");
  task_.inputs[1].path = "../outside.json";
  task_.placed_dir = "jobs/job-1/staging/task-1/lease-1.placed";
  task_.options = {{"testing", {{"seconds", 0.2}}}};
  EXPECT_EQ(Run(), TaskOutcome::kCompleted) << api_.fail_message;
  EXPECT_GE(api_.place_calls, 1);
  EXPECT_TRUE(api_.placed.empty());
  EXPECT_EQ(api_.uploaded.count("testing/sleep-0.json"), 1u);
  // The refused copy does not stay in the shared directory.
  EXPECT_TRUE(fs::is_empty(shared / task_.placed_dir));
  fs::remove_all(shared);
}

TEST_F(TaskExecutorTest, HeartbeatFailuresDoNotStopTheStage) {
  task_.options = {{"testing", {{"seconds", 0.5}}}};
  api_.unreachable_heartbeats = 3;
  EXPECT_EQ(Run(), TaskOutcome::kCompleted);
}

TEST_F(TaskExecutorTest, InputWithWrongSha256FailsRetryably) {
  api_.inputs[task_.inputs[0].href] = "tampered";
  EXPECT_EQ(Run(), TaskOutcome::kFailed);
  EXPECT_TRUE(api_.fail_retryable);
  EXPECT_THAT(api_.fail_message, HasSubstr("input dataset/block.json: sha256"));
  EXPECT_TRUE(ScratchIsEmpty());
}

TEST_F(TaskExecutorTest, UnsafeInputNameIsRefused) {
  task_.inputs[0].name = "../../etc/passwd";
  EXPECT_EQ(Run(), TaskOutcome::kFailed);
  EXPECT_THAT(api_.fail_message, HasSubstr("unsafe name"));
}

TEST_F(TaskExecutorTest, StageFailureSendsItsLastLogLine) {
  task_.options = {{"testing", {{"seconds", 0}, {"fail", "asked to fail"}}}};
  EXPECT_EQ(Run(), TaskOutcome::kFailed);
  EXPECT_EQ(api_.fail_message, "asked to fail");
  EXPECT_TRUE(api_.fail_retryable);
  EXPECT_THAT(api_.log, Contains("asked to fail"));
}

TEST_F(TaskExecutorTest, DataErrorIsNotRetryable) {
  task_.options = {{"testing", {{"seconds", 0}, {"fail", "bad data"}, {"fail_data_error", true}}}};
  EXPECT_EQ(Run(), TaskOutcome::kFailed);
  EXPECT_FALSE(api_.fail_retryable);
}

TEST_F(TaskExecutorTest, CrashIsRetryable) {
  task_.options = {{"testing", {{"seconds", 0}, {"crash", true}}}};
  EXPECT_EQ(Run(), TaskOutcome::kFailed);
  EXPECT_TRUE(api_.fail_retryable);
  EXPECT_THAT(api_.fail_message, HasSubstr("stage crashed: signal 6"));
}

TEST_F(TaskExecutorTest, MemoryLimitIsNamed) {
  if (CITYMESH_UNDER_ASAN) {
    GTEST_SKIP() << "the limit is RLIMIT_AS, and an ASan child reserves terabytes of address "
                    "space for its shadow memory before main(): it cannot start under any limit; "
                    "the normal build runs this test";
  }
  options_.memory_limit_bytes = 1ull << 30;
  task_.options = {{"testing", {{"seconds", 0}, {"memory_mb", 2048}}}};
  EXPECT_EQ(Run(), TaskOutcome::kFailed);
  EXPECT_EQ(api_.fail_message, "stage exceeded memory limit of 1073741824 bytes");
  EXPECT_TRUE(api_.fail_retryable);
}

TEST_F(TaskExecutorTest, CancelKillsTheStage) {
  task_.options = {{"testing", {{"seconds", 60}}}};
  api_.cancel_after = 2;
  const auto start = std::chrono::steady_clock::now();
  EXPECT_EQ(Run(), TaskOutcome::kCancelled);
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(10));
  EXPECT_FALSE(api_.completed);
  EXPECT_FALSE(api_.failed);
  EXPECT_TRUE(ScratchIsEmpty());
}

TEST_F(TaskExecutorTest, LostLeaseKillsTheStageAndReportsNothing) {
  task_.options = {{"testing", {{"seconds", 60}}}};
  api_.lose_after = 2;
  EXPECT_EQ(Run(), TaskOutcome::kLeaseLost);
  EXPECT_FALSE(api_.completed);
  EXPECT_FALSE(api_.failed);
}

TEST_F(TaskExecutorTest, AbandonHandsTheTaskBack) {
  task_.options = {{"testing", {{"seconds", 60}}}};
  std::thread trigger([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(500));
    abandon_ = true;
  });
  EXPECT_EQ(Run(), TaskOutcome::kAbandoned);
  trigger.join();
  EXPECT_TRUE(api_.failed);
  EXPECT_TRUE(api_.fail_retryable);
  EXPECT_THAT(api_.fail_message, HasSubstr("shutting down"));
}

TEST_F(TaskExecutorTest, ValidateOfABadManifestNamesTheField) {
  task_.stage = "validate";
  task_.inputs.clear();
  AddInput("dataset/block.json", R"({"format": "citymesh-block/1", "name": "x"})");
  EXPECT_EQ(Run(), TaskOutcome::kFailed);
  EXPECT_FALSE(api_.fail_retryable);
  EXPECT_THAT(api_.fail_message, ::testing::Not(IsEmpty()));
  EXPECT_THAT(api_.log, Contains(HasSubstr("error: ")));
}

TEST_F(TaskExecutorTest, RemovesOnlyStaleTaskDirectories) {
  const fs::path stale = options_.scratch_dir / "task-dead-1-x";
  const fs::path running = options_.scratch_dir / "task-live-1-y";
  const fs::path fresh_unlocked = options_.scratch_dir / "task-new-1-z";
  const fs::path other = options_.scratch_dir / "not-a-task";
  for (const fs::path& dir : {stale, running, fresh_unlocked, other}) fs::create_directories(dir);
  core::WriteFileAtomically(stale / ".lock", "").IgnoreError();
  core::WriteFileAtomically(running / ".lock", "").IgnoreError();
  int held = ::open((running / ".lock").c_str(), O_RDWR);
  ASSERT_GE(held, 0);
  ASSERT_EQ(::flock(held, LOCK_EX), 0);
  EXPECT_EQ(RemoveStaleTaskDirs(options_.scratch_dir), 1);
  EXPECT_FALSE(fs::exists(stale));
  EXPECT_TRUE(fs::exists(running));
  EXPECT_TRUE(fs::exists(fresh_unlocked));  // no lock file, but younger than a minute
  EXPECT_TRUE(fs::exists(other));
  ::close(held);
  fs::last_write_time(fresh_unlocked, fs::file_time_type::clock::now() - std::chrono::minutes(5));
  EXPECT_EQ(RemoveStaleTaskDirs(options_.scratch_dir), 2);
  EXPECT_TRUE(fs::exists(other));
}

TEST_F(TaskExecutorTest, LeaseLoopSurvivesAnUnreachableServerAndIdles) {
  task_.options = {{"testing", {{"seconds", 0}}}};
  api_.lease_answers = {absl::UnavailableError("connection refused"),
                        absl::UnavailableError("connection refused"), std::optional<core::Task>(),
                        std::optional<core::Task>(task_)};
  TaskExecutor executor(api_, options_, &abandon_);
  LeaseLoopOptions loop;
  loop.idle_min = std::chrono::milliseconds(10);
  loop.idle_max = std::chrono::milliseconds(20);
  loop.error_max = std::chrono::milliseconds(20);
  loop.once = true;
  std::atomic<bool> stop{false};
  LeaseLoopResult result = RunLeaseLoop(api_, executor, loop, stop);
  EXPECT_EQ(result.tasks, 1);
  EXPECT_EQ(result.completed, 1);
  EXPECT_EQ(api_.leases, 4);
  EXPECT_TRUE(api_.completed);
}

TEST_F(TaskExecutorTest, LeaseLoopStopsOnARefusedToken) {
  api_.lease_answers = {absl::PermissionDeniedError("403")};
  TaskExecutor executor(api_, options_, &abandon_);
  std::atomic<bool> stop{false};
  LeaseLoopResult result = RunLeaseLoop(api_, executor, {}, stop);
  EXPECT_TRUE(result.auth_refused);
  EXPECT_EQ(result.tasks, 0);
}

TEST_F(TaskExecutorTest, LeaseLoopEndsWhenStopped) {
  TaskExecutor executor(api_, options_, &abandon_);
  std::atomic<bool> stop{false};
  std::thread stopper([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    stop = true;
  });
  const auto start = std::chrono::steady_clock::now();
  LeaseLoopResult result = RunLeaseLoop(api_, executor, {}, stop);  // always 204
  stopper.join();
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(2));
  EXPECT_EQ(result.tasks, 0);
  EXPECT_GE(api_.leases, 1);
}

TEST(NextBackoff, DoublesWithJitterWithinTheCap) {
  using std::chrono::milliseconds;
  milliseconds wait = NextBackoff(milliseconds(0), milliseconds(100), milliseconds(1000));
  EXPECT_GE(wait.count(), 75);
  EXPECT_LE(wait.count(), 125);
  wait = NextBackoff(milliseconds(400), milliseconds(100), milliseconds(1000));
  EXPECT_GE(wait.count(), 600);
  EXPECT_LE(wait.count(), 1000);
  wait = NextBackoff(milliseconds(5000), milliseconds(100), milliseconds(1000));
  EXPECT_LE(wait.count(), 1250);
}

TEST_F(TaskExecutorTest, ChattyStageLogIsCappedPerHeartbeat) {
  task_.stage = "validate";
  task_.inputs.clear();
  nlohmann::json block = {{"format", "citymesh-block/1"},
                          {"name", "capped"},
                          {"crs", "LOCAL"},
                          {"sensors",
                           {{{"id", "s"},
                             {"platform", "aerial"},
                             {"width", 8},
                             {"height", 8},
                             {"fx", 5.0},
                             {"fy", 5.0},
                             {"cx", 4.0},
                             {"cy", 4.0}}}},
                          {"images", nlohmann::json::array()}};
  for (int i = 0; i < 6; ++i) {
    block["images"].push_back({{"file", "images/" + std::to_string(i) + ".png"},
                               {"sensor", "s"},
                               {"center", {i, 0, 10}},
                               {"center_sigma_m", {1, 1, 1}},
                               {"world_from_cam", {{1, 0, 0}, {0, -1, 0}, {0, 0, -1}}},
                               {"rotation_sigma_deg", 1}});
  }
  AddInput("dataset/block.json", block.dump());
  options_.max_pending_log_lines = 3;
  // One heartbeat, the last: with the fixture's 0.1 s interval a loaded machine split the
  // stage's lines over two heartbeats (each capped on its own), and the count depended on timing.
  task_.heartbeat_interval_s = 600;
  EXPECT_EQ(Run(), TaskOutcome::kFailed);
  EXPECT_FALSE(api_.fail_retryable);
  EXPECT_THAT(api_.fail_message, HasSubstr("images/0.png: missing from the dataset"));
  ASSERT_EQ(api_.log.size(), 4u);  // 3 lines + the count of the dropped ones
  EXPECT_THAT(api_.log.back(), HasSubstr("log lines dropped"));
}

TEST(StageFailureMessage, DescribesEachEnding) {
  ChildExit oom{.signaled = false, .exit_code = 3};
  EXPECT_EQ(StageFailureMessage(oom, "whatever", 1000),
            "stage exceeded memory limit of 1000 bytes");
  ChildExit plain{.signaled = false, .exit_code = 1};
  EXPECT_EQ(StageFailureMessage(plain, "", std::nullopt), "stage failed with exit code 1");
  EXPECT_EQ(StageFailureMessage(plain, "disk full", std::nullopt), "disk full");
}

TEST(TargetOfHref, AcceptsPathsAndAbsoluteUrls) {
  EXPECT_EQ(TargetOfHref("/v1/worker/tasks/1/inputs/a"), "/v1/worker/tasks/1/inputs/a");
  EXPECT_EQ(TargetOfHref("http://127.0.0.1:80/v1/x?y=1"), "/v1/x?y=1");
}

TEST(EncodeUrlPath, KeepsSlashesEscapesTheRest) {
  EXPECT_EQ(api::EncodeUrlPath("sfm/cameras.txt"), "sfm/cameras.txt");
  EXPECT_EQ(api::EncodeUrlPath("a b/c?d"), "a%20b/c%3Fd");
}

}  // namespace
}  // namespace citymesh::service
