#include "worker/service/task_executor.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <random>
#include <thread>

#include "absl/strings/str_cat.h"
#include "api/sha256.h"
#include "spdlog/spdlog.h"
#include "worker/core/stage.h"
#include "worker/core/task_dir.h"
#include "worker/service/log.h"

namespace citymesh::service {
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

std::string RandomSuffix() {
  static thread_local std::mt19937_64 random(std::random_device{}());
  return absl::StrCat(absl::Hex(random(), absl::kZeroPad16));
}

// Progress line from the stage: {"progress": f, "message": "..."}; nullopt for anything else.
std::optional<std::pair<double, std::string>> ParseProgressLine(std::string_view line) {
  if (line.empty() || line.front() != '{') return std::nullopt;
  nlohmann::json json = nlohmann::json::parse(line, nullptr, false);
  if (!json.is_object() || !json.contains("progress") || !json["progress"].is_number()) {
    return std::nullopt;
  }
  std::string message;
  if (json.contains("message") && json["message"].is_string()) message = json["message"];
  return std::make_pair(std::clamp(json["progress"].get<double>(), 0.0, 1.0), message);
}

}  // namespace

std::string_view OutcomeName(TaskOutcome outcome) {
  switch (outcome) {
    case TaskOutcome::kCompleted:
      return "completed";
    case TaskOutcome::kFailed:
      return "failed";
    case TaskOutcome::kCancelled:
      return "cancelled";
    case TaskOutcome::kLeaseLost:
      return "lease_lost";
    case TaskOutcome::kAbandoned:
      return "abandoned";
  }
  return "unknown";
}

std::string StageFailureMessage(const ChildExit& exit, std::string_view last_stderr_line,
                                std::optional<uint64_t> memory_limit_bytes) {
  if (!exit.signaled && exit.exit_code == core::kStageOutOfMemory && memory_limit_bytes) {
    return absl::StrCat("stage exceeded memory limit of ", *memory_limit_bytes, " bytes");
  }
  std::string last(last_stderr_line);
  if (exit.signaled) {
    return last.empty()
               ? absl::StrCat("stage crashed: ", exit.Describe())
               : absl::StrCat("stage crashed: ", exit.Describe(), "; last log line: ", last);
  }
  return last.empty() ? absl::StrCat("stage failed with ", exit.Describe()) : last;
}

std::string TargetOfHref(std::string_view href) {
  for (std::string_view scheme : {"http://", "https://"}) {
    if (href.substr(0, scheme.size()) == scheme) {
      size_t slash = href.find('/', scheme.size());
      return slash == std::string_view::npos ? "/" : std::string(href.substr(slash));
    }
  }
  return std::string(href);
}

int RemoveStaleTaskDirs(const fs::path& scratch_dir) {
  int removed = 0;
  std::error_code error;
  for (auto it = fs::directory_iterator(scratch_dir, error);
       !error && it != fs::directory_iterator(); it.increment(error)) {
    if (!it->is_directory() || !it->path().filename().string().starts_with("task-")) continue;
    const fs::path lock_path = it->path() / ".lock";
    bool stale = false;
    int fd = ::open(lock_path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd >= 0) {
      stale = ::flock(fd, LOCK_EX | LOCK_NB) == 0;
      ::close(fd);
    } else {
      std::error_code time_error;
      auto age = fs::file_time_type::clock::now() - fs::last_write_time(it->path(), time_error);
      stale = !time_error && age > std::chrono::minutes(1);
    }
    if (stale) {
      std::error_code remove_error;
      fs::remove_all(it->path(), remove_error);
      if (!remove_error) ++removed;
    }
  }
  return removed;
}

template <typename Call>
absl::Status TaskExecutor::WithRetries(std::string_view what, Call&& call) {
  std::chrono::milliseconds delay = options_.retry_delay;
  absl::Status status;
  for (int attempt = 1; attempt <= options_.report_attempts; ++attempt) {
    status = call();
    if (status.ok() || !IsTransient(status)) return status;
    LogEvent(spdlog::level::warn, "server unreachable, retrying",
             {{"call", std::string(what)},
              {"error", std::string(status.message())},
              {"attempt", attempt}});
    std::this_thread::sleep_for(delay);
    delay = std::min(delay * 2, std::chrono::milliseconds(10'000));
  }
  return status;
}

TaskOutcome TaskExecutor::ReportFailure(const core::Task& task, std::string_view message,
                                        bool retryable) {
  LogEvent(spdlog::level::warn, "task failed",
           {{"task", task.id},
            {"stage", task.stage},
            {"message", std::string(message)},
            {"retryable", retryable}});
  absl::Status status = WithRetries("fail", [&] { return api_.Fail(task, message, retryable); });
  if (status.code() == absl::StatusCode::kAborted) return TaskOutcome::kLeaseLost;
  if (!status.ok()) {
    LogEvent(spdlog::level::err, "could not report failure",
             {{"task", task.id}, {"error", std::string(status.message())}});
  }
  return TaskOutcome::kFailed;
}

std::optional<fs::path> TaskExecutor::SharedInput(const core::TaskInput& input) const {
  if (!options_.shared_data_dir || input.path.empty()) return std::nullopt;
  if (!core::CheckSafeRelativeName(input.path).ok()) return std::nullopt;
  fs::path in_place = *options_.shared_data_dir / input.path;
  std::error_code error;
  // A regular file of the announced size; a stale or foreign mount shows something else, and
  // the input is then downloaded (and verified) instead.
  if (!fs::is_regular_file(fs::symlink_status(in_place, error))) return std::nullopt;
  if (input.size >= 0 && fs::file_size(in_place, error) != static_cast<uintmax_t>(input.size)) {
    return std::nullopt;
  }
  return error ? std::nullopt : std::optional<fs::path>(in_place);
}

absl::Status TaskExecutor::PlaceOutput(const core::Task& task, const OutputFile& output,
                                       const fs::path& path, size_t index) {
  if (!options_.shared_data_dir) return absl::UnavailableError("no shared data directory");
  if (task.placed_dir.empty() || !core::CheckSafeRelativeName(task.placed_dir).ok()) {
    return absl::UnavailableError("the server gave no placed_dir");
  }
  const fs::path folder = *options_.shared_data_dir / task.placed_dir;
  const fs::path placed = folder / absl::StrCat("output-", index);
  std::error_code error;
  fs::create_directories(folder, error);
  // A hard link when scratch and data directory share a file system, else a copy.
  fs::remove(placed, error);
  fs::create_hard_link(path, placed, error);
  if (error) {
    error.clear();
    fs::copy_file(path, placed, fs::copy_options::overwrite_existing, error);
  }
  if (error) {
    LogEvent(spdlog::level::warn, "cannot write into the shared data directory; uploading",
             {{"task", task.id}, {"path", placed.string()}, {"error", error.message()}});
    return absl::UnavailableError(error.message());
  }
  absl::Status status = WithRetries("placed", [&] {
    return api_.Place(task, output, placed.filename().string());
  });
  if (!status.ok() && status.code() != absl::StatusCode::kAborted) {
    LogEvent(spdlog::level::warn, "placed output refused; uploading",
             {{"task", task.id}, {"output", output.name}, {"error", MessageOf(status)}});
    fs::remove(placed, error);
  }
  return status;
}

TaskOutcome TaskExecutor::Run(const core::Task& task) {
  const Clock::time_point started = Clock::now();
  LogEvent(spdlog::level::info, "task leased",
           {{"task", task.id},
            {"job", task.job_id},
            {"stage", task.stage},
            {"index", task.index},
            {"attempt", task.attempt},
            {"inputs", task.inputs.size()}});
  const auto heartbeat_interval = std::chrono::milliseconds(
      static_cast<int64_t>(std::max(0.05, task.heartbeat_interval_s) * 1000));
  Clock::time_point last_heartbeat = Clock::now();

  fs::path root = options_.scratch_dir /
                  absl::StrCat("task-", core::CheckSafeRelativeName(task.id).ok() ? task.id : "x",
                               "-", task.attempt, "-", RandomSuffix());
  // Whatever happens below, the scratch directory goes away with this function.
  struct Cleanup {
    fs::path path;
    bool keep;
    ~Cleanup() {
      std::error_code ignored;
      if (!keep) fs::remove_all(path, ignored);
    }
  } cleanup{root, options_.keep_task_dirs};

  absl::StatusOr<core::TaskDir> dir = core::TaskDir::Create(root);
  if (!dir.ok()) return ReportFailure(task, MessageOf(dir.status()), true);
  // Held while the task runs, so RemoveStaleTaskDirs of another worker leaves the directory alone
  // and a directory whose lock is free is known to be left over.
  struct LockFile {
    int fd = -1;
    ~LockFile() {
      if (fd >= 0) ::close(fd);
    }
  } lock{::open((root / ".lock").c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0600)};
  if (lock.fd >= 0) ::flock(lock.fd, LOCK_EX);

  // Pending progress and log to send with the next heartbeat.
  HeartbeatRequest pending;
  auto send_heartbeat = [&]() -> HeartbeatAnswer {
    last_heartbeat = Clock::now();
    absl::StatusOr<HeartbeatAnswer> answer = api_.Heartbeat(task, pending);
    if (!answer.ok()) {
      // The server may be restarting; the stage goes on and the next heartbeat tries again.
      LogEvent(spdlog::level::warn, "heartbeat failed",
               {{"task", task.id}, {"error", std::string(answer.status().message())}});
      if (pending.log.size() > options_.max_pending_log_lines) {
        pending.log.erase(pending.log.begin(),
                          pending.log.end() - static_cast<long>(options_.max_pending_log_lines));
      }
      return {};
    }
    pending.log.clear();
    return *answer;
  };

  // 1. Inputs: read in place from the shared data directory, or downloaded and verified against
  // their sha256.
  int inputs_in_place = 0;
  for (size_t i = 0; i < task.inputs.size(); ++i) {
    const core::TaskInput& input = task.inputs[i];
    if (Abandoning()) return ReportFailure(task, "worker shutting down", true);
    absl::StatusOr<fs::path> path = dir->InputPath(input.name);
    if (!path.ok()) return ReportFailure(task, MessageOf(path.status()), false);
    std::error_code error;
    fs::create_directories(path->parent_path(), error);
    if (std::optional<fs::path> shared = SharedInput(input)) {
      fs::create_symlink(*shared, *path, error);
      if (!error) {
        ++inputs_in_place;
        continue;
      }
    }
    absl::Status status;
    for (int attempt = 1; attempt <= 2; ++attempt) {
      core::TaskInput request = input;
      request.href = TargetOfHref(input.href);
      status = WithRetries("download", [&] { return api_.Download(task, request, *path); });
      if (status.ok() && !input.sha256.empty()) {
        absl::StatusOr<std::string> sha = api::Sha256File(*path);
        if (!sha.ok()) {
          status = sha.status();
        } else if (*sha != input.sha256) {
          status = absl::DataLossError(absl::StrCat("input ", input.name, ": sha256 ", *sha,
                                                    " differs from the expected ", input.sha256));
        }
      }
      if (status.ok() || status.code() != absl::StatusCode::kDataLoss) break;
    }
    if (status.code() == absl::StatusCode::kAborted) return TaskOutcome::kLeaseLost;
    if (!status.ok()) return ReportFailure(task, MessageOf(status), true);
    if (Clock::now() - last_heartbeat >= heartbeat_interval) {
      pending.progress = 0;
      pending.message = absl::StrCat("downloaded ", i + 1, "/", task.inputs.size(), " inputs");
      HeartbeatAnswer answer = send_heartbeat();
      if (answer.lease_lost) return TaskOutcome::kLeaseLost;
      if (answer.cancel) return TaskOutcome::kCancelled;
    }
  }
  if (inputs_in_place > 0) {
    LogEvent(spdlog::level::info, "inputs read in place",
             {{"task", task.id}, {"in_place", inputs_in_place}, {"inputs", task.inputs.size()}});
  }
  if (absl::Status s = dir->WriteTask(task); !s.ok())
    return ReportFailure(task, MessageOf(s), true);

  // 2. The stage, supervised.
  ChildSpec spec;
  spec.argv = {options_.stage_executable.string(),
               "stage-exec",
               "--stage",
               task.stage,
               "--task-dir",
               root.string()};
  if (options_.enable_test_stages) spec.argv.push_back("--enable-test-stages");
  spec.memory_limit_bytes = options_.memory_limit_bytes;
  spec.nice = options_.stage_nice;
  absl::StatusOr<std::unique_ptr<ChildProcess>> child = ChildProcess::Start(spec);
  if (!child.ok()) return ReportFailure(task, MessageOf(child.status()), true);

  std::string last_stderr_line;
  auto on_stdout = [&](std::string_view line) {
    if (auto progress = ParseProgressLine(line)) {
      pending.progress = progress->first;
      pending.message = progress->second;
    } else if (!line.empty()) {
      pending.log.emplace_back(line);  // stray stdout output is still worth seeing in the log
    }
  };
  size_t dropped_log_lines = 0;
  auto on_stderr = [&](std::string_view line) {
    if (line.empty()) return;
    last_stderr_line = line;
    // A chatty stage must not turn heartbeats into megabyte bodies: beyond the cap, lines are
    // counted and the count is sent instead.
    if (pending.log.size() >= options_.max_pending_log_lines) {
      ++dropped_log_lines;
      return;
    }
    if (dropped_log_lines > 0) {
      pending.log.push_back(absl::StrCat("... ", dropped_log_lines, " log lines dropped"));
      dropped_log_lines = 0;
    }
    pending.log.emplace_back(line);
    LogEvent(spdlog::level::info, "stage log", {{"task", task.id}, {"line", std::string(line)}});
  };

  std::optional<TaskOutcome> killed_for;
  std::optional<Clock::time_point> exited_at;
  while (true) {
    auto until_heartbeat = std::chrono::duration_cast<std::chrono::milliseconds>(
        last_heartbeat + heartbeat_interval - Clock::now());
    auto wait =
        std::clamp(until_heartbeat, std::chrono::milliseconds(0), std::chrono::milliseconds(200));
    bool open = (*child)->Pump(wait, on_stdout, on_stderr);
    if (!exited_at && (*child)->TryWait()) exited_at = Clock::now();
    if (!open) break;
    // The stage ended but something it started still holds the pipes: end the group.
    if (exited_at && Clock::now() - *exited_at > std::chrono::seconds(2)) (*child)->KillGroup();
    if (!killed_for && Abandoning()) {
      (*child)->KillGroup();
      killed_for = TaskOutcome::kAbandoned;
    }
    if (!killed_for && Clock::now() - last_heartbeat >= heartbeat_interval) {
      HeartbeatAnswer answer = send_heartbeat();
      if (answer.lease_lost || answer.cancel) {
        (*child)->KillGroup();
        killed_for = answer.lease_lost ? TaskOutcome::kLeaseLost : TaskOutcome::kCancelled;
        LogEvent(spdlog::level::info,
                 answer.lease_lost ? "lease lost, stage killed" : "task cancelled, stage killed",
                 {{"task", task.id}});
      }
    }
  }
  ChildExit exit = (*child)->Wait();
  (*child)->KillGroup();  // nothing of the stage may outlive it
  child->reset();
  double seconds = std::chrono::duration<double>(Clock::now() - started).count();
  LogEvent(
      spdlog::level::info, "stage ended",
      {{"task", task.id}, {"stage", task.stage}, {"exit", exit.Describe()}, {"seconds", seconds}});

  if (killed_for == TaskOutcome::kAbandoned) {
    ReportFailure(task, "worker shutting down: stage stopped", true);
    return TaskOutcome::kAbandoned;
  }
  if (killed_for) return *killed_for;
  // The stage's last log lines (for validate: every problem found) go with one more heartbeat,
  // so the job log has them whether the stage succeeded or not.
  if (dropped_log_lines > 0) {
    pending.log.push_back(absl::StrCat("... ", dropped_log_lines, " log lines dropped"));
  }
  if (!pending.log.empty()) {
    pending.message =
        exit.signaled || exit.exit_code != core::kStageOk ? "stage failed" : "uploading outputs";
    HeartbeatAnswer answer = send_heartbeat();
    if (answer.lease_lost) return TaskOutcome::kLeaseLost;
    if (answer.cancel) return TaskOutcome::kCancelled;
  }
  if (exit.signaled || exit.exit_code != core::kStageOk) {
    bool retryable = exit.signaled || core::IsRetryableExitCode(exit.exit_code);
    return ReportFailure(
        task, StageFailureMessage(exit, last_stderr_line, options_.memory_limit_bytes), retryable);
  }

  // 3. Outputs and completion.
  absl::StatusOr<std::vector<std::string>> names = dir->ListOutputs();
  if (!names.ok()) return ReportFailure(task, MessageOf(names.status()), true);
  std::vector<OutputFile> outputs;
  for (const std::string& name : *names) {
    fs::path path = dir->outputs_dir() / name;
    absl::StatusOr<std::string> sha = api::Sha256File(path);
    if (!sha.ok()) return ReportFailure(task, MessageOf(sha.status()), true);
    OutputFile output{name, *sha, static_cast<int64_t>(fs::file_size(path))};
    absl::Status status = PlaceOutput(task, output, path, outputs.size());
    if (!status.ok() && status.code() != absl::StatusCode::kAborted) {
      status = WithRetries("upload", [&] { return api_.Upload(task, output, path); });
    }
    if (status.code() == absl::StatusCode::kAborted) return TaskOutcome::kLeaseLost;
    if (!status.ok()) return ReportFailure(task, MessageOf(status), true);
    outputs.push_back(std::move(output));
    if (Clock::now() - last_heartbeat >= heartbeat_interval) {
      HeartbeatAnswer answer = send_heartbeat();
      if (answer.lease_lost) return TaskOutcome::kLeaseLost;
      if (answer.cancel) return TaskOutcome::kCancelled;
    }
  }
  absl::StatusOr<nlohmann::json> summary = dir->ReadSummary();
  if (!summary.ok()) return ReportFailure(task, MessageOf(summary.status()), true);
  absl::Status status =
      WithRetries("complete", [&] { return api_.Complete(task, *summary, outputs); });
  if (status.code() == absl::StatusCode::kAborted) return TaskOutcome::kLeaseLost;
  if (!status.ok()) return ReportFailure(task, MessageOf(status), true);
  LogEvent(spdlog::level::info, "task completed",
           {{"task", task.id},
            {"stage", task.stage},
            {"outputs", outputs.size()},
            {"seconds", std::chrono::duration<double>(Clock::now() - started).count()}});
  return TaskOutcome::kCompleted;
}

}  // namespace citymesh::service
