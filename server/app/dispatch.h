// Worker dispatch through an existing cluster engine (issue 11, item 2): the server stays the
// job queue and the record; Slurm only places citymesh-worker processes on nodes.
//
// `citymesh-server --dispatch slurm` runs a SlurmDispatcher beside the lease reaper. Every poll
// it compares the scheduler's queue with the workers it has in Slurm (squeue), submits more as
// one job array (sbatch --array) when queued tasks exceed the workers that could take them,
// cancels them all (scancel) when nothing was queued or leased for idle_seconds, and at
// shutdown. Workers receive the server URL and their token in the environment (never on a
// command line that `ps` or `scontrol show job` would show).
#pragma once

#include <chrono>
#include <functional>
#include <memory>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"

namespace citymesh::server {

// One observation of the queue and of this server's workers in the cluster engine.
struct DispatchState {
  int64_t queue_depth = 0;    // tasks queued (Scheduler::Gauges::queue_depth)
  int64_t leases_active = 0;  // tasks leased to any worker now, ours or not
  int pending_workers = 0;    // our workers submitted but not yet started
  int running_workers = 0;    // our workers started (they lease on their own)
};

struct DispatchPolicy {
  int max_workers = 4;          // our workers pending + running, at most
  int worker_slots = 1;         // --slots of each worker: tasks one worker takes at once
  int max_submit_per_poll = 4;  // workers submitted in one poll, at most
  double idle_seconds = 120;    // queue and leases empty this long → cancel our workers
};

struct DispatchDecision {
  int submit = 0;           // workers to submit now (one job array)
  bool cancel_all = false;  // cancel every worker of ours
};

// The decision for one observation (pure, so the policy is tested without a cluster).
// `idle_for_seconds` is how long queue_depth and leases_active have both been 0.
// Submits for the queued tasks that neither pending workers nor free slots of running workers
// will take: free running slots are estimated as running * slots - leases (leases of other
// workers make this an under-estimate of our free slots, so it errs toward submitting).
DispatchDecision PlanDispatch(const DispatchPolicy& policy, const DispatchState& state,
                              double idle_for_seconds);

struct CommandResult {
  int exit_code = 0;  // the process's exit code; 128 + signal when it was killed
  std::string out, err;
};

// Runs argv[0] (looked up on PATH) with argv, `env` added to this process's environment, stdin
// from /dev/null, stdout and stderr captured; kills it with SIGKILL after `timeout`.
// Error only when it cannot be started or timed out; a non-zero exit is a result.
absl::StatusOr<CommandResult> RunCommand(
    const std::vector<std::string>& argv,
    const std::vector<std::pair<std::string, std::string>>& env, std::chrono::milliseconds timeout);

// Single-quotes `word` for /bin/sh.
std::string ShellQuote(const std::string& word);

struct SlurmDispatchOptions {
  DispatchPolicy policy;
  std::string server_url;                // URL the workers reach the server at
  std::string worker_token;              // a worker token (cmw_...)
  std::string worker_binary;             // absolute path of citymesh-worker on the nodes
  std::vector<std::string> worker_args;  // extra citymesh-worker flags (--memory-limit, ...)
  std::string job_name;                  // Slurm job name: ours are found by it (squeue --name)
  std::string log_dir;                   // sbatch --output directory (must exist on the nodes)
  std::vector<std::string> sbatch_args;  // extra sbatch flags (--partition=..., --time=...)
  std::string slurm_bin_dir;             // directory of sbatch/squeue/scancel; "" = PATH
  std::chrono::milliseconds command_timeout{30'000};
  // After a failed sbatch, no submission for this long (a broken cluster is not hammered).
  std::chrono::seconds submit_backoff{30};
};

class SlurmDispatcher {
 public:
  // level: "info", "warn" or "error"; fields: JSON members of the log line.
  using Logger =
      std::function<void(const std::string& level, const std::string& msg, nlohmann::json)>;

  // Checks that sbatch, squeue and scancel run (`--version`); the error names the missing one.
  static absl::StatusOr<std::unique_ptr<SlurmDispatcher>> Create(SlurmDispatchOptions options,
                                                                 Logger logger);

  // One poll: counts our workers (squeue), decides (PlanDispatch), submits or cancels.
  absl::Status Poll(int64_t queue_depth, int64_t leases_active,
                    std::chrono::steady_clock::time_point now = std::chrono::steady_clock::now());

  // Cancels every worker of ours (at server shutdown).
  absl::Status CancelAll(const std::string& reason);

  // Our workers as squeue lists them (array elements): {pending, running}.
  absl::StatusOr<std::pair<int, int>> CountWorkers();

  // Slurm job ids this dispatcher submitted (one per sbatch call), in order.
  const std::vector<std::string>& submitted_jobs() const { return submitted_jobs_; }
  int workers_submitted() const { return workers_submitted_; }

 private:
  SlurmDispatcher(SlurmDispatchOptions options, Logger logger)
      : options_(std::move(options)), logger_(std::move(logger)) {}
  std::string Tool(const std::string& name) const;
  absl::Status Submit(int workers);

  SlurmDispatchOptions options_;
  Logger logger_;
  std::vector<std::string> submitted_jobs_;
  int workers_submitted_ = 0;
  std::chrono::steady_clock::time_point busy_at_ = std::chrono::steady_clock::now();
  std::chrono::steady_clock::time_point no_submit_before_{};
  bool cancelled_for_idle_ = false;
};

}  // namespace citymesh::server
