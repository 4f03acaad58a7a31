#include "worker/core/progress.h"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>

namespace citymesh {

double ClampFraction(double fraction) {
  if (std::isnan(fraction)) return 0.0;
  return std::clamp(fraction, 0.0, 1.0);
}

std::string ProgressLine(double fraction, std::string_view message) {
  nlohmann::json line = {{"progress", ClampFraction(fraction)}, {"message", std::string(message)}};
  // Replace invalid UTF-8 instead of throwing: a file name with odd bytes must not kill a stage.
  return line.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

void JsonLinesProgress::Report(double fraction, std::string_view message) {
  std::string line = ProgressLine(fraction, message);
  line.push_back('\n');
  std::lock_guard lock(mutex_);
  std::fwrite(line.data(), 1, line.size(), out_);
  std::fflush(out_);
}

void SubProgress::Report(double fraction, std::string_view message) {
  parent_.Report(begin_ + (end_ - begin_) * ClampFraction(fraction), message);
}

void RecordingProgress::Report(double fraction, std::string_view message) {
  std::lock_guard lock(mutex_);
  entries_.push_back({ClampFraction(fraction), std::string(message)});
}

std::vector<RecordingProgress::Entry> RecordingProgress::entries() const {
  std::lock_guard lock(mutex_);
  return entries_;
}

}  // namespace citymesh
