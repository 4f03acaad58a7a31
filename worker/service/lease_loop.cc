#include "worker/service/lease_loop.h"

#include <random>
#include <thread>

#include "worker/service/log.h"

namespace citymesh::service {
namespace {

void SleepUnlessStopped(std::chrono::milliseconds duration, const std::atomic<bool>& stop) {
  const auto until = std::chrono::steady_clock::now() + duration;
  while (!stop.load() && std::chrono::steady_clock::now() < until) {
    std::this_thread::sleep_for(std::min<std::chrono::milliseconds>(
        std::chrono::milliseconds(100), std::chrono::duration_cast<std::chrono::milliseconds>(
                                            until - std::chrono::steady_clock::now()) +
                                            std::chrono::milliseconds(1)));
  }
}

}  // namespace

std::chrono::milliseconds NextBackoff(std::chrono::milliseconds current,
                                      std::chrono::milliseconds min,
                                      std::chrono::milliseconds max) {
  static thread_local std::mt19937 random(std::random_device{}());
  auto doubled = std::clamp(current * 2, min, max);
  std::uniform_real_distribution<double> jitter(0.75, 1.25);
  return std::chrono::milliseconds(static_cast<int64_t>(doubled.count() * jitter(random)));
}

LeaseLoopResult RunLeaseLoop(WorkerApi& api, TaskExecutor& executor,
                             const LeaseLoopOptions& options, const std::atomic<bool>& stop) {
  LeaseLoopResult result;
  std::chrono::milliseconds idle_wait{0};
  std::chrono::milliseconds error_wait{0};
  bool server_down = false;
  while (!stop.load()) {
    absl::StatusOr<std::optional<core::Task>> leased = api.Lease(options.lease);
    if (!leased.ok()) {
      if (leased.status().code() == absl::StatusCode::kPermissionDenied) {
        LogEvent(spdlog::level::err, "server refused the worker token",
                 {{"error", MessageOf(leased.status())}});
        result.auth_refused = true;
        return result;
      }
      error_wait = NextBackoff(error_wait, options.idle_min, options.error_max);
      if (!server_down) {  // one line per outage, not one per retry
        LogEvent(spdlog::level::warn, "cannot lease, retrying",
                 {{"error", MessageOf(leased.status())}});
      }
      server_down = true;
      SleepUnlessStopped(error_wait, stop);
      continue;
    }
    if (server_down) LogEvent(spdlog::level::info, "server reachable again");
    server_down = false;
    error_wait = std::chrono::milliseconds(0);
    if (!leased->has_value()) {
      idle_wait = NextBackoff(idle_wait, options.idle_min, options.idle_max);
      SleepUnlessStopped(idle_wait, stop);
      continue;
    }
    idle_wait = std::chrono::milliseconds(0);
    ++result.tasks;
    TaskOutcome outcome = executor.Run(**leased);
    if (outcome == TaskOutcome::kCompleted) ++result.completed;
    if (options.once) break;
  }
  return result;
}

}  // namespace citymesh::service
