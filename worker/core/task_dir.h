// The scratch directory of one task, shared by the worker and the stage child process
// (api/README.md, "Stage processes"):
//   DIR/task.json            the Task
//   DIR/inputs/<input name>  downloaded inputs ("dataset/block.json", "artifacts/validate.json")
//   DIR/outputs/<artifact>   what the stage produces, uploaded by the worker afterwards
//   DIR/summary.json         the stage's summary, sent with "complete"
#pragma once

#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/core/task.h"

namespace citymesh::core {

class TaskDir {
 public:
  explicit TaskDir(std::filesystem::path root) : root_(std::move(root)) {}

  // Creates root/, root/inputs/ and root/outputs/.
  static absl::StatusOr<TaskDir> Create(std::filesystem::path root);

  const std::filesystem::path& root() const { return root_; }
  std::filesystem::path task_json() const { return root_ / "task.json"; }
  std::filesystem::path summary_json() const { return root_ / "summary.json"; }
  std::filesystem::path inputs_dir() const { return root_ / "inputs"; }
  std::filesystem::path outputs_dir() const { return root_ / "outputs"; }

  // Where an input or output of that name lives. The name comes from the server or a stage, so it
  // is checked to stay inside the directory (no absolute path, "..", empty segment, backslash).
  absl::StatusOr<std::filesystem::path> InputPath(std::string_view name) const;
  // Also creates the parent directories, so a stage can write "sfm/cameras.txt" directly.
  absl::StatusOr<std::filesystem::path> OutputPath(std::string_view name) const;

  absl::Status WriteTask(const Task& task) const;
  absl::StatusOr<Task> ReadTask() const;
  absl::Status WriteSummary(const nlohmann::json& summary) const;
  // An absent summary.json reads as an empty object: a stage need not summarize anything.
  absl::StatusOr<nlohmann::json> ReadSummary() const;

  // Every regular file under outputs/, as artifact names with '/' separators, sorted.
  absl::StatusOr<std::vector<std::string>> ListOutputs() const;

 private:
  std::filesystem::path root_;
};

// Rejects names that would leave the directory they are joined to; the message names `name`.
absl::Status CheckSafeRelativeName(std::string_view name);

absl::StatusOr<std::string> ReadFileToString(const std::filesystem::path& path);
// Writes to a temporary name beside `path`, then renames, so a reader never sees half a file.
absl::Status WriteFileAtomically(const std::filesystem::path& path, std::string_view content);
absl::StatusOr<nlohmann::json> ReadJsonFile(const std::filesystem::path& path);

}  // namespace citymesh::core
