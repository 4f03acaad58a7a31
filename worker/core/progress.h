// Progress reporting from inside a stage. A stage only sees the abstract Progress; in a stage
// child process it is a JsonLinesProgress writing the lines the worker parses (api/README.md,
// "Stage processes"), in tests a RecordingProgress.
#pragma once

#include <cstdio>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

namespace citymesh {

class Progress {
 public:
  virtual ~Progress() = default;
  // `fraction` is the part of the stage done, 0..1 (clamped); `message` says what is happening.
  virtual void Report(double fraction, std::string_view message) = 0;
};

// Writes {"progress": f, "message": "..."} lines and flushes each, so the supervising worker sees
// progress as it happens. Safe to call from several threads.
class JsonLinesProgress final : public Progress {
 public:
  explicit JsonLinesProgress(std::FILE* out = stdout) : out_(out) {}
  void Report(double fraction, std::string_view message) override;

 private:
  std::FILE* out_;
  std::mutex mutex_;
};

// Maps a sub-task's 0..1 onto [begin, end] of a parent, so a stage made of steps can hand each
// step its own Progress.
class SubProgress final : public Progress {
 public:
  SubProgress(Progress& parent, double begin, double end)
      : parent_(parent), begin_(begin), end_(end) {}
  void Report(double fraction, std::string_view message) override;

 private:
  Progress& parent_;
  double begin_, end_;
};

// Keeps every report; for tests.
class RecordingProgress final : public Progress {
 public:
  struct Entry {
    double fraction;
    std::string message;
  };
  void Report(double fraction, std::string_view message) override;
  std::vector<Entry> entries() const;

 private:
  mutable std::mutex mutex_;
  std::vector<Entry> entries_;
};

// Clamps to [0, 1]; NaN becomes 0 so a broken computation cannot produce invalid JSON.
double ClampFraction(double fraction);

// One progress line as the worker expects it, without the newline.
std::string ProgressLine(double fraction, std::string_view message);

}  // namespace citymesh
