// The worker endpoints of the server (api/README.md, "Worker endpoints") as an interface, so the
// task executor can be tested against an in-process fake, and its HTTP implementation.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/http_client.h"
#include "nlohmann/json.hpp"
#include "worker/core/task.h"

namespace citymesh::service {

struct LeaseRequest {
  std::string worker;  // "host:pid"
  int slots = 1;
  int64_t memory_bytes = 0;  // 0 = no limit given
};

struct HeartbeatRequest {
  double progress = 0;  // 0..1
  std::string message;
  std::vector<std::string> log;  // stderr lines of the stage since the last heartbeat
};

struct HeartbeatAnswer {
  bool cancel = false;      // the job was cancelled: kill the stage
  bool lease_lost = false;  // 409: the lease is no longer ours: kill the stage, report nothing
};

struct OutputFile {
  std::string name;    // artifact name, e.g. "validate.json"
  std::string sha256;  // lower-case hex
  int64_t size = 0;
};

// Statuses: Unavailable/DeadlineExceeded for transport failures and 5xx (worth a retry);
// Aborted when the server answers 409 (the lease is gone); other codes for other refusals.
class WorkerApi {
 public:
  virtual ~WorkerApi() = default;
  // nullopt when nothing is queued (204).
  virtual absl::StatusOr<std::optional<core::Task>> Lease(const LeaseRequest& request) = 0;
  virtual absl::StatusOr<HeartbeatAnswer> Heartbeat(const core::Task& task,
                                                    const HeartbeatRequest& request) = 0;
  // Writes the input's bytes to `destination` (its parent exists).
  virtual absl::Status Download(const core::Task& task, const core::TaskInput& input,
                                const std::filesystem::path& destination) = 0;
  virtual absl::Status Upload(const core::Task& task, const OutputFile& output,
                              const std::filesystem::path& source) = 0;
  // Shared storage: the output was written as `file` in the task's placed_dir (under the data
  // directory the worker mounts); the server hashes and records it as if it had been uploaded.
  virtual absl::Status Place(const core::Task& task, const OutputFile& output,
                             const std::string& file) = 0;
  virtual absl::Status Complete(const core::Task& task, const nlohmann::json& summary,
                                const std::vector<OutputFile>& outputs) = 0;
  virtual absl::Status Fail(const core::Task& task, std::string_view message, bool retryable) = 0;
};

// True for failures a later attempt of the same call may overcome (connection refused, reset,
// timeout, 5xx).
bool IsTransient(const absl::Status& status);

class HttpWorkerApi final : public WorkerApi {
 public:
  HttpWorkerApi(std::string server_url, std::string token);

  absl::StatusOr<std::optional<core::Task>> Lease(const LeaseRequest& request) override;
  absl::StatusOr<HeartbeatAnswer> Heartbeat(const core::Task& task,
                                            const HeartbeatRequest& request) override;
  absl::Status Download(const core::Task& task, const core::TaskInput& input,
                        const std::filesystem::path& destination) override;
  absl::Status Upload(const core::Task& task, const OutputFile& output,
                      const std::filesystem::path& source) override;
  absl::Status Place(const core::Task& task, const OutputFile& output,
                     const std::string& file) override;
  absl::Status Complete(const core::Task& task, const nlohmann::json& summary,
                        const std::vector<OutputFile>& outputs) override;
  absl::Status Fail(const core::Task& task, std::string_view message, bool retryable) override;

 private:
  absl::StatusOr<api::HttpResponse> PostJson(const std::string& target, const nlohmann::json& body);
  api::HttpClient client_;
};

}  // namespace citymesh::service
