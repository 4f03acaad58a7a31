// The Task a worker leases (api/README.md, "Worker endpoints"), as the worker and the stage child
// process see it. The child reads it from DIR/task.json.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"

namespace citymesh::core {

struct TaskInput {
  std::string name;    // "dataset/<path>" or "artifacts/<name>"
  std::string href;    // server path to GET with X-Lease-Id
  std::string sha256;  // lower-case hex; empty when the server did not give one
  int64_t size = -1;   // bytes; -1 when unknown
  // Relative to the server's data directory: where a worker that mounts it (--shared-data) reads
  // the input in place. Empty when the server did not say.
  std::string path;
};

struct Task {
  std::string id;
  std::string job_id;
  std::string stage;
  int index = 0;
  int count = 1;
  int attempt = 1;
  std::string lease_id;
  std::string lease_expires;
  double heartbeat_interval_s = 10.0;
  nlohmann::json options = nlohmann::json::object();  // the job's options
  std::vector<TaskInput> inputs;
  // Relative to the server's data directory: where a worker that mounts it writes its outputs
  // before POST .../placed. Empty when the server did not say.
  std::string placed_dir;
};

// Checks required fields and their types; the message names the field.
absl::StatusOr<Task> TaskFromJson(const nlohmann::json& json);
nlohmann::json ToJson(const Task& task);

}  // namespace citymesh::core
