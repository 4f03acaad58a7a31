// Starting the embedded server for `citymesh run`: binaries beside this one, started with
// posix_spawn, output captured or sent to a log file.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace citymesh::cli {

// The directory of the running binary (/proc/self/exe), where citymesh-server and
// citymesh-worker are installed beside citymesh.
std::filesystem::path OwnBinaryDir();

// Runs argv to its end and returns its stdout; a non-zero exit is an error quoting its stderr.
absl::StatusOr<std::string> RunAndCapture(const std::vector<std::string>& argv);

// Starts argv with stdout and stderr appended to log_path; returns its pid.
absl::StatusOr<pid_t> StartWithLog(const std::vector<std::string>& argv,
                                   const std::filesystem::path& log_path);

// The exit status if the process has ended (reaping it), nullopt while it runs.
std::optional<int> ExitedStatus(pid_t pid);

// SIGTERM, then SIGKILL after `grace`; reaps the process. Returns its wait status.
int StopProcess(pid_t pid, std::chrono::milliseconds grace);

// The last `lines` lines of a text file ("" when unreadable), for error messages.
std::string TailOfFile(const std::filesystem::path& path, int lines);

}  // namespace citymesh::cli
