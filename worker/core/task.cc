#include "worker/core/task.h"

#include "absl/strings/str_cat.h"

namespace citymesh::core {
namespace {

absl::Status FieldError(absl::string_view field, absl::string_view rule) {
  return absl::InvalidArgumentError(absl::StrCat("task: /", field, " ", rule));
}

absl::Status GetString(const nlohmann::json& json, const char* key, bool required,
                       std::string& out) {
  auto it = json.find(key);
  if (it == json.end() || it->is_null()) {
    return required ? FieldError(key, "is missing") : absl::OkStatus();
  }
  if (it->is_string()) {
    out = it->get<std::string>();
  } else if (it->is_number_integer()) {
    out = std::to_string(it->get<int64_t>());  // ids may be numbers on some servers
  } else {
    return FieldError(key, "must be a string");
  }
  return absl::OkStatus();
}

template <typename Number>
absl::Status GetNumber(const nlohmann::json& json, const char* key, Number& out) {
  auto it = json.find(key);
  if (it == json.end() || it->is_null()) return absl::OkStatus();
  if (!it->is_number()) return FieldError(key, "must be a number");
  out = it->get<Number>();
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<Task> TaskFromJson(const nlohmann::json& json) {
  if (!json.is_object()) return absl::InvalidArgumentError("task: must be a JSON object");
  Task task;
  absl::Status status;
  for (absl::Status s :
       {GetString(json, "id", true, task.id), GetString(json, "job_id", false, task.job_id),
        GetString(json, "stage", true, task.stage),
        GetString(json, "lease_id", true, task.lease_id),
        GetString(json, "lease_expires", false, task.lease_expires),
        GetNumber(json, "index", task.index), GetNumber(json, "count", task.count),
        GetNumber(json, "attempt", task.attempt),
        GetNumber(json, "heartbeat_interval_s", task.heartbeat_interval_s),
        GetString(json, "placed_dir", false, task.placed_dir)}) {
    if (!s.ok()) return s;
  }
  if (!(task.heartbeat_interval_s > 0)) {
    return FieldError("heartbeat_interval_s", "must be positive");
  }
  if (auto it = json.find("options"); it != json.end() && !it->is_null()) {
    if (!it->is_object()) return FieldError("options", "must be an object");
    task.options = *it;
  }
  if (auto it = json.find("inputs"); it != json.end() && !it->is_null()) {
    if (!it->is_array()) return FieldError("inputs", "must be an array");
    for (size_t i = 0; i < it->size(); ++i) {
      const nlohmann::json& item = (*it)[i];
      std::string where = absl::StrCat("inputs/", i);
      if (!item.is_object()) return FieldError(where, "must be an object");
      TaskInput input;
      for (absl::Status s :
           {GetString(item, "name", true, input.name), GetString(item, "href", true, input.href),
            GetString(item, "sha256", false, input.sha256), GetNumber(item, "size", input.size),
            GetString(item, "path", false, input.path)}) {
        if (!s.ok()) {
          return absl::InvalidArgumentError(absl::StrCat("task: /", where, ": ", s.message()));
        }
      }
      task.inputs.push_back(std::move(input));
    }
  }
  return task;
}

nlohmann::json ToJson(const Task& task) {
  nlohmann::json inputs = nlohmann::json::array();
  for (const TaskInput& input : task.inputs) {
    nlohmann::json item = {{"name", input.name}, {"href", input.href}};
    item["sha256"] = input.sha256.empty() ? nlohmann::json(nullptr) : nlohmann::json(input.sha256);
    item["size"] = input.size < 0 ? nlohmann::json(nullptr) : nlohmann::json(input.size);
    if (!input.path.empty()) item["path"] = input.path;
    inputs.push_back(std::move(item));
  }
  return {{"id", task.id},
          {"job_id", task.job_id},
          {"stage", task.stage},
          {"index", task.index},
          {"count", task.count},
          {"attempt", task.attempt},
          {"lease_id", task.lease_id},
          {"lease_expires", task.lease_expires},
          {"heartbeat_interval_s", task.heartbeat_interval_s},
          {"options", task.options},
          {"inputs", std::move(inputs)},
          {"placed_dir", task.placed_dir}};
}

}  // namespace citymesh::core
