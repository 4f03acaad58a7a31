// The job service and scheduler (DESIGN.md §5): a job is a DAG of the stages of
// api/pipeline.h; a stage fans out into tasks; workers lease tasks with a deadline, heartbeat
// progress, upload outputs and complete or fail them. An expired lease is re-queued with
// back-off (2^attempt s, capped); after max_attempts the job fails with the stage's last error.
// All state is in SQLite; the only in-memory state is a cache of rendered job statuses and a
// change counter per job (for Server-Sent Events), both derived and safe to lose.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <optional>
#include <shared_mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "server/store/blob.h"
#include "server/store/db.h"

namespace citymesh::server {

struct SchedulerOptions {
  int lease_seconds = 30;
  int max_attempts = 3;
  int backoff_cap_seconds = 60;
  bool enable_test_stages = false;
  int tenant_max_active_jobs = 0;           // jobs accepted or running per tenant; 0 = unlimited
  std::function<int64_t()> now_ms = NowMs;  // injectable for tests
};

struct BlobRef {
  std::filesystem::path path;
  int64_t size = 0;
  std::string sha256;
};

struct LogLine {
  int64_t id = 0;
  std::string text;
};

class Scheduler {
 public:
  Scheduler(Store& store, const BlobLayout& layout, SchedulerOptions options);

  // ---- user side (every call scoped to the tenant; another tenant's job is 404) ----
  // POST /processes/reconstruct/execution body → the new job's status.
  absl::StatusOr<nlohmann::json> Submit(const std::string& tenant, const nlohmann::json& request);
  // The job status JSON text (cached until the job changes).
  absl::StatusOr<std::string> StatusText(const std::string& tenant, const std::string& job);
  absl::StatusOr<nlohmann::json> Status(const std::string& tenant, const std::string& job);
  absl::StatusOr<nlohmann::json> List(const std::string& tenant,
                                      const std::optional<std::string>& status, int64_t limit,
                                      int64_t offset, int64_t* total);
  absl::StatusOr<nlohmann::json> Cancel(const std::string& tenant, const std::string& job);
  absl::StatusOr<nlohmann::json> Restart(const std::string& tenant, const std::string& job,
                                         const std::optional<std::string>& from_stage);
  absl::StatusOr<nlohmann::json> Results(const std::string& tenant, const std::string& job);
  absl::StatusOr<BlobRef> Artifact(const std::string& tenant, const std::string& job,
                                   const std::string& name);
  absl::StatusOr<std::vector<LogLine>> LogSince(const std::string& tenant, const std::string& job,
                                                int64_t after_id);
  // Bumped whenever anything about the job changes.
  uint64_t Version(const std::string& job);
  static bool IsTerminal(const std::string& status) {
    return status == "successful" || status == "failed" || status == "dismissed";
  }

  // ---- worker side ----
  // Body of POST /v1/worker/lease → a Task, or nullopt when nothing is due.
  absl::StatusOr<std::optional<nlohmann::json>> Lease(const nlohmann::json& request);
  absl::StatusOr<nlohmann::json> Heartbeat(const std::string& task, const nlohmann::json& body);
  absl::StatusOr<BlobRef> Input(const std::string& task, const std::string& lease_id,
                                const std::string& name);
  // Where an output upload is written; checks that the lease is current. `job`, when given,
  // receives the task's job.
  absl::StatusOr<std::filesystem::path> StagingPath(const std::string& task,
                                                    const std::string& lease_id,
                                                    const std::string& name,
                                                    std::string* job = nullptr);
  absl::Status RecordOutput(const std::string& task, const std::string& lease_id,
                            const std::string& name, const std::string& sha256, int64_t size,
                            const std::filesystem::path& staged);
  // Body of POST /v1/worker/tasks/{task}/placed: an output a worker that mounts the data
  // directory wrote into the lease's placed_dir itself ({lease_id, name, file, sha256, size}).
  // The file is hashed here (the server trusts no worker's sha256), then moved to its staging
  // name and recorded as if it had been uploaded.
  absl::StatusOr<nlohmann::json> Place(const std::string& task, const nlohmann::json& body);
  absl::StatusOr<nlohmann::json> Complete(const std::string& task, const nlohmann::json& body);
  absl::StatusOr<nlohmann::json> Fail(const std::string& task, const nlohmann::json& body);

  // Re-queues (or fails) every running task whose lease has expired. Run periodically and at
  // start-up, so nothing stays "running" after a crash.
  absl::Status ReapExpiredLeases();

  struct Gauges {
    int64_t queue_depth = 0;
    int64_t leases_active = 0;
    std::map<std::string, int64_t> jobs_by_status;
  };
  absl::StatusOr<Gauges> ReadGauges();

  const SchedulerOptions& options() const { return options_; }

 private:
  void Touch(const std::vector<std::string>& jobs);
  absl::StatusOr<nlohmann::json> RenderStatus(Conn& c, const std::string& job);
  void QueueReadyStages(Conn& c, const std::string& job, int64_t now);
  // Number of images in the job's dataset manifest (block.json); 1 when it cannot be read.
  int ManifestImageCount(Conn& c, const std::string& job);
  // For a stage whose output depends only on the dataset and its own options (StageSpec::
  // reusable_per_dataset): shares the artifacts of the latest earlier job of the same dataset
  // that ran it successfully with equal options, and marks the stage successful. False when
  // there is no such job (or the job asked for {"reuse": false}).
  bool ReuseStage(Conn& c, const std::string& job, const std::string& stage,
                  const nlohmann::json& options, int64_t now);
  // Marks the job successful when every stage is; true if it did.
  bool FinishJobIfDone(Conn& c, const std::string& job, int64_t now);
  void RefreshProgress(Conn& c, const std::string& job, int64_t now);
  void FailJob(Conn& c, const std::string& job, const std::string& stage,
               const std::string& message, int64_t now);
  // One attempt of a task ended without success: re-queue with back-off or fail the job.
  void AttemptFailed(Conn& c, const std::string& task, const std::string& message, bool retryable,
                     const char* outcome, int64_t now, std::vector<std::string>& touched);
  void AddEvent(Conn& c, const std::string& job, const std::string& kind, const std::string& text,
                int64_t now);
  int64_t Now() const { return options_.now_ms(); }

  Store& store_;
  const BlobLayout& layout_;
  SchedulerOptions options_;

  std::shared_mutex cache_mutex_;
  struct CachedStatus {
    std::string tenant;
    std::string text;
  };
  std::unordered_map<std::string, CachedStatus> status_cache_;
  std::unordered_map<std::string, uint64_t> versions_;
};

}  // namespace citymesh::server
