// A stage child process: fork + exec with its own process group (so one kill takes the stage and
// anything it started), an address-space limit, and its stdout/stderr read line by line.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"

namespace citymesh::service {

struct ChildSpec {
  std::vector<std::string> argv;               // argv[0] is the executable path
  std::optional<uint64_t> memory_limit_bytes;  // RLIMIT_AS of the child
  // Added to the child's niceness: stages are batch work and yield the CPU to a server or an
  // interactive process on the same host.
  int nice = 0;
};

struct ChildExit {
  bool signaled = false;
  int exit_code = -1;            // when !signaled
  int signal = 0;                // when signaled
  std::string Describe() const;  // "exit code 2", "signal 9 (Killed)"
};

using LineCallback = std::function<void(std::string_view line)>;

class ChildProcess {
 public:
  // Lines longer than this are cut, so a stage printing binary garbage cannot exhaust memory.
  static constexpr size_t kMaxLineBytes = 64 * 1024;

  static absl::StatusOr<std::unique_ptr<ChildProcess>> Start(const ChildSpec& spec);
  ~ChildProcess();  // kills the group if it still runs and reaps the child

  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  pid_t pid() const { return pid_; }

  // Waits up to `timeout` for output and hands every complete line to the callbacks. Returns
  // false once both pipes are closed and every line was delivered.
  bool Pump(std::chrono::milliseconds timeout, const LineCallback& on_stdout,
            const LineCallback& on_stderr);

  // SIGKILL to the whole process group.
  void KillGroup();

  // Non-blocking: the exit status once the child has ended.
  std::optional<ChildExit> TryWait();
  // Blocks until the child ends.
  ChildExit Wait();

 private:
  struct Stream {
    int fd = -1;
    std::string partial;
  };
  ChildProcess() = default;
  // Reads what is available; returns false at EOF.
  bool ReadAvailable(Stream& stream, const LineCallback& on_line);

  pid_t pid_ = -1;
  Stream out_, err_;
  std::optional<ChildExit> exit_;
};

}  // namespace citymesh::service
