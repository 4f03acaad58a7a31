// citymesh-worker: leases tasks from a citymesh server and runs each stage in a child process
// (`citymesh-worker stage-exec ...`, the same binary). See api/README.md for the protocol.
#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <thread>
#include <vector>

#include "CLI/CLI.hpp"
#include "absl/strings/str_cat.h"
#include "worker/core/progress.h"
#include "worker/service/lease_loop.h"
#include "worker/service/log.h"
#include "worker/service/task_executor.h"
#include "worker/service/worker_api.h"
#include "worker/stages/registry.h"
#include "worker/stages/stage_exec.h"

namespace {
namespace fs = std::filesystem;
using citymesh::service::LogEvent;

std::string HostName() {
  char name[256] = {};
  if (::gethostname(name, sizeof(name) - 1) != 0) return "localhost";
  return name;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"citymesh-worker: runs reconstruction stages for a citymesh server"};
  app.set_version_flag("--version", "citymesh-worker 0.1.0");
  std::string server, token;
  int slots = 1;
  uint64_t memory_limit = 0;
  std::string scratch = (fs::temp_directory_path() / "citymesh-worker").string();
  bool enable_test_stages = false, once = false, keep_task_dirs = false;
  // Below the 10 s a supervising citymesh-server (--local-workers) waits before SIGKILL, so a
  // task still running is handed back cleanly.
  double drain_seconds = 5;
  std::string log_level = "info";
  app.add_option("--server", server, "server URL, e.g. http://127.0.0.1:8080")
      ->envname("CITYMESH_SERVER");
  app.add_option("--token", token, "worker token (cmw_...)")->envname("CITYMESH_WORKER_TOKEN");
  app.add_option("--slots", slots, "tasks run in parallel")->check(CLI::Range(1, 256));
  app.add_option("--memory-limit", memory_limit,
                 "address-space limit of each stage process in bytes (0 = none)");
  app.add_option("--scratch", scratch, "directory for task directories");
  app.add_flag("--enable-test-stages", enable_test_stages,
               "also run the testing-only stage testing_sleep (tests only)");
  app.add_flag("--once", once, "exit after one task");
  app.add_option("--drain-seconds", drain_seconds,
                 "on SIGTERM, let running tasks finish for this long before abandoning them")
      ->check(CLI::Range(0.0, 3600.0));
  app.add_flag("--keep-task-dirs", keep_task_dirs, "leave task directories (debugging)");
  int stage_nice = 10;
  app.add_option("--stage-nice", stage_nice,
                 "niceness added to each stage process, so a server or other interactive work "
                 "on this host keeps its CPU share (0 = none)")
      ->check(CLI::Range(0, 19))
      ->capture_default_str();
  std::string shared_data;
  app.add_option("--shared-data", shared_data,
                 "the server's data directory as mounted here (NFS, Lustre): read inputs and "
                 "write outputs in place instead of over HTTP");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}));

  // The child side: runs one stage on a task directory, then exits.
  CLI::App* exec = app.add_subcommand("stage-exec", "run one stage on a task directory (internal)");
  std::string stage_name, task_dir;
  bool exec_test_stages = false;
  exec->add_option("--stage", stage_name, "stage name")->required();
  exec->add_option("--task-dir", task_dir, "task directory")->required();
  exec->add_flag("--enable-test-stages", exec_test_stages, "allow testing-only stages");

  CLI11_PARSE(app, argc, argv);

  if (exec->parsed()) {
    citymesh::JsonLinesProgress progress(stdout);
    return citymesh::stages::RunStageExec(citymesh::stages::BuiltinStages(exec_test_stages),
                                          stage_name, task_dir, progress);
  }
  if (server.empty() || token.empty()) {
    std::fprintf(stderr, "citymesh-worker: --server and --token are required\n");
    return 2;
  }

  // SIGTERM/SIGINT are taken by one thread (sigtimedwait), so every other thread runs
  // undisturbed; stage children get their signals unblocked again before exec.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  ::signal(SIGPIPE, SIG_IGN);

  citymesh::service::InitJsonLogging(spdlog::level::from_str(log_level));
  std::error_code error;
  fs::create_directories(scratch, error);
  if (error) {
    LogEvent(spdlog::level::err, "cannot create scratch directory",
             {{"scratch", scratch}, {"error", error.message()}});
    return 1;
  }
  if (!shared_data.empty() && !fs::is_directory(shared_data, error)) {
    std::fprintf(stderr, "citymesh-worker: --shared-data %s is not a directory\n",
                 shared_data.c_str());
    return 2;
  }
  if (int removed = citymesh::service::RemoveStaleTaskDirs(scratch); removed > 0) {
    LogEvent(spdlog::level::info, "removed task directories of dead workers",
             {{"scratch", scratch}, {"removed", removed}});
  }
  std::string worker_name = absl::StrCat(HostName(), ":", ::getpid());
  LogEvent(spdlog::level::info, "worker starting",
           {{"server", server},
            {"worker", worker_name},
            {"slots", slots},
            {"memory_limit", memory_limit},
            {"scratch", scratch},
            {"test_stages", enable_test_stages}});

  // First signal: stop leasing and let running tasks finish for --drain-seconds; then (or at a
  // second signal) abandon them: the stage is killed and the task handed back as retryable.
  std::atomic<bool> stop{false}, abandon{false}, finished{false};
  std::thread signal_thread([&] {
    std::optional<std::chrono::steady_clock::time_point> drain_deadline;
    const timespec tick{0, 200'000'000};
    while (!finished.load()) {
      int received = ::sigtimedwait(&signals, nullptr, &tick);
      if (received == SIGTERM || received == SIGINT) {
        if (!stop.exchange(true)) {
          LogEvent(spdlog::level::info, "signal received: no new tasks",
                   {{"signal", received}, {"drain_seconds", drain_seconds}});
          drain_deadline = std::chrono::steady_clock::now() +
                           std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                               std::chrono::duration<double>(drain_seconds));
        } else {
          drain_deadline = std::chrono::steady_clock::now();
        }
      }
      if (drain_deadline && std::chrono::steady_clock::now() >= *drain_deadline &&
          !abandon.exchange(true)) {
        LogEvent(spdlog::level::warn, "abandoning running tasks");
      }
    }
  });

  citymesh::service::ExecutorOptions executor_options;
  executor_options.scratch_dir = scratch;
  executor_options.stage_executable = fs::read_symlink("/proc/self/exe", error);
  if (error) executor_options.stage_executable = "/proc/self/exe";
  if (memory_limit > 0) executor_options.memory_limit_bytes = memory_limit;
  executor_options.enable_test_stages = enable_test_stages;
  executor_options.keep_task_dirs = keep_task_dirs;
  executor_options.stage_nice = stage_nice;
  if (!shared_data.empty()) executor_options.shared_data_dir = fs::absolute(shared_data);

  std::atomic<int> completed{0}, leased{0};
  std::atomic<bool> auth_refused{false};
  std::vector<std::thread> threads;
  for (int slot = 0; slot < slots; ++slot) {
    threads.emplace_back([&] {
      citymesh::service::HttpWorkerApi api(server, token);
      citymesh::service::TaskExecutor executor(api, executor_options, &abandon);
      citymesh::service::LeaseLoopOptions loop_options;
      loop_options.lease = {
          .worker = worker_name, .slots = 1, .memory_bytes = static_cast<int64_t>(memory_limit)};
      loop_options.once = once;
      citymesh::service::LeaseLoopResult result =
          citymesh::service::RunLeaseLoop(api, executor, loop_options, stop);
      completed += result.completed;
      leased += result.tasks;
      if (result.auth_refused) {
        auth_refused = true;
        stop = true;
      }
      // --once: the first slot that finished a task ends the worker.
      if (once) stop = true;
    });
  }
  for (std::thread& thread : threads) thread.join();
  finished = true;
  signal_thread.join();
  LogEvent(spdlog::level::info, "worker stopped",
           {{"tasks", leased.load()}, {"completed", completed.load()}});
  if (auth_refused) return 3;
  if (once) return completed > 0 ? 0 : 1;
  return 0;
}
