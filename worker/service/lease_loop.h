// One slot of a worker: lease a task, run it, repeat. Waits with jittered, doubling back-off
// while nothing is queued (204) or the server is unreachable, so a restarting server is survived
// and many idle workers do not hammer it in step.
#pragma once

#include <atomic>
#include <chrono>
#include <string>

#include "worker/service/task_executor.h"
#include "worker/service/worker_api.h"

namespace citymesh::service {

struct LeaseLoopOptions {
  LeaseRequest lease;                           // who we are and what we can take
  std::chrono::milliseconds idle_min{250};      // first wait after a 204
  std::chrono::milliseconds idle_max{3'000};    // cap of the doubling waits after 204s
  std::chrono::milliseconds error_max{10'000};  // cap of the waits while the server is down
  bool once = false;                            // return after the first task
};

struct LeaseLoopResult {
  int tasks = 0;
  int completed = 0;
  bool auth_refused = false;  // 401/403: retrying is pointless
};

// The next wait: `current` doubled, capped, with ±25 % jitter.
std::chrono::milliseconds NextBackoff(std::chrono::milliseconds current,
                                      std::chrono::milliseconds min, std::chrono::milliseconds max);

// Runs until `stop` turns true (checked at least every 100 ms while waiting).
LeaseLoopResult RunLeaseLoop(WorkerApi& api, TaskExecutor& executor,
                             const LeaseLoopOptions& options, const std::atomic<bool>& stop);

}  // namespace citymesh::service
