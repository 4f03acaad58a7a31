// The interface every stage offers the stage runner, and how a stage's Status becomes the exit
// code of the stage child process (the worker turns the exit code into "retryable" or not).
#pragma once

#include <functional>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"
#include "worker/core/task.h"
#include "worker/core/task_dir.h"

namespace citymesh::core {

// What a stage sees of its task: the Task (options, index/count for fan-out), the directory with
// its inputs and the place for its outputs, and where to report progress.
struct StageContext {
  const Task& task;
  const TaskDir& dir;
  Progress& progress;
};

// Runs a stage on one task; returns the summary sent to the server with "complete".
using StageFunction = std::function<absl::StatusOr<nlohmann::json>(const StageContext&)>;

// Exit codes of `citymesh-worker stage-exec`.
enum StageExitCode : int {
  kStageOk = 0,
  kStageFailed = 1,       // internal or transient error: worth another attempt
  kStageDataError = 2,    // the input data are wrong: another attempt fails the same way
  kStageOutOfMemory = 3,  // the memory limit was hit: maybe another worker has more
  kStageUsageError = 64,  // stage-exec was called wrongly (unknown stage, bad task dir)
};

// Data errors are the codes a bad survey block produces; everything else may be transient.
bool IsDataError(const absl::Status& status);
int ExitCodeFor(const absl::Status& status);
// Whether a failed stage is worth another attempt, judging by its exit code.
bool IsRetryableExitCode(int exit_code);

}  // namespace citymesh::core
