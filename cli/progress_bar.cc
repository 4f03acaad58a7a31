#include "cli/progress_bar.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>

#include "absl/strings/str_format.h"

namespace citymesh::cli {

std::string FormatBytes(uint64_t bytes) {
  if (bytes < 1024) return absl::StrFormat("%d B", bytes);
  const char* units[] = {"KiB", "MiB", "GiB", "TiB"};
  double value = static_cast<double>(bytes) / 1024;
  int unit = 0;
  while (value >= 1024 && unit < 3) {
    value /= 1024;
    ++unit;
  }
  return absl::StrFormat(unit >= 2 ? "%.2f %s" : "%.1f %s", value, units[unit]);
}

std::string FormatBar(double fraction, int width) {
  if (!std::isfinite(fraction)) fraction = 0;
  fraction = std::clamp(fraction, 0.0, 1.0);
  width = std::max(width, 1);
  const int filled = static_cast<int>(std::floor(fraction * width + 1e-9));
  return absl::StrFormat("[%s%s] %3d%%", std::string(filled, '#'), std::string(width - filled, '-'),
                         static_cast<int>(std::floor(fraction * 100 + 1e-9)));
}

std::string FormatTransferLine(std::string_view label, uint64_t done_bytes, uint64_t total_bytes,
                               double seconds, int files_done, int files_total, int bar_width) {
  const double fraction = total_bytes == 0
                              ? (files_total == 0 ? 1.0 : double(files_done) / files_total)
                              : double(done_bytes) / double(total_bytes);
  const double rate = seconds > 0 ? double(done_bytes) / seconds : 0;
  return absl::StrFormat("%s %s  %s / %s  %s/s  %d/%d files", std::string(label),
                         FormatBar(fraction, bar_width), FormatBytes(done_bytes),
                         FormatBytes(total_bytes), FormatBytes(static_cast<uint64_t>(rate)),
                         files_done, files_total);
}

std::vector<std::string> FormatJobLines(const nlohmann::json& job, int bar_width) {
  std::vector<std::string> lines;
  auto text = [](const nlohmann::json& j, const char* key) {
    auto it = j.find(key);
    return it != j.end() && it->is_string() ? it->get<std::string>() : std::string();
  };
  auto number = [](const nlohmann::json& j, const char* key) {
    auto it = j.find(key);
    return it != j.end() && it->is_number() ? it->get<double>() : 0.0;
  };
  lines.push_back(absl::StrFormat("job %-12s %s  %s", text(job, "jobID"),
                                  FormatBar(number(job, "progress") / 100, bar_width),
                                  text(job, "status")));
  if (auto stages = job.find("stages"); stages != job.end() && stages->is_array()) {
    for (const nlohmann::json& stage : *stages) {
      std::string line = absl::StrFormat("  %-14s %s  %s", text(stage, "name"),
                                         FormatBar(number(stage, "progress") / 100, bar_width),
                                         text(stage, "status"));
      const int tasks = static_cast<int>(number(stage, "tasks"));
      if (tasks > 1) {
        line +=
            absl::StrFormat("  %d/%d tasks", static_cast<int>(number(stage, "tasks_done")), tasks);
      }
      if (std::string message = text(stage, "message"); !message.empty()) {
        line += "  " + message.substr(0, 120);
      }
      lines.push_back(std::move(line));
    }
  }
  return lines;
}

bool IsTerminal(std::FILE* stream) { return ::isatty(::fileno(stream)) == 1; }

TransferProgress::TransferProgress(std::FILE* out, bool interactive, std::string label,
                                   uint64_t total_bytes, int total_files)
    : out_(out),
      interactive_(interactive),
      label_(std::move(label)),
      total_bytes_(total_bytes),
      total_files_(total_files) {}

void TransferProgress::AddBytes(int64_t delta) {
  std::lock_guard lock(mutex_);
  done_bytes_ = std::max<int64_t>(0, done_bytes_ + delta);
  RenderLocked(false);
}

void TransferProgress::FileDone() {
  std::lock_guard lock(mutex_);
  ++files_done_;
  RenderLocked(false);
}

void TransferProgress::Finish() {
  std::lock_guard lock(mutex_);
  RenderLocked(true);
  if (interactive_) std::fputc('\n', out_);
  std::fflush(out_);
}

void TransferProgress::RenderLocked(bool force) {
  const auto now = std::chrono::steady_clock::now();
  // A terminal is redrawn 10 times a second; a log gets a line every 2 seconds.
  const auto period = interactive_ ? std::chrono::milliseconds(100) : std::chrono::seconds(2);
  if (!force && now - last_render_ < period) return;
  last_render_ = now;
  std::string line = FormatTransferLine(label_, static_cast<uint64_t>(done_bytes_), total_bytes_,
                                        std::chrono::duration<double>(now - start_).count(),
                                        files_done_, total_files_, interactive_ ? 30 : 20);
  if (interactive_) {
    std::fprintf(out_, "\r\033[K%s", line.c_str());
  } else {
    std::fprintf(out_, "%s\n", line.c_str());
  }
  std::fflush(out_);
}

void JobBoard::Clear() {
  if (!interactive_ || drawn_ == 0) return;
  std::fprintf(out_, "\033[%dA\033[J", drawn_);  // up to the first bar, erase to the end
  drawn_ = 0;
}

void JobBoard::Draw() {
  for (const std::string& line : lines_) std::fprintf(out_, "%s\n", line.c_str());
  drawn_ = static_cast<int>(lines_.size());
  std::fflush(out_);
}

void JobBoard::Update(const nlohmann::json& job) {
  if (interactive_) {
    Clear();
    lines_ = FormatJobLines(job, 30);
    Draw();
    return;
  }
  // On a pipe: a line for each stage whose status or progress decile changed.
  std::vector<std::string> lines = FormatJobLines(job, 20);
  auto stages = job.find("stages");
  if (stages == job.end() || !stages->is_array()) return;
  for (size_t i = 0; i < stages->size(); ++i) {
    const nlohmann::json& stage = (*stages)[i];
    std::string name = stage.value("name", "");
    std::string status = stage.value("status", "");
    int decile = static_cast<int>(stage.value("progress", 0.0) / 10);
    auto& seen = reported_[name];
    if (seen.first == status && seen.second == decile) continue;
    seen = {status, decile};
    if (status == "waiting" && decile == 0) continue;  // nothing worth a line yet
    if (i + 1 < lines.size()) std::fprintf(out_, "%s\n", lines[i + 1].c_str());
  }
  std::fflush(out_);
}

void JobBoard::Log(std::string_view line) {
  Clear();
  std::fprintf(out_, "%.*s\n", static_cast<int>(line.size()), line.data());
  if (interactive_) Draw();
  std::fflush(out_);
}

}  // namespace citymesh::cli
