// Runs one leased task end to end: fresh scratch directory, inputs downloaded and verified, the
// stage as a child process under supervision (progress and log forwarded in heartbeats, killed on
// cancel or a lost lease), outputs uploaded and the task completed or failed, directory removed.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>

#include "worker/core/task.h"
#include "worker/service/child_process.h"
#include "worker/service/worker_api.h"

namespace citymesh::service {

struct ExecutorOptions {
  std::filesystem::path scratch_dir = std::filesystem::temp_directory_path();
  // The citymesh-worker binary that runs `stage-exec` (normally /proc/self/exe).
  std::filesystem::path stage_executable = "/proc/self/exe";
  std::optional<uint64_t> memory_limit_bytes;  // RLIMIT_AS of each stage process
  // Niceness added to each stage process, so a server (or anything interactive) on the same
  // host keeps its CPU share while stages run; 0 keeps the worker's own.
  int stage_nice = 10;
  bool enable_test_stages = false;             // passed on to stage-exec
  bool keep_task_dirs = false;                 // for debugging: leave the scratch directory
  // Shared storage (issue [J] item 4): the server's data directory as this host mounts it (NFS,
  // Lustre). Inputs are then read in place and outputs written into it, not streamed over HTTP;
  // anything the mount does not show (another server, a stale mount) falls back to HTTP.
  std::optional<std::filesystem::path> shared_data_dir;
  // How often uploads, complete and fail are tried when the server is unreachable or answers 5xx
  // (a restarting server), with doubling delays from retry_delay.
  int report_attempts = 10;
  std::chrono::milliseconds retry_delay{500};
  size_t max_pending_log_lines = 2000;  // kept for the next heartbeat when one fails
};

enum class TaskOutcome {
  kCompleted,  // outputs uploaded, "complete" accepted
  kFailed,     // "fail" sent (or could not be sent)
  kCancelled,  // the server said cancel: stage killed
  kLeaseLost,  // 409: someone else owns the task now
  kAbandoned,  // the worker is shutting down: stage killed, reported as retryable failure
};
std::string_view OutcomeName(TaskOutcome outcome);

// The fail message for a stage that did not exit 0.
std::string StageFailureMessage(const ChildExit& exit, std::string_view last_stderr_line,
                                std::optional<uint64_t> memory_limit_bytes);

// Turns an input href into a request target for the client ("/v1/..."), accepting absolute
// "http://host:port/..." hrefs as well.
std::string TargetOfHref(std::string_view href);

// Removes task directories in `scratch_dir` left by workers that died (kill -9, power loss):
// a running task holds an flock on DIR/.lock, so a directory whose lock can be taken is stale.
// Directories without a lock file are removed only when older than a minute (one may be just
// being created). Returns how many were removed.
int RemoveStaleTaskDirs(const std::filesystem::path& scratch_dir);

class TaskExecutor {
 public:
  // `abandon` (may be null) is polled while the stage runs: when it turns true the stage is
  // killed and the task given back as a retryable failure.
  TaskExecutor(WorkerApi& api, ExecutorOptions options, const std::atomic<bool>* abandon = nullptr)
      : api_(api), options_(std::move(options)), abandon_(abandon) {}

  TaskOutcome Run(const core::Task& task);

 private:
  // The input's file in the shared data directory, when it is there as announced.
  std::optional<std::filesystem::path> SharedInput(const core::TaskInput& input) const;
  // Writes the output into the lease's placed_dir and has the server record it; any error but
  // Aborted (lease lost) means: upload it over HTTP instead.
  absl::Status PlaceOutput(const core::Task& task, const OutputFile& output,
                           const std::filesystem::path& path, size_t index);
  bool Abandoning() const { return abandon_ != nullptr && abandon_->load(); }
  // Retries `call` on transient errors; returns its last status.
  template <typename Call>
  absl::Status WithRetries(std::string_view what, Call&& call);
  TaskOutcome ReportFailure(const core::Task& task, std::string_view message, bool retryable);

  WorkerApi& api_;
  ExecutorOptions options_;
  const std::atomic<bool>* abandon_;
};

}  // namespace citymesh::service
