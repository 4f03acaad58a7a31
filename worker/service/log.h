// Structured logs of the worker: one JSON object per line on stderr (spdlog), so log collectors
// parse them without guessing: {"time": ..., "level": ..., "msg": ..., more fields...}.
#pragma once

#include <string>
#include <string_view>

#include "absl/status/status.h"
#include "nlohmann/json.hpp"
#include "spdlog/spdlog.h"

namespace citymesh::service {

// Makes spdlog's default logger write JSON lines to stderr.
void InitJsonLogging(spdlog::level::level_enum level = spdlog::level::info);

// Logs `message` with extra `fields` (an object) as one JSON line.
void LogEvent(spdlog::level::level_enum level, std::string_view message,
              const nlohmann::json& fields = nlohmann::json::object());

// Debian's abseil has its own string_view type; this gives a status message as std::string.
inline std::string MessageOf(const absl::Status& status) { return std::string(status.message()); }

}  // namespace citymesh::service
