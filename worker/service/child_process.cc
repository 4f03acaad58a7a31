#include "worker/service/child_process.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "absl/strings/str_cat.h"

namespace citymesh::service {
namespace {

void CloseFd(int& fd) {
  if (fd >= 0) ::close(fd);
  fd = -1;
}

ChildExit FromWaitStatus(int status) {
  ChildExit result;
  if (WIFSIGNALED(status)) {
    result.signaled = true;
    result.signal = WTERMSIG(status);
  } else {
    result.exit_code = WEXITSTATUS(status);
  }
  return result;
}

}  // namespace

std::string ChildExit::Describe() const {
  if (signaled) return absl::StrCat("signal ", signal, " (", ::strsignal(signal), ")");
  return absl::StrCat("exit code ", exit_code);
}

absl::StatusOr<std::unique_ptr<ChildProcess>> ChildProcess::Start(const ChildSpec& spec) {
  if (spec.argv.empty()) return absl::InvalidArgumentError("child process: empty argv");
  // Everything the child needs is prepared before fork: after fork in a threaded process only
  // async-signal-safe calls are allowed.
  std::vector<char*> argv;
  for (const std::string& arg : spec.argv) argv.push_back(const_cast<char*>(arg.c_str()));
  argv.push_back(nullptr);
  int out_pipe[2], err_pipe[2], exec_error_pipe[2];
  if (::pipe2(out_pipe, O_CLOEXEC) != 0) return absl::InternalError("pipe failed");
  if (::pipe2(err_pipe, O_CLOEXEC) != 0) {
    ::close(out_pipe[0]);
    ::close(out_pipe[1]);
    return absl::InternalError("pipe failed");
  }
  if (::pipe2(exec_error_pipe, O_CLOEXEC) != 0) {
    for (int fd : {out_pipe[0], out_pipe[1], err_pipe[0], err_pipe[1]}) ::close(fd);
    return absl::InternalError("pipe failed");
  }
  rlimit limit{};
  if (spec.memory_limit_bytes) limit.rlim_cur = limit.rlim_max = *spec.memory_limit_bytes;

  pid_t pid = ::fork();
  if (pid < 0) {
    int error = errno;
    for (int fd : {out_pipe[0], out_pipe[1], err_pipe[0], err_pipe[1], exec_error_pipe[0],
                   exec_error_pipe[1]}) {
      ::close(fd);
    }
    return absl::ResourceExhaustedError(absl::StrCat("fork failed: ", std::strerror(error)));
  }
  if (pid == 0) {
    ::setpgid(0, 0);
    // The worker blocks SIGTERM/SIGINT for its signal thread; the stage must get them normally.
    sigset_t none;
    sigemptyset(&none);
    ::sigprocmask(SIG_SETMASK, &none, nullptr);
    ::signal(SIGPIPE, SIG_DFL);
    if (spec.memory_limit_bytes) ::setrlimit(RLIMIT_AS, &limit);
    if (spec.nice > 0) [[maybe_unused]] int ignored = ::nice(spec.nice);
    ::dup2(out_pipe[1], STDOUT_FILENO);  // dup2 clears O_CLOEXEC on the new descriptor
    ::dup2(err_pipe[1], STDERR_FILENO);
    int devnull = ::open("/dev/null", O_RDONLY);
    if (devnull >= 0) ::dup2(devnull, STDIN_FILENO);
    ::execv(argv[0], argv.data());
    int error = errno;
    [[maybe_unused]] ssize_t ignored = ::write(exec_error_pipe[1], &error, sizeof(error));
    ::_exit(127);
  }
  ::setpgid(pid, pid);  // also in the parent, so a kill right after Start reaches the group
  ::close(out_pipe[1]);
  ::close(err_pipe[1]);
  ::close(exec_error_pipe[1]);
  int exec_error = 0;
  ssize_t n;
  do {
    n = ::read(exec_error_pipe[0], &exec_error, sizeof(exec_error));
  } while (n < 0 && errno == EINTR);
  ::close(exec_error_pipe[0]);
  if (n == sizeof(exec_error)) {
    ::close(out_pipe[0]);
    ::close(err_pipe[0]);
    int status;
    ::waitpid(pid, &status, 0);
    return absl::NotFoundError(
        absl::StrCat("cannot run ", spec.argv[0], ": ", std::strerror(exec_error)));
  }
  auto child = std::unique_ptr<ChildProcess>(new ChildProcess());
  child->pid_ = pid;
  child->out_.fd = out_pipe[0];
  child->err_.fd = err_pipe[0];
  return child;
}

ChildProcess::~ChildProcess() {
  if (pid_ > 0 && !exit_) {
    KillGroup();
    Wait();
  }
  CloseFd(out_.fd);
  CloseFd(err_.fd);
}

bool ChildProcess::ReadAvailable(Stream& stream, const LineCallback& on_line) {
  char buffer[16384];
  ssize_t n = ::read(stream.fd, buffer, sizeof(buffer));
  if (n < 0 && (errno == EINTR || errno == EAGAIN)) return true;
  if (n <= 0) {
    if (!stream.partial.empty()) on_line(stream.partial);
    stream.partial.clear();
    CloseFd(stream.fd);
    return false;
  }
  std::string_view data(buffer, static_cast<size_t>(n));
  while (!data.empty()) {
    size_t newline = data.find('\n');
    std::string_view piece = data.substr(0, newline);
    if (stream.partial.size() < kMaxLineBytes) {
      stream.partial.append(piece.substr(0, kMaxLineBytes - stream.partial.size()));
    }
    if (newline == std::string_view::npos) break;
    on_line(stream.partial);
    stream.partial.clear();
    data.remove_prefix(newline + 1);
  }
  return true;
}

bool ChildProcess::Pump(std::chrono::milliseconds timeout, const LineCallback& on_stdout,
                        const LineCallback& on_stderr) {
  if (out_.fd < 0 && err_.fd < 0) return false;
  pollfd fds[2];
  int count = 0;
  Stream* streams[2];
  for (Stream* stream : {&out_, &err_}) {
    if (stream->fd < 0) continue;
    fds[count] = {stream->fd, POLLIN, 0};
    streams[count++] = stream;
  }
  int ready = ::poll(fds, count, static_cast<int>(timeout.count()));
  if (ready <= 0) return true;  // timeout or EINTR: the caller loops
  for (int i = 0; i < count; ++i) {
    if (fds[i].revents & (POLLIN | POLLHUP | POLLERR)) {
      ReadAvailable(*streams[i], streams[i] == &out_ ? on_stdout : on_stderr);
    }
  }
  return out_.fd >= 0 || err_.fd >= 0;
}

void ChildProcess::KillGroup() {
  // Also after the child itself ended: grandchildren may still hold the group (and our pipes).
  if (pid_ > 0) ::kill(-pid_, SIGKILL);
}

std::optional<ChildExit> ChildProcess::TryWait() {
  if (exit_) return exit_;
  int status;
  pid_t r = ::waitpid(pid_, &status, WNOHANG);
  if (r == pid_) exit_ = FromWaitStatus(status);
  return exit_;
}

ChildExit ChildProcess::Wait() {
  if (exit_) return *exit_;
  int status;
  pid_t r;
  do {
    r = ::waitpid(pid_, &status, 0);
  } while (r < 0 && errno == EINTR);
  exit_ = r == pid_ ? FromWaitStatus(status) : ChildExit{};
  return *exit_;
}

}  // namespace citymesh::service
