// TESTING ONLY. The stage `testing_sleep` exists for scheduler and worker tests (api/README.md,
// "Pipeline"): it sleeps while reporting progress, and on request fails, crashes or allocates
// memory. It is registered only when the worker runs with --enable-test-stages and never belongs
// to a normal job. Options come from the job option "testing".
#pragma once

#include <cstdint>
#include <optional>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"

namespace citymesh::testing_stage {

struct TestingSleepOptions {
  double seconds = 1.0;  // how long to sleep, reporting progress about 10 times a second
  // Fail after sleeping with this message (job option `fail`: true or a message string).
  std::optional<std::string> fail_message;
  bool fail_as_data_error = false;  // `fail_data_error`: not retryable (exit code 2)
  // `fail_attempts`: fail only in attempts 1..N, then succeed (0 = every attempt), to test retries.
  int fail_attempts = 0;
  bool crash = false;     // abort() after sleeping (a stage dying by a signal)
  int64_t memory_mb = 0;  // allocate and touch this much before sleeping (memory-limit tests)
  // `tasks` (fan-out) is read by the server; the stage only reports its index.

  absl::Status Check() const;  // names the field and the rule it breaks
};

// Reads the "testing" object of the job options (absent = defaults); the message names the field.
absl::StatusOr<TestingSleepOptions> TestingSleepOptionsFromJson(const nlohmann::json& testing);

struct TestingSleepInputs {
  int index = 0;  // this task's index in the fan-out
  int count = 1;
  int attempt = 1;
};

struct TestingSleepSummary {
  double slept_s = 0;
  int64_t allocated_mb = 0;
  int index = 0;
  int count = 1;
  int attempt = 1;
  nlohmann::json ToJson() const;
};

absl::StatusOr<TestingSleepSummary> RunTestingSleep(const TestingSleepOptions& options,
                                                    const TestingSleepInputs& inputs,
                                                    Progress& progress);

}  // namespace citymesh::testing_stage
