#include "worker/testing/testing_sleep.h"

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <thread>

#include "absl/strings/str_cat.h"

namespace citymesh::testing_stage {

absl::Status TestingSleepOptions::Check() const {
  if (!std::isfinite(seconds) || seconds < 0 || seconds > 3600) {
    return absl::InvalidArgumentError("testing.seconds must be within [0, 3600]");
  }
  if (memory_mb < 0 || memory_mb > (1 << 20)) {
    return absl::InvalidArgumentError("testing.memory_mb must be within [0, 1048576]");
  }
  if (fail_attempts < 0) return absl::InvalidArgumentError("testing.fail_attempts must be >= 0");
  return absl::OkStatus();
}

absl::StatusOr<TestingSleepOptions> TestingSleepOptionsFromJson(const nlohmann::json& testing) {
  TestingSleepOptions options;
  if (testing.is_null()) return options;
  if (!testing.is_object()) return absl::InvalidArgumentError("testing must be an object");
  auto number = [&](const char* key, auto& out) -> absl::Status {
    auto it = testing.find(key);
    if (it == testing.end() || it->is_null()) return absl::OkStatus();
    if (!it->is_number())
      return absl::InvalidArgumentError(absl::StrCat("testing.", key, " must be a number"));
    out = it->get<std::remove_reference_t<decltype(out)>>();
    return absl::OkStatus();
  };
  auto flag = [&](const char* key, bool& out) -> absl::Status {
    auto it = testing.find(key);
    if (it == testing.end() || it->is_null()) return absl::OkStatus();
    if (!it->is_boolean())
      return absl::InvalidArgumentError(absl::StrCat("testing.", key, " must be a boolean"));
    out = it->get<bool>();
    return absl::OkStatus();
  };
  for (absl::Status s :
       {number("seconds", options.seconds), number("memory_mb", options.memory_mb),
        number("fail_attempts", options.fail_attempts), flag("crash", options.crash),
        flag("fail_data_error", options.fail_as_data_error)}) {
    if (!s.ok()) return s;
  }
  if (auto it = testing.find("fail"); it != testing.end() && !it->is_null()) {
    if (it->is_boolean()) {
      if (it->get<bool>()) options.fail_message = "testing_sleep failed on request";
    } else if (it->is_string()) {
      options.fail_message = it->get<std::string>();
    } else {
      return absl::InvalidArgumentError("testing.fail must be a boolean or a message string");
    }
  }
  if (absl::Status s = options.Check(); !s.ok()) return s;
  return options;
}

nlohmann::json TestingSleepSummary::ToJson() const {
  return {{"stage", "testing_sleep"}, {"slept_s", slept_s}, {"allocated_mb", allocated_mb},
          {"index", index},           {"count", count},     {"attempt", attempt}};
}

absl::StatusOr<TestingSleepSummary> RunTestingSleep(const TestingSleepOptions& options,
                                                    const TestingSleepInputs& inputs,
                                                    Progress& progress) {
  if (absl::Status s = options.Check(); !s.ok()) return s;
  TestingSleepSummary summary;
  summary.index = inputs.index;
  summary.count = inputs.count;
  summary.attempt = inputs.attempt;

  std::unique_ptr<char[]> memory;
  if (options.memory_mb > 0) {
    const size_t bytes = static_cast<size_t>(options.memory_mb) << 20;
    memory.reset(new char[bytes]);           // std::bad_alloc under the worker's RLIMIT_AS
    std::memset(memory.get(), 0x5a, bytes);  // touch every page so the memory is really used
    summary.allocated_mb = options.memory_mb;
  }

  using Clock = std::chrono::steady_clock;
  const Clock::time_point start = Clock::now();
  const auto total = std::chrono::duration<double>(options.seconds);
  progress.Report(0, absl::StrCat("testing_sleep task ", inputs.index + 1, "/", inputs.count,
                                  ": sleeping ", options.seconds, " s"));
  while (Clock::now() - start < total) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    double done = std::chrono::duration<double>(Clock::now() - start) / total;
    progress.Report(
        done, absl::StrCat("testing_sleep: ", static_cast<int>(std::min(done, 1.0) * 100), " %"));
  }
  summary.slept_s = std::chrono::duration<double>(Clock::now() - start).count();

  if (options.crash) std::abort();
  const bool fail_now = options.fail_message &&
                        (options.fail_attempts == 0 || inputs.attempt <= options.fail_attempts);
  if (fail_now) {
    return options.fail_as_data_error ? absl::InvalidArgumentError(*options.fail_message)
                                      : absl::InternalError(*options.fail_message);
  }
  progress.Report(1, "testing_sleep: done");
  return summary;
}

}  // namespace citymesh::testing_stage
