#include "worker/stages/stage_exec.h"

#include <sys/resource.h>

#include <exception>
#include <iostream>
#include <new>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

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
