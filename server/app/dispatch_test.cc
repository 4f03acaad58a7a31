#include "server/app/dispatch.h"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>

namespace citymesh::server {
namespace {
namespace fs = std::filesystem;

DispatchPolicy Policy(int max_workers = 4, int slots = 1) {
  return DispatchPolicy{.max_workers = max_workers,
                        .worker_slots = slots,
                        .max_submit_per_poll = 8,
                        .idle_seconds = 60};
}

TEST(PlanDispatch, SubmitsForQueuedTasksNobodyWillTake) {
  // 3 queued, nothing in Slurm: 3 workers.
  EXPECT_EQ(PlanDispatch(Policy(), {.queue_depth = 3}, 0).submit, 3);
  // Pending workers will take their share.
  EXPECT_EQ(PlanDispatch(Policy(), {.queue_depth = 3, .pending_workers = 2}, 0).submit, 1);
  // Running workers with free slots (2 running, 1 lease) take one more.
  EXPECT_EQ(PlanDispatch(Policy(), {.queue_depth = 3, .leases_active = 1, .running_workers = 2}, 0)
                .submit,
            2);
  // Busy running workers do not count.
  EXPECT_EQ(PlanDispatch(Policy(), {.queue_depth = 2, .leases_active = 2, .running_workers = 2}, 0)
                .submit,
            2);
  // Slots: 5 queued tasks need 3 workers of 2 slots.
  EXPECT_EQ(PlanDispatch(Policy(8, 2), {.queue_depth = 5}, 0).submit, 3);
}

TEST(PlanDispatch, IsBounded) {
  EXPECT_EQ(PlanDispatch(Policy(4), {.queue_depth = 100}, 0).submit, 4);
  EXPECT_EQ(PlanDispatch(Policy(4), {.queue_depth = 100, .running_workers = 3}, 0).submit, 1);
  EXPECT_EQ(
      PlanDispatch(Policy(4), {.queue_depth = 100, .pending_workers = 1, .running_workers = 3}, 0)
          .submit,
      0);
  DispatchPolicy per_poll = Policy(100);
  per_poll.max_submit_per_poll = 5;
  EXPECT_EQ(PlanDispatch(per_poll, {.queue_depth = 100}, 0).submit, 5);
}

TEST(PlanDispatch, CancelsOnlyWhenIdleLongEnough) {
  EXPECT_FALSE(PlanDispatch(Policy(), {.running_workers = 2}, 59).cancel_all);
  EXPECT_TRUE(PlanDispatch(Policy(), {.running_workers = 2}, 60).cancel_all);
  // A lease is still running: keep the workers.
  EXPECT_FALSE(PlanDispatch(Policy(), {.leases_active = 1, .running_workers = 2}, 600).cancel_all);
  // Nothing of ours to cancel.
  EXPECT_FALSE(PlanDispatch(Policy(), {}, 600).cancel_all);
  // Work queued: never cancel.
  EXPECT_FALSE(PlanDispatch(Policy(), {.queue_depth = 1, .running_workers = 4}, 600).cancel_all);
}

TEST(RunCommand, CapturesOutputExitCodeAndEnvironment) {
  auto ran = RunCommand({"/bin/sh", "-c", "echo out $CITYMESH_T; echo err >&2; exit 3"},
                        {{"CITYMESH_T", "v1"}}, std::chrono::seconds(10));
  ASSERT_TRUE(ran.ok()) << ran.status();
  EXPECT_EQ(ran->exit_code, 3);
  EXPECT_EQ(ran->out, "out v1\n");
  EXPECT_EQ(ran->err, "err\n");
}

TEST(RunCommand, MissingProgramIsNotFound) {
  auto ran = RunCommand({"/nonexistent/citymesh-no-such-tool"}, {}, std::chrono::seconds(10));
  ASSERT_FALSE(ran.ok());
  EXPECT_EQ(ran.status().code(), absl::StatusCode::kNotFound);
  EXPECT_NE(std::string(ran.status().message()).find("citymesh-no-such-tool"), std::string::npos);
}

TEST(RunCommand, KillsAfterTimeout) {
  auto ran = RunCommand({"/bin/sleep", "30"}, {}, std::chrono::milliseconds(200));
  ASSERT_FALSE(ran.ok());
  EXPECT_EQ(ran.status().code(), absl::StatusCode::kDeadlineExceeded);
}

TEST(ShellQuote, QuotesForSh) {
  auto ran = RunCommand({"/bin/sh", "-c", "printf %s " + ShellQuote("it's $HOME `x`")}, {},
                        std::chrono::seconds(10));
  ASSERT_TRUE(ran.ok());
  EXPECT_EQ(ran->out, "it's $HOME `x`");
}

// Fake Slurm commands (shell scripts) for the dispatcher's own logic; the real cluster is
// exercised by tests/cluster (ctest cluster/slurm).
class FakeSlurm : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("citymesh-fake-slurm-" + std::to_string(getpid()));
    fs::create_directories(dir_);
    Write("sbatch",
          "if [ \"$1\" = --version ]; then echo 'slurm 22.05.8'; exit 0; fi\n"
          "printf '%s\\n' \"$@\" > \"$(dirname \"$0\")/sbatch.args\"\n"
          "echo \"$CITYMESH_SERVER $CITYMESH_WORKER_TOKEN\" > \"$(dirname \"$0\")/sbatch.env\"\n"
          "echo '42;cluster'\n");
    Write("squeue",
          "if [ \"$1\" = --version ]; then echo 'slurm 22.05.8'; exit 0; fi\n"
          "cat \"$(dirname \"$0\")/queue\" 2>/dev/null; exit 0\n");
    Write("scancel",
          "if [ \"$1\" = --version ]; then echo 'slurm 22.05.8'; exit 0; fi\n"
          "printf '%s\\n' \"$@\" >> \"$(dirname \"$0\")/scancel.args\"\n");
  }
  void TearDown() override { fs::remove_all(dir_); }
  void Write(const std::string& name, const std::string& body) {
    std::ofstream(dir_ / name) << "#!/bin/sh\n" << body;
    chmod((dir_ / name).c_str(), 0755);
  }
  std::string Read(const std::string& name) {
    std::ifstream in(dir_ / name);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
  }
  SlurmDispatchOptions Options() {
    SlurmDispatchOptions o;
    o.policy = Policy(3);
    o.server_url = "http://head:8080";
    o.worker_token = "cmw_secret";
    o.worker_binary = "/opt/citymesh/bin/citymesh-worker";
    o.worker_args = {"--memory-limit", "4000000000"};
    o.job_name = "citymesh-worker-test";
    o.log_dir = "/shared/logs";
    o.slurm_bin_dir = dir_.string();
    return o;
  }
  SlurmDispatcher::Logger Logger() {
    return [this](const std::string& level, const std::string& msg, const nlohmann::json&) {
      log_.push_back(level + " " + msg);
    };
  }
  fs::path dir_;
  std::vector<std::string> log_;
};

TEST_F(FakeSlurm, SubmitsAnArrayWithTheTokenInTheEnvironment) {
  auto d = SlurmDispatcher::Create(Options(), Logger());
  ASSERT_TRUE(d.ok()) << d.status();
  ASSERT_TRUE((*d)->Poll(5, 0).ok());
  EXPECT_EQ((*d)->submitted_jobs(), std::vector<std::string>{"42"});
  EXPECT_EQ((*d)->workers_submitted(), 3);  // bounded by max_workers
  std::string args = Read("sbatch.args");
  EXPECT_NE(args.find("--array=0-2\n"), std::string::npos) << args;
  EXPECT_NE(args.find("--job-name=citymesh-worker-test\n"), std::string::npos) << args;
  EXPECT_NE(args.find("--output=/shared/logs/citymesh-worker-test-%A_%a.out"), std::string::npos);
  EXPECT_NE(args.find("--wrap=exec '/opt/citymesh/bin/citymesh-worker' --slots 1 "
                      "'--memory-limit' '4000000000'"),
            std::string::npos)
      << args;
  EXPECT_EQ(args.find("cmw_secret"), std::string::npos) << "the token must not be in argv";
  EXPECT_EQ(Read("sbatch.env"), "http://head:8080 cmw_secret\n");
}

TEST_F(FakeSlurm, CountsOurWorkersAndCancelsWhenIdle) {
  std::ofstream(dir_ / "queue") << "42_0 RUNNING\n42_1 RUNNING\n42_2 PENDING\n";
  auto d = SlurmDispatcher::Create(Options(), Logger());
  ASSERT_TRUE(d.ok()) << d.status();
  auto counted = (*d)->CountWorkers();
  ASSERT_TRUE(counted.ok());
  EXPECT_EQ(counted->first, 1);
  EXPECT_EQ(counted->second, 2);
  auto t0 = std::chrono::steady_clock::now();
  // Queue covered by the pending worker + free running slots: nothing submitted.
  ASSERT_TRUE((*d)->Poll(2, 1, t0).ok());
  EXPECT_TRUE((*d)->submitted_jobs().empty());
  // Idle, but not long enough.
  ASSERT_TRUE((*d)->Poll(0, 0, t0 + std::chrono::seconds(30)).ok());
  EXPECT_EQ(Read("scancel.args"), "");
  ASSERT_TRUE((*d)->Poll(0, 0, t0 + std::chrono::seconds(61)).ok());
  EXPECT_EQ(Read("scancel.args"), "--name=citymesh-worker-test\n");
  // Once per idle period, not at every poll.
  ASSERT_TRUE((*d)->Poll(0, 0, t0 + std::chrono::seconds(70)).ok());
  EXPECT_EQ(Read("scancel.args"), "--name=citymesh-worker-test\n");
}

TEST_F(FakeSlurm, FailingSbatchIsReportedAndBackedOff) {
  Write("sbatch",
        "if [ \"$1\" = --version ]; then echo 'slurm 22.05.8'; exit 0; fi\n"
        "echo x >> \"$(dirname \"$0\")/sbatch.calls\"\n"
        "echo 'sbatch: error: Batch job submission failed: Invalid partition name' >&2; exit 1\n");
  auto d = SlurmDispatcher::Create(Options(), Logger());
  ASSERT_TRUE(d.ok()) << d.status();
  auto t0 = std::chrono::steady_clock::now();
  absl::Status first = (*d)->Poll(1, 0, t0);
  ASSERT_FALSE(first.ok());
  EXPECT_NE(std::string(first.message()).find("Invalid partition name"), std::string::npos)
      << first;
  EXPECT_TRUE((*d)->Poll(1, 0, t0 + std::chrono::seconds(5)).ok());  // backing off: no call
  EXPECT_EQ(Read("sbatch.calls"), "x\n");
}

TEST(SlurmDispatcher, MissingSbatchIsAClearError) {
  SlurmDispatchOptions o;
  o.server_url = "http://h:1";
  o.worker_token = "cmw_x";
  o.worker_binary = "/bin/true";
  o.job_name = "citymesh-worker-x";
  o.slurm_bin_dir = "/nonexistent-slurm-bin";
  auto d =
      SlurmDispatcher::Create(o, [](const std::string&, const std::string&, nlohmann::json) {});
  ASSERT_FALSE(d.ok());
  EXPECT_EQ(d.status().code(), absl::StatusCode::kFailedPrecondition);
  std::string message(d.status().message());
  EXPECT_NE(message.find("sbatch"), std::string::npos) << message;
  EXPECT_NE(message.find("slurm-client"), std::string::npos) << message;
}

}  // namespace
}  // namespace citymesh::server
