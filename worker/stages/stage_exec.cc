#include "worker/stages/stage_exec.h"

#include <sys/resource.h>

#include <chrono>
#include <exception>
#include <fstream>
#include <iostream>
#include <new>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "worker/evaluate/stage_resources.h"

namespace citymesh::stages {
namespace {

// The last stderr line is the task's error message (the worker sends it with "fail").
int Fail(int exit_code, absl::string_view message) {
  std::cerr << message << std::endl;
  return exit_code;
}

std::string MemoryLimitMessage() {
  rlimit limit{};
  if (::getrlimit(RLIMIT_AS, &limit) == 0 && limit.rlim_cur != RLIM_INFINITY) {
    return absl::StrCat("stage exceeded memory limit of ", limit.rlim_cur, " bytes");
  }
  return "stage ran out of memory";
}

// Adds the stage's resources to its summary artifact (outputs/<stage>.json, or
// <stage>_<index>.json of a fanned-out task) when the stage wrote one, so that the evaluate
// stage, which receives artifacts but not task summaries, can report them.
absl::Status AddResourcesToArtifact(const core::TaskDir& dir, const core::Task& task,
                                    const nlohmann::json& resources) {
  for (const std::string& name :
       {absl::StrCat(task.stage, ".json"), absl::StrCat(task.stage, "_", task.index, ".json")}) {
    const std::filesystem::path path = dir.outputs_dir() / name;
    if (!std::filesystem::exists(path)) continue;
    absl::StatusOr<nlohmann::json> json = core::ReadJsonFile(path);
    if (!json.ok()) return json.status();
    if (!json->is_object()) continue;
    (*json)["resources"] = resources;
    return core::WriteFileAtomically(path, json->dump(2));
  }
  return absl::OkStatus();
}

}  // namespace

int RunStageExec(const StageRegistry& registry, std::string_view stage_name,
                 const std::filesystem::path& task_dir, Progress& progress) {
  const RegisteredStage* stage = registry.Find(stage_name);
  if (stage == nullptr) {
    return Fail(
        core::kStageUsageError,
        absl::StrCat("unknown stage '", absl::string_view(stage_name.data(), stage_name.size()),
                     "' (this worker runs: ", absl::StrJoin(registry.Names(), ", "), ")"));
  }
  const auto start = std::chrono::steady_clock::now();
  core::TaskDir dir(task_dir);
  absl::StatusOr<core::Task> task = dir.ReadTask();
  if (!task.ok()) return Fail(core::kStageUsageError, task.status().message());
  try {
    core::StageContext context{.task = *task, .dir = dir, .progress = progress};
    absl::StatusOr<nlohmann::json> summary = stage->run(context);
    if (!summary.ok()) {
      if (summary.status().code() == absl::StatusCode::kResourceExhausted) {
        return Fail(core::kStageOutOfMemory, MemoryLimitMessage());
      }
      return Fail(core::ExitCodeFor(summary.status()), summary.status().message());
    }
    // Time and peak memory of this process, which ran only this task (issue [G]).
    const nlohmann::json resources = evaluate::ProcessResources(start);
    if (summary->is_object()) (*summary)["resources"] = resources;
    if (absl::Status s = AddResourcesToArtifact(dir, *task, resources); !s.ok()) {
      return Fail(core::kStageFailed, s.message());
    }
    if (absl::Status s = dir.WriteSummary(*summary); !s.ok()) {
      return Fail(core::kStageFailed, s.message());
    }
  } catch (const std::bad_alloc&) {
    return Fail(core::kStageOutOfMemory, MemoryLimitMessage());
  } catch (const std::exception& e) {
    // OpenCV, CGAL and friends throw; a stage must not take the message with it.
    return Fail(core::kStageFailed, absl::StrCat("stage ", stage->name, " threw: ", e.what()));
  }
  return core::kStageOk;
}

}  // namespace citymesh::stages
