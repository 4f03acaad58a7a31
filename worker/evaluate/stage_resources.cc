#include "worker/evaluate/stage_resources.h"

#include <sys/resource.h>

#include <algorithm>
#include <fstream>

#include "api/pipeline.h"

namespace citymesh::evaluate {
namespace {

double Seconds(const timeval& t) { return t.tv_sec + 1e-6 * t.tv_usec; }

// Adds the "resources" member of one summary file, if the file exists and has one.
void AddSummary(const std::filesystem::path& file, StageResources* stage) {
  std::ifstream in(file);
  if (!in) return;
  const nlohmann::json json = nlohmann::json::parse(in, nullptr, /*allow_exceptions=*/false);
  if (!json.is_object() || !json.contains("resources") || !json["resources"].is_object()) return;
  const nlohmann::json& r = json["resources"];
  ++stage->tasks;
  stage->seconds += r.value("seconds", 0.0);
  stage->cpu_seconds += r.value("cpu_seconds", 0.0);
  stage->peak_rss_mb = std::max(stage->peak_rss_mb, r.value("peak_rss_mb", 0.0));
}

}  // namespace

nlohmann::json ProcessResources(std::chrono::steady_clock::time_point start) {
  rusage usage{};
  ::getrusage(RUSAGE_SELF, &usage);
  const double wall =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return {{"seconds", wall},
          {"cpu_seconds", Seconds(usage.ru_utime) + Seconds(usage.ru_stime)},
          {"peak_rss_mb", usage.ru_maxrss / 1024.0}};  // Linux reports kilobytes
}

nlohmann::json StageResources::ToJson() const {
  return {{"name", name},
          {"tasks", tasks},
          {"seconds", seconds},
          {"cpu_seconds", cpu_seconds},
          {"peak_rss_mb", peak_rss_mb}};
}

std::vector<StageResources> CollectStageResources(const std::filesystem::path& dir) {
  std::vector<StageResources> stages;
  for (const api::StageSpec& spec : api::PipelineStages()) {
    if (spec.testing_only) continue;
    StageResources stage;
    stage.name = std::string(spec.name);
    AddSummary(dir / (stage.name + ".json"), &stage);
    // Fanned-out tasks are numbered from 0 without gaps (dense_0.json, dense_1.json, ...).
    for (int i = 0; std::filesystem::exists(dir / (stage.name + "_" + std::to_string(i) + ".json"));
         ++i) {
      AddSummary(dir / (stage.name + "_" + std::to_string(i) + ".json"), &stage);
    }
    if (stage.tasks > 0) stages.push_back(stage);
  }
  return stages;
}

}  // namespace citymesh::evaluate
