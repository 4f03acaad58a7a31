// The one list of pipeline stages (DESIGN.md §3), in DAG order: every stage comes after the
// stages it depends on. Server (scheduler), worker (stage runner), CLI and report all read it.
//
// Adding a stage (later issues): append a StageSpec to the list in pipeline.cc, after every
// stage it depends on; use the DESIGN.md §3 name; cost_weight is the expected share of wall
// time relative to validate = 1 (job progress = Σ weight·stage progress / Σ weight, so honest
// weights make progress move smoothly). Then register its runner in worker/stages/.
// pipeline_test.cc checks names, order and dependencies.
#pragma once

#include <string_view>
#include <vector>

#include "absl/status/status.h"

namespace citymesh::api {

struct StageSpec {
  std::string_view name;
  std::vector<std::string_view> depends_on;  // stages whose artifacts this one reads
  double cost_weight = 1;                    // expected relative cost, > 0
  bool testing_only = false;  // only with --enable-test-stages; never in a normal job
  // The stage's artifacts depend only on the dataset and on the job option member named like
  // the stage: a later job of the same dataset with an equal member reuses them (features).
  bool reusable_per_dataset = false;
};

// All stages in DAG order, including testing-only ones.
const std::vector<StageSpec>& PipelineStages();

// nullptr when there is no such stage.
const StageSpec* FindStage(std::string_view name);

// OK when names are unique and non-empty, weights positive, and each dependency names an earlier
// stage that a non-testing stage does not depend on a testing-only one. Used by tests and at
// server start-up.
absl::Status CheckPipeline(const std::vector<StageSpec>& stages);

}  // namespace citymesh::api
