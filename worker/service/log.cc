#include "worker/service/log.h"

#include "spdlog/sinks/stdout_sinks.h"

namespace citymesh::service {

void InitJsonLogging(spdlog::level::level_enum level) {
  auto logger = spdlog::stderr_logger_mt("citymesh");
  // Time and level come from spdlog; the rest of the object is written by LogEvent.
  logger->set_pattern(R"({"time":"%Y-%m-%dT%H:%M:%S.%fZ","level":"%l",%v})",
                      spdlog::pattern_time_type::utc);
  logger->set_level(level);
  logger->flush_on(spdlog::level::trace);
  spdlog::set_default_logger(logger);
}

void LogEvent(spdlog::level::level_enum level, std::string_view message,
              const nlohmann::json& fields) {
  nlohmann::json object = fields.is_object() ? fields : nlohmann::json::object();
  object["msg"] = std::string(message);
  std::string text = object.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  // Drop the braces: the pattern supplies them around time and level.
  std::string_view members(text);
  members.remove_prefix(1);
  members.remove_suffix(1);
  spdlog::default_logger_raw()->log(level, "{}", members);
}

}  // namespace citymesh::service
