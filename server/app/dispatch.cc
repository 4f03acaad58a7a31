#include "server/app/dispatch.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <sstream>

#include "server/store/strings.h"

namespace citymesh::server {

DispatchDecision PlanDispatch(const DispatchPolicy& policy, const DispatchState& state,
                              double idle_for_seconds) {
  DispatchDecision decision;
  const int ours = state.pending_workers + state.running_workers;
  if (state.queue_depth <= 0) {
    decision.cancel_all =
        state.leases_active <= 0 && ours > 0 && idle_for_seconds >= policy.idle_seconds;
    return decision;
  }
  const int64_t slots = std::max(1, policy.worker_slots);
  const int64_t free_running_slots =
      std::max<int64_t>(0, state.running_workers * slots - state.leases_active);
  const int64_t uncovered =
      state.queue_depth - int64_t{state.pending_workers} * slots - free_running_slots;
  if (uncovered <= 0) return decision;
  int64_t want = (uncovered + slots - 1) / slots;
  want = std::min<int64_t>(want, policy.max_workers - ours);
  want = std::min<int64_t>(want, policy.max_submit_per_poll);
  decision.submit = static_cast<int>(std::max<int64_t>(0, want));
  return decision;
}

std::string ShellQuote(const std::string& word) {
  std::string out = "'";
  for (char c : word) {
    if (c == '\'') {
      out += "'\\''";
    } else {
      out += c;
    }
  }
  return out + "'";
}

absl::StatusOr<CommandResult> RunCommand(
    const std::vector<std::string>& argv,
    const std::vector<std::pair<std::string, std::string>>& env,
    std::chrono::milliseconds timeout) {
  if (argv.empty()) return absl::InvalidArgumentError("RunCommand: empty command");
  int out_pipe[2], err_pipe[2], exec_pipe[2];
  if (pipe2(out_pipe, O_CLOEXEC) != 0) return absl::InternalError("pipe failed");
  if (pipe2(err_pipe, O_CLOEXEC) != 0) {
    close(out_pipe[0]);
    close(out_pipe[1]);
    return absl::InternalError("pipe failed");
  }
  // Written by the child only when exec fails (closed on a successful exec): tells "cannot
  // start" from "started and failed".
  if (pipe2(exec_pipe, O_CLOEXEC) != 0) {
    for (int fd : {out_pipe[0], out_pipe[1], err_pipe[0], err_pipe[1]}) close(fd);
    return absl::InternalError("pipe failed");
  }
  std::vector<std::string> args = argv;
  std::vector<char*> c_argv;
  for (auto& a : args) c_argv.push_back(a.data());
  c_argv.push_back(nullptr);
  // The environment is built before fork: after fork in a threaded process the child may only
  // call async-signal-safe functions (no setenv, no malloc).
  std::vector<std::string> env_strings;
  for (const auto& [key, value] : env) env_strings.push_back(key + "=" + value);
  for (char** e = environ; *e != nullptr; ++e) {
    std::string entry = *e;
    std::string key = entry.substr(0, entry.find('='));
    bool replaced =
        std::any_of(env.begin(), env.end(), [&](const auto& kv) { return kv.first == key; });
    if (!replaced) env_strings.push_back(std::move(entry));
  }
  std::vector<char*> c_env;
  for (auto& e : env_strings) c_env.push_back(e.data());
  c_env.push_back(nullptr);

  pid_t pid = fork();
  if (pid < 0) {
    for (int fd : {out_pipe[0], out_pipe[1], err_pipe[0], err_pipe[1], exec_pipe[0], exec_pipe[1]})
      close(fd);
    return absl::InternalError(Cat("fork failed: ", std::strerror(errno)));
  }
  if (pid == 0) {
    // Child: the server blocks SIGTERM/SIGINT/SIGCHLD in every thread; the tool gets a clean
    // mask.
    sigset_t none;
    sigemptyset(&none);
    sigprocmask(SIG_SETMASK, &none, nullptr);
    int devnull = open("/dev/null", O_RDONLY);
    if (devnull >= 0) dup2(devnull, 0);
    dup2(out_pipe[1], 1);
    dup2(err_pipe[1], 2);
    execvpe(c_argv[0], c_argv.data(), c_env.data());
    int error = errno;
    ssize_t ignored = write(exec_pipe[1], &error, sizeof error);
    (void)ignored;
    _exit(127);
  }
  close(out_pipe[1]);
  close(err_pipe[1]);
  close(exec_pipe[1]);
  int exec_error = 0;
  ssize_t got = read(exec_pipe[0], &exec_error, sizeof exec_error);
  close(exec_pipe[0]);

  CommandResult result;
  bool timed_out = false;
  auto deadline = std::chrono::steady_clock::now() + timeout;
  pollfd fds[2] = {{out_pipe[0], POLLIN, 0}, {err_pipe[0], POLLIN, 0}};
  std::string* sinks[2] = {&result.out, &result.err};
  int open_fds = 2;
  while (open_fds > 0) {
    auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) {
      timed_out = true;
      kill(pid, SIGKILL);
      break;
    }
    int ready = poll(fds, 2, static_cast<int>(std::min<int64_t>(left.count(), 1000)));
    if (ready < 0 && errno != EINTR) break;
    for (int i = 0; i < 2; ++i) {
      if (fds[i].fd < 0 || !(fds[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
      char buffer[4096];
      ssize_t n = read(fds[i].fd, buffer, sizeof buffer);
      if (n > 0) {
        sinks[i]->append(buffer, static_cast<size_t>(n));
      } else if (n == 0 || errno != EINTR) {
        close(fds[i].fd);
        fds[i].fd = -1;
        --open_fds;
      }
    }
  }
  for (auto& fd : fds) {
    if (fd.fd >= 0) close(fd.fd);
  }
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (got == static_cast<ssize_t>(sizeof exec_error)) {
    return absl::NotFoundError(Cat("cannot run ", argv[0], ": ", std::strerror(exec_error)));
  }
  if (timed_out) {
    return absl::DeadlineExceededError(
        Cat(argv[0], " did not finish within ", timeout.count() / 1000.0, " s"));
  }
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return result;
}

namespace {
std::string FirstLine(const std::string& text) {
  std::string line = text.substr(0, text.find('\n'));
  return line.size() > 300 ? line.substr(0, 300) + "…" : line;
}
}  // namespace

std::string SlurmDispatcher::Tool(const std::string& name) const {
  if (options_.slurm_bin_dir.empty()) return name;
  return options_.slurm_bin_dir + "/" + name;
}

absl::StatusOr<std::unique_ptr<SlurmDispatcher>> SlurmDispatcher::Create(
    SlurmDispatchOptions options, Logger logger) {
  if (options.server_url.empty() || options.worker_token.empty() || options.worker_binary.empty() ||
      options.job_name.empty()) {
    return absl::InvalidArgumentError(
        "--dispatch slurm: the server URL, worker token, worker binary and job name must be set");
  }
  if (options.policy.max_workers < 1) {
    return absl::InvalidArgumentError("--dispatch-max-workers must be at least 1");
  }
  std::unique_ptr<SlurmDispatcher> dispatcher(
      new SlurmDispatcher(std::move(options), std::move(logger)));
  std::string versions;
  for (const char* tool : {"sbatch", "squeue", "scancel"}) {
    auto ran =
        RunCommand({dispatcher->Tool(tool), "--version"}, {}, dispatcher->options_.command_timeout);
    if (!ran.ok()) {
      return absl::FailedPreconditionError(
          Cat("--dispatch slurm: ", ran.status().message(),
              " (install the Slurm client commands, Debian package slurm-client, or pass "
              "--slurm-bin-dir DIR)"));
    }
    if (ran->exit_code != 0) {
      return absl::FailedPreconditionError(Cat("--dispatch slurm: `", tool, " --version` exited ",
                                               ran->exit_code, ": ", FirstLine(ran->err)));
    }
    if (versions.empty()) versions = FirstLine(ran->out);
  }
  // squeue reaches the controller (sbatch --version does not): a cluster that is down or a
  // slurm.conf that is missing is reported at start, not at the first queued task.
  auto counted = dispatcher->CountWorkers();
  if (!counted.ok()) return counted.status();
  dispatcher->logger_("info", "slurm dispatch ready",
                      {{"slurm", versions},
                       {"job_name", dispatcher->options_.job_name},
                       {"max_workers", dispatcher->options_.policy.max_workers},
                       {"worker_slots", dispatcher->options_.policy.worker_slots},
                       {"idle_seconds", dispatcher->options_.policy.idle_seconds},
                       {"server_url", dispatcher->options_.server_url},
                       {"pending", counted->first},
                       {"running", counted->second}});
  return dispatcher;
}

absl::StatusOr<std::pair<int, int>> SlurmDispatcher::CountWorkers() {
  // -r: one line per array element; %i job id (123_4), %T state in long form.
  auto ran = RunCommand(
      {Tool("squeue"), "--noheader", "--array", "--name=" + options_.job_name, "--format=%i %T"},
      {}, options_.command_timeout);
  if (!ran.ok()) return ran.status();
  if (ran->exit_code != 0) {
    return absl::UnavailableError(Cat("squeue exited ", ran->exit_code, ": ", FirstLine(ran->err)));
  }
  int pending = 0, running = 0;
  std::istringstream lines(ran->out);
  std::string id, state;
  while (lines >> id >> state) {
    if (state == "PENDING" || state == "CONFIGURING" || state == "REQUEUED" ||
        state == "REQUEUE_HOLD" || state == "RESV_DEL_HOLD") {
      ++pending;
    } else {
      ++running;  // RUNNING, COMPLETING, SUSPENDED, ...: started, holding a node
    }
  }
  return std::make_pair(pending, running);
}

absl::Status SlurmDispatcher::Submit(int workers) {
  const int slots = std::max(1, options_.policy.worker_slots);
  std::string command = Cat("exec ", ShellQuote(options_.worker_binary), " --slots ", slots);
  for (const auto& arg : options_.worker_args) command += " " + ShellQuote(arg);
  std::vector<std::string> argv = {Tool("sbatch"),
                                   "--parsable",
                                   "--job-name=" + options_.job_name,
                                   Cat("--array=0-", workers - 1),
                                   "--ntasks=1",
                                   Cat("--cpus-per-task=", slots)};
  if (!options_.log_dir.empty()) {
    argv.push_back("--output=" + options_.log_dir + "/" + options_.job_name + "-%A_%a.out");
  }
  argv.insert(argv.end(), options_.sbatch_args.begin(), options_.sbatch_args.end());
  argv.push_back("--wrap=" + command);
  // The token travels in the environment (sbatch exports it to the job), not in argv.
  auto ran = RunCommand(
      argv,
      {{"CITYMESH_SERVER", options_.server_url}, {"CITYMESH_WORKER_TOKEN", options_.worker_token}},
      options_.command_timeout);
  if (!ran.ok()) return ran.status();
  if (ran->exit_code != 0) {
    return absl::UnavailableError(Cat("sbatch exited ", ran->exit_code, ": ", FirstLine(ran->err)));
  }
  std::string job = FirstLine(ran->out);
  job = job.substr(0, job.find(';'));  // --parsable: "JOBID[;CLUSTER]"
  if (job.empty() || !std::all_of(job.begin(), job.end(), ::isdigit)) {
    return absl::UnavailableError(Cat("sbatch printed no job id: ", FirstLine(ran->out)));
  }
  submitted_jobs_.push_back(job);
  workers_submitted_ += workers;
  logger_("info", "slurm workers submitted",
          {{"slurm_job", job}, {"workers", workers}, {"job_name", options_.job_name}});
  return absl::OkStatus();
}

absl::Status SlurmDispatcher::Poll(int64_t queue_depth, int64_t leases_active,
                                   std::chrono::steady_clock::time_point now) {
  if (queue_depth > 0 || leases_active > 0) {
    busy_at_ = now;
    cancelled_for_idle_ = false;
  }
  auto counted = CountWorkers();
  if (!counted.ok()) return counted.status();
  DispatchState state{.queue_depth = queue_depth,
                      .leases_active = leases_active,
                      .pending_workers = counted->first,
                      .running_workers = counted->second};
  double idle_for = std::chrono::duration<double>(now - busy_at_).count();
  DispatchDecision decision = PlanDispatch(options_.policy, state, idle_for);
  if (decision.cancel_all && !cancelled_for_idle_) {
    cancelled_for_idle_ = true;
    return CancelAll(Cat("idle for ", static_cast<int64_t>(idle_for), " s"));
  }
  if (decision.submit > 0 && now >= no_submit_before_) {
    absl::Status submitted = Submit(decision.submit);
    if (!submitted.ok()) {
      no_submit_before_ = now + options_.submit_backoff;
      return absl::Status(submitted.code(),
                          Cat(submitted.message(), " (next submission in ",
                              options_.submit_backoff.count(), " s at the earliest)"));
    }
  }
  return absl::OkStatus();
}

absl::Status SlurmDispatcher::CancelAll(const std::string& reason) {
  auto counted = CountWorkers();
  if (counted.ok() && counted->first + counted->second == 0) return absl::OkStatus();
  // By name (and user: scancel refuses other users' jobs anyway), so workers submitted by an
  // earlier run of this server on the same data directory are found too. Slurm sends SIGTERM:
  // each worker stops leasing and hands back a task it cannot finish in --drain-seconds.
  auto ran =
      RunCommand({Tool("scancel"), "--name=" + options_.job_name}, {}, options_.command_timeout);
  if (!ran.ok()) return ran.status();
  if (ran->exit_code != 0) {
    return absl::UnavailableError(
        Cat("scancel exited ", ran->exit_code, ": ", FirstLine(ran->err)));
  }
  logger_("info", "slurm workers cancelled",
          {{"job_name", options_.job_name},
           {"reason", reason},
           {"pending", counted.ok() ? counted->first : -1},
           {"running", counted.ok() ? counted->second : -1}});
  return absl::OkStatus();
}

}  // namespace citymesh::server
