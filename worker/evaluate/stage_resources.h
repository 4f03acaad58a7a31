// Time and peak memory per stage (issue [G] "time and peak memory per stage"). The stage child
// process (worker/stages/stage_exec.cc) measures itself once its stage function returns and adds
// {"resources": {...}} to the task summary and to the stage's summary artifact
// (outputs/<stage>.json, or <stage>_<task>.json for fanned-out stages); the report gathers them
// from whatever summary artifacts it is given.
#pragma once

#include <chrono>
#include <filesystem>
#include <string>
#include <vector>

#include "nlohmann/json.hpp"

namespace citymesh::evaluate {

// {"seconds": wall time since `start`, "cpu_seconds": user + system CPU of this process,
//  "peak_rss_mb": its peak resident set (getrusage ru_maxrss)}.
nlohmann::json ProcessResources(std::chrono::steady_clock::time_point start);

struct StageResources {
  std::string name;
  int tasks = 0;           // summaries found (fan-out stages have one per task)
  double seconds = 0;      // summed over the tasks: the stage's work, not its wall span
  double cpu_seconds = 0;  // summed over the tasks
  double peak_rss_mb = 0;  // largest over the tasks
  nlohmann::json ToJson() const;
};

// For each stage of api/pipeline.h in pipeline order, the "resources" of
// DIR/<stage>.json and DIR/<stage>_<i>.json; stages without any are left out.
std::vector<StageResources> CollectStageResources(const std::filesystem::path& dir);

}  // namespace citymesh::evaluate
