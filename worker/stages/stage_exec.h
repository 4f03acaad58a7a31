// `citymesh-worker stage-exec --stage NAME --task-dir DIR`: the child process side of a task
// (api/README.md, "Stage processes"). Reads DIR/task.json, runs the stage, writes
// DIR/summary.json; progress lines on stdout, log on stderr, the error message as the last
// stderr line; the exit code tells success, data error or retryable failure (core/stage.h).
#pragma once

#include <filesystem>
#include <string_view>

#include "worker/core/progress.h"
#include "worker/stages/registry.h"

namespace citymesh::stages {

int RunStageExec(const StageRegistry& registry, std::string_view stage_name,
                 const std::filesystem::path& task_dir, Progress& progress);

}  // namespace citymesh::stages
