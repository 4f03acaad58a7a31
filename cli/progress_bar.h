// Progress display on stderr: a redrawn bar when stderr is a terminal, plain lines at a
// moderate rate otherwise (logs and CI output stay readable).
#pragma once

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <map>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

#include "nlohmann/json.hpp"

namespace citymesh::cli {

// "812 B", "3.4 KiB", "12.0 MiB", "1.50 GiB".
std::string FormatBytes(uint64_t bytes);

// "[#########-----------]  45%" with `width` cells; fraction clamped to [0, 1].
std::string FormatBar(double fraction, int width);

// One transfer line: "upload [####------]  40%  12.0 MiB / 30.0 MiB  8.0 MiB/s  4/10 files".
std::string FormatTransferLine(std::string_view label, uint64_t done_bytes, uint64_t total_bytes,
                               double seconds, int files_done, int files_total, int bar_width);

// One line per stage of a job status (job_status.schema.json):
// "validate      [##########] 100%  successful" (+ "  3/4 tasks" when fanned out, + message).
std::vector<std::string> FormatJobLines(const nlohmann::json& job_status, int bar_width);

bool IsTerminal(std::FILE* stream);

// Byte-transfer progress shared by upload threads.
class TransferProgress {
 public:
  TransferProgress(std::FILE* out, bool interactive, std::string label, uint64_t total_bytes,
                   int total_files);
  void AddBytes(int64_t delta);  // may be negative when a resumed file restarts lower
  void FileDone();
  void Finish();  // final line

 private:
  void RenderLocked(bool force);
  std::FILE* out_;
  bool interactive_;
  std::string label_;
  uint64_t total_bytes_;
  int total_files_;
  std::mutex mutex_;
  int64_t done_bytes_ = 0;
  int files_done_ = 0;
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
  std::chrono::steady_clock::time_point last_render_{};
};

// Per-stage bars of a job, redrawn in place on a terminal; on a pipe a line per change of status
// or per 10 % of progress.
class JobBoard {
 public:
  JobBoard(std::FILE* out, bool interactive) : out_(out), interactive_(interactive) {}
  void Update(const nlohmann::json& job_status);
  void Log(std::string_view line);  // printed above the bars

 private:
  void Clear();
  void Draw();
  std::FILE* out_;
  bool interactive_;
  std::vector<std::string> lines_;  // what is drawn now
  int drawn_ = 0;
  std::map<std::string, std::pair<std::string, int>> reported_;  // stage → (status, decile)
};

}  // namespace citymesh::cli
