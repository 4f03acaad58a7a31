#include "api/pipeline.h"

#include <set>

#include "absl/strings/str_cat.h"
#include "api/absl_compat.h"

namespace citymesh::api {

const std::vector<StageSpec>& PipelineStages() {
  // DESIGN.md §3 order. Append new stages after their dependencies (see pipeline.h).
  static const std::vector<StageSpec> stages = {
      {.name = "validate", .depends_on = {}, .cost_weight = 1, .testing_only = false},
      // Features depend only on the images and the features options: reused across jobs.
      {.name = "features",
       .depends_on = {"validate"},
       .cost_weight = 6,
       .testing_only = false,
       .reusable_per_dataset = true},
      {.name = "match", .depends_on = {"features"}, .cost_weight = 5, .testing_only = false},
      {.name = "sfm", .depends_on = {"features", "match"}, .cost_weight = 6, .testing_only = false},
      // Pre-processing (issue [F], paper 2.2), after sfm: selection needs the sparse aerial
      // cloud, the colour tables the tie points both platforms see, moving-object detection
      // the poses. features reads only the manifest's platform masks, so it stays reusable per
      // dataset with its own options member as the reuse key.
      {.name = "select", .depends_on = {"sfm"}, .cost_weight = 1, .testing_only = false},
      {.name = "equalize", .depends_on = {"sfm"}, .cost_weight = 1, .testing_only = false},
      {.name = "mask", .depends_on = {"sfm"}, .cost_weight = 1, .testing_only = false},
      // Fans out into one task per group of reference views (server: TaskCount); reads the
      // kept images, colour tables and masks of the pre-processing stages.
      {.name = "dense",
       .depends_on = {"sfm", "select", "equalize", "mask"},
       .cost_weight = 12,
       .testing_only = false},
      {.name = "fuse", .depends_on = {"dense"}, .cost_weight = 3, .testing_only = false},
      {.name = "mesh", .depends_on = {"fuse"}, .cost_weight = 4, .testing_only = false},
      // Per-face views, Potts smoothing, seam levelling, atlases (issue [E] item 1); export
      // writes its textured OBJs into the glb, tiles and model.obj.
      {.name = "texture",
       .depends_on = {"sfm", "mesh", "select", "equalize", "mask"},
       .cost_weight = 2,
       .testing_only = false},
      {.name = "export",
       .depends_on = {"sfm", "fuse", "mesh", "texture"},
       .cost_weight = 1,
       .testing_only = false},
      // The accuracy report (issue [G]): reference LiDAR against the mesh, GCP residuals, SfM
      // figures from sfm.json, the fused cloud against truth; stage times from the summaries.
      {.name = "evaluate",
       .depends_on = {"sfm", "fuse", "mesh"},
       .cost_weight = 1,
       .testing_only = false},
      // Scheduler tests only: sleeps, fails, crashes or allocates on request (job option
      // "testing"), optionally fanned out into several tasks.
      {.name = "testing_sleep", .depends_on = {"validate"}, .cost_weight = 1, .testing_only = true},
  };
  return stages;
}

const StageSpec* FindStage(std::string_view name) {
  for (const StageSpec& s : PipelineStages()) {
    if (s.name == name) return &s;
  }
  return nullptr;
}

absl::Status CheckPipeline(const std::vector<StageSpec>& stages) {
  std::set<std::string_view> seen;
  for (const StageSpec& s : stages) {
    if (s.name.empty()) return absl::InvalidArgumentError("stage with an empty name");
    if (!(s.cost_weight > 0)) {
      return absl::InvalidArgumentError(
          absl::StrCat("stage ", ToAbsl(s.name), ": cost_weight must be > 0"));
    }
    for (std::string_view dep : s.depends_on) {
      if (!seen.count(dep)) {
        return absl::InvalidArgumentError(absl::StrCat("stage ", ToAbsl(s.name), ": depends on '",
                                                       ToAbsl(dep),
                                                       "', which is not an earlier stage"));
      }
      for (const StageSpec& d : stages) {
        if (d.name == dep && d.testing_only && !s.testing_only) {
          return absl::InvalidArgumentError(absl::StrCat(
              "stage ", ToAbsl(s.name), ": depends on testing-only stage '", ToAbsl(dep), "'"));
        }
      }
    }
    if (!seen.insert(s.name).second) {
      return absl::InvalidArgumentError(absl::StrCat("duplicate stage ", ToAbsl(s.name)));
    }
  }
  return absl::OkStatus();
}

}  // namespace citymesh::api
