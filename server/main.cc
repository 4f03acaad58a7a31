// citymesh-server: the HTTP job server (DESIGN.md §5).
//
//   citymesh-server [serve] --data DIR --listen ADDR:PORT [--local-workers N] [--config F]
//                   [--enable-test-stages] [--dispatch slurm [--dispatch-max-workers N] ...]
//   citymesh-server token create --data DIR --tenant T [--worker] [--label L]
//   citymesh-server fsck --data DIR [--repair] [--deep]
//   citymesh-server backup --data DIR --out BACKUP_DIR
//   citymesh-server restore --from BACKUP_DIR --data DIR
#include <signal.h>
#include <spdlog/sinks/stdout_sinks.h>
#include <spdlog/spdlog.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <iostream>
#include <optional>
#include <thread>
#include <vector>

#include "nlohmann/json.hpp"
#include "server/app/auth.h"
#include "server/app/dispatch.h"
#include "server/app/maintenance.h"
#include "server/app/router.h"
#include "server/http/listener.h"
#include "server/store/blob.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace {
namespace fs = std::filesystem;

// One JSON object per line on stderr: {"time", "level", "msg", ...fields}.
void SetUpLogging() {
  auto logger = spdlog::stderr_logger_mt("citymesh-server");
  logger->set_pattern("{\"time\":\"%Y-%m-%dT%H:%M:%S.%eZ\",\"level\":\"%l\",%v}",
                      spdlog::pattern_time_type::utc);
  spdlog::set_default_logger(logger);
  spdlog::flush_on(spdlog::level::info);
}

void Log(spdlog::level::level_enum level, const std::string& message,
         const nlohmann::json& fields = nlohmann::json::object()) {
  std::string text = "\"msg\":" + nlohmann::json(message).dump();
  for (const auto& [key, value] : fields.items()) {
    text += "," + nlohmann::json(key).dump() + ":" + value.dump();
  }
  spdlog::log(level, "{}", text);
}

void LogInternalError(const absl::Status& status) {
  Log(spdlog::level::err, "internal error answered 5xx",
      {{"error", std::string(status.message())},
       {"code", absl::StatusCodeToString(status.code())}});
}

fs::path SelfDirectory() {
  std::error_code ec;
  fs::path self = fs::read_symlink("/proc/self/exe", ec);
  return ec ? fs::current_path() : self.parent_path();
}

struct LocalWorker {
  pid_t pid = -1;
  std::chrono::steady_clock::time_point started;
  int restarts = 0;
};

pid_t SpawnWorker(const fs::path& binary, const std::vector<std::string>& args,
                  const sigset_t& original_mask) {
  pid_t pid = fork();
  if (pid != 0) return pid;
  // Child: die with the server (kill -9 included), so a restarted server never finds a second
  // set of workers polling it.
  prctl(PR_SET_PDEATHSIG, SIGTERM);
  sigprocmask(SIG_SETMASK, &original_mask, nullptr);
  std::vector<char*> argv;
  std::string program = binary.string();
  argv.push_back(program.data());
  std::vector<std::string> copy = args;
  for (auto& a : copy) argv.push_back(a.data());
  argv.push_back(nullptr);
  execv(program.c_str(), argv.data());
  std::fprintf(stderr, "citymesh-server: cannot start %s: %s\n", program.c_str(),
               std::strerror(errno));
  _exit(127);
}

// --dispatch: workers placed by a cluster engine (server/app/dispatch.h).
struct DispatchFlags {
  std::string engine = "none";  // none | slurm
  int max_workers = 4;
  int worker_slots = 1;
  double idle_seconds = 120;
  double poll_seconds = 5;
  std::string server_url;     // "" = the listening URL (0.0.0.0 → this host's name)
  std::string worker_binary;  // "" = citymesh-worker beside this binary
  std::string log_dir;        // "" = DATA/slurm
  std::string slurm_bin_dir;
  std::vector<std::string> sbatch_args, worker_args;
};

std::string ThisHostName() {
  char name[256] = {};
  if (gethostname(name, sizeof(name) - 1) != 0) return "localhost";
  return name;
}

int Serve(const std::string& data_dir, const std::string& listen, int local_workers,
          const std::string& config_path, bool enable_test_stages,
          const DispatchFlags& dispatch = {}) {
  ServerConfig config;
  config.enable_test_stages = enable_test_stages;
  if (!config_path.empty()) {
    if (absl::Status loaded = LoadConfigFile(config_path, config); !loaded.ok()) {
      Log(spdlog::level::err, std::string(loaded.message()));
      return 2;
    }
  }
  size_t colon = listen.rfind(':');
  if (colon == std::string::npos) {
    Log(spdlog::level::err, "--listen must be ADDR:PORT, e.g. 127.0.0.1:8080 or 127.0.0.1:0");
    return 2;
  }
  std::string address = listen.substr(0, colon);
  if (address.size() >= 2 && address.front() == '[' && address.back() == ']') {
    address = address.substr(1, address.size() - 2);
  }
  int port = 0;
  try {
    port = std::stoi(listen.substr(colon + 1));
  } catch (...) {
    port = -1;
  }
  if (port < 0 || port > 65535) {
    Log(spdlog::level::err, "--listen: the port must be 0..65535");
    return 2;
  }

  // Signals are taken by the main thread alone (sigtimedwait below); every other thread,
  // created after this, inherits the blocked mask.
  sigset_t signals, original_mask;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGCHLD);
  pthread_sigmask(SIG_BLOCK, &signals, &original_mask);
  signal(SIGPIPE, SIG_IGN);

  SetInternalErrorHook(&LogInternalError);
  // One server per data directory: a second one would hand out the same tasks twice.
  auto lock = DataDirLock::Acquire(BlobLayout(data_dir));
  if (!lock.ok()) {
    Log(spdlog::level::err, "cannot lock the data directory",
        {{"data", data_dir}, {"error", std::string(lock.status().message())}});
    return 1;
  }
  auto app = App::Open(data_dir, config);
  if (!app.ok()) {
    Log(spdlog::level::err, "cannot open the data directory",
        {{"data", data_dir}, {"error", std::string((app.status().message()))}});
    return 1;
  }

  HttpServerOptions options;
  unsigned cores = std::max(2u, std::thread::hardware_concurrency());
  options.io_threads = config.io_threads > 0 ? config.io_threads : static_cast<int>(cores);
  options.blocking_threads = std::max(4, options.io_threads * 2);
  options.max_header_bytes = static_cast<uint32_t>(config.max_header_bytes);
  options.header_timeout = std::chrono::seconds(config.header_timeout_seconds);
  options.idle_timeout = std::chrono::seconds(config.idle_timeout_seconds);
  options.body_timeout = std::chrono::seconds(config.body_timeout_seconds);
  HttpServer server(**app, options);
  auto bound = server.Listen(address, static_cast<uint16_t>(port));
  if (!bound.ok()) {
    Log(spdlog::level::err, std::string(bound.status().message()));
    return 1;
  }
  server.Start();
  std::string host = address == "0.0.0.0" ? "127.0.0.1" : address == "::" ? "[::1]" : address;
  if (host.find(':') != std::string::npos && host.front() != '[') host = "[" + host + "]";
  std::string url = Cat("http://", host, ":", *bound);
  fs::path server_json = fs::path(data_dir) / "server.json";
  if (absl::Status w = WriteFileAtomically(
          server_json, nlohmann::json{{"url", url}, {"pid", getpid()}}.dump() + "\n");
      !w.ok()) {
    Log(spdlog::level::err, std::string(w.message()));
    return 1;
  }
  Log(spdlog::level::info, "listening",
      {{"url", url},
       {"data", data_dir},
       {"io_threads", options.io_threads},
       {"lease_seconds", config.lease_seconds},
       {"max_attempts", config.max_attempts},
       {"test_stages", enable_test_stages}});

  // Expired leases are re-queued even when no worker asks for work.
  std::atomic<bool> stopping{false};
  std::thread reaper([&] {
    while (!stopping) {
      if (absl::Status reaped = (*app)->scheduler().ReapExpiredLeases(); !reaped.ok()) {
        Log(spdlog::level::warn, "re-queueing expired leases failed",
            {{"error", std::string(reaped.message())}});
      }
      for (int i = 0; i < 5 && !stopping; ++i) {
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
      }
    }
  });

  std::vector<LocalWorker> workers(static_cast<size_t>(std::max(0, local_workers)));
  fs::path worker_binary = SelfDirectory() / "citymesh-worker";
  std::vector<std::string> worker_args;
  if (!workers.empty()) {
    auto token = CreateToken((*app)->store(), "local", TokenKind::kWorker, "local workers");
    if (!token.ok()) {
      Log(spdlog::level::err, "cannot create the local worker token",
          {{"error", std::string(token.status().message())}});
      workers.clear();
    } else {
      worker_args = {"--server", url, "--token", *token};
      if (enable_test_stages) worker_args.push_back("--enable-test-stages");
    }
  }
  auto start_worker = [&](LocalWorker& w) {
    w.pid = SpawnWorker(worker_binary, worker_args, original_mask);
    w.started = std::chrono::steady_clock::now();
    Log(spdlog::level::info, "local worker started",
        {{"pid", w.pid}, {"binary", worker_binary.string()}, {"restarts", w.restarts}});
  };
  for (auto& w : workers) start_worker(w);

  // Workers submitted to Slurm when the queue grows (--dispatch slurm).
  std::unique_ptr<SlurmDispatcher> dispatcher;
  std::thread dispatch_thread;
  if (dispatch.engine == "slurm") {
    SlurmDispatchOptions o;
    o.policy.max_workers = dispatch.max_workers;
    o.policy.worker_slots = dispatch.worker_slots;
    o.policy.idle_seconds = dispatch.idle_seconds;
    o.server_url = dispatch.server_url;
    if (o.server_url.empty()) {
      o.server_url = address == "0.0.0.0" || address == "::"
                         ? Cat("http://", ThisHostName(), ":", *bound)
                         : url;
    }
    o.worker_binary =
        dispatch.worker_binary.empty() ? worker_binary.string() : dispatch.worker_binary;
    if (enable_test_stages) o.worker_args.push_back("--enable-test-stages");
    o.worker_args.insert(o.worker_args.end(), dispatch.worker_args.begin(),
                         dispatch.worker_args.end());
    std::error_code abs_ec;
    fs::path data_abs = fs::absolute(data_dir, abs_ec);
    // Named after the data directory: a restarted server finds the workers it submitted.
    o.job_name =
        Cat("citymesh-worker-", Sha256Hex(data_abs.lexically_normal().string()).substr(0, 8));
    o.log_dir = dispatch.log_dir.empty() ? (data_abs / "slurm").string() : dispatch.log_dir;
    o.sbatch_args = dispatch.sbatch_args;
    o.slurm_bin_dir = dispatch.slurm_bin_dir;
    fs::create_directories(o.log_dir, abs_ec);
    auto logger = [](const std::string& level, const std::string& msg, nlohmann::json fields) {
      Log(level == "error"  ? spdlog::level::err
          : level == "warn" ? spdlog::level::warn
                            : spdlog::level::info,
          msg, fields);
    };
    absl::StatusOr<std::unique_ptr<SlurmDispatcher>> created = absl::UnknownError("");
    auto token = CreateToken((*app)->store(), "slurm", TokenKind::kWorker, "slurm workers");
    if (token.ok()) {
      o.worker_token = *token;
      created = SlurmDispatcher::Create(std::move(o), logger);
    } else {
      created = token.status();
    }
    if (!created.ok()) {
      Log(spdlog::level::err, "cannot start the slurm dispatch",
          {{"error", std::string(created.status().message())}});
      for (auto& w : workers) {
        if (w.pid > 0) kill(w.pid, SIGTERM);
      }
      stopping = true;
      reaper.join();
      server.Stop();
      fs::remove(server_json, abs_ec);
      return 2;
    }
    dispatcher = std::move(*created);
    dispatch_thread = std::thread([&] {
      auto poll = std::chrono::duration<double>(std::max(0.2, dispatch.poll_seconds));
      while (!stopping) {
        auto gauges = (*app)->scheduler().ReadGauges();
        absl::Status polled =
            gauges.ok() ? dispatcher->Poll(gauges->queue_depth, gauges->leases_active)
                        : gauges.status();
        if (!polled.ok()) {
          Log(spdlog::level::warn, "slurm dispatch poll failed",
              {{"error", std::string(polled.message())}});
        }
        auto until = std::chrono::steady_clock::now() + poll;
        while (!stopping && std::chrono::steady_clock::now() < until) {
          std::this_thread::sleep_for(std::chrono::milliseconds(100));
        }
      }
    });
  }

  int exit_code = 0;
  for (;;) {
    timespec timeout{0, 250'000'000};
    int sig = sigtimedwait(&signals, nullptr, &timeout);
    if (sig == SIGTERM || sig == SIGINT) {
      Log(spdlog::level::info, "shutting down",
          {{"signal", sig == SIGTERM ? "SIGTERM" : "SIGINT"}});
      break;
    }
    // Supervise the local workers: restart any that died (with a pause if it keeps dying).
    for (auto& w : workers) {
      if (w.pid > 0) {
        int status = 0;
        pid_t done = waitpid(w.pid, &status, WNOHANG);
        if (done == w.pid) {
          Log(spdlog::level::warn, "local worker exited",
              {{"pid", w.pid},
               {"exit", WIFEXITED(status) ? WEXITSTATUS(status) : -1},
               {"signal", WIFSIGNALED(status) ? WTERMSIG(status) : 0}});
          w.pid = -1;
        }
      }
      if (w.pid < 0) {
        auto since = std::chrono::steady_clock::now() - w.started;
        if (w.restarts == 0 ||
            since > std::chrono::seconds(std::min(30, 1 << std::min(w.restarts, 5)))) {
          ++w.restarts;
          start_worker(w);
        }
      }
    }
  }

  // Graceful: workers first (they may be uploading), then the listener, then the store.
  if (dispatcher) {
    stopping = true;
    dispatch_thread.join();
    if (absl::Status cancelled = dispatcher->CancelAll("server shutting down"); !cancelled.ok()) {
      Log(spdlog::level::warn, "cannot cancel the slurm workers",
          {{"error", std::string(cancelled.message())}});
    }
  }
  for (auto& w : workers) {
    if (w.pid > 0) kill(w.pid, SIGTERM);
  }
  auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  for (auto& w : workers) {
    while (w.pid > 0) {
      int status = 0;
      pid_t done = waitpid(w.pid, &status, WNOHANG);
      if (done == w.pid || done < 0) {
        w.pid = -1;
        break;
      }
      if (std::chrono::steady_clock::now() > deadline) {
        kill(w.pid, SIGKILL);
        waitpid(w.pid, &status, 0);
        w.pid = -1;
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }
  stopping = true;
  reaper.join();
  server.Stop();
  std::error_code ec;
  fs::remove(server_json, ec);
  Log(spdlog::level::info, "stopped");
  return exit_code;
}

int TokenCreate(const std::string& data_dir, const std::string& tenant, bool worker,
                const std::string& label) {
  if (!fs::is_directory(data_dir)) {
    std::cerr << "citymesh-server token create: --data " << data_dir << " is not a directory\n";
    return 2;
  }
  auto store = Store::Open((BlobLayout(data_dir).DatabasePath()).string());
  if (!store.ok()) {
    std::cerr << "citymesh-server token create: " << store.status().message() << "\n";
    return 1;
  }
  auto token = CreateToken(**store, tenant, worker ? TokenKind::kWorker : TokenKind::kUser, label);
  if (!token.ok()) {
    std::cerr << "citymesh-server token create: " << token.status().message() << "\n";
    return 2;
  }
  std::cout << *token << std::endl;
  return 0;
}

// fsck: the report as JSON on stdout; exit 0 when clean (or everything repaired), 1 when
// problems remain, 2 when the check itself could not run.
int Fsck(const std::string& data_dir, bool repair, bool deep) {
  BlobLayout layout(data_dir);
  if (!fs::exists(layout.DatabasePath())) {
    std::cerr << "citymesh-server fsck: no citymesh database in --data " << data_dir << "\n";
    return 2;
  }
  std::optional<DataDirLock> lock;
  if (repair) {
    auto taken = DataDirLock::Acquire(layout);
    if (!taken.ok()) {
      std::cerr << "citymesh-server fsck --repair: " << taken.status().message() << "\n";
      return 2;
    }
    lock.emplace(std::move(*taken));
  }
  auto store = Store::Open(layout.DatabasePath().string());
  if (!store.ok()) {
    std::cerr << "citymesh-server fsck: " << store.status().message() << "\n";
    return 2;
  }
  auto report = server::Fsck(**store, layout, FsckOptions{.repair = repair, .deep = deep});
  if (!report.ok()) {
    std::cerr << "citymesh-server fsck: " << report.status().message() << "\n";
    return 2;
  }
  std::cout << report->ToJson().dump(2) << std::endl;
  return report->clean() ? 0 : 1;
}

int Backup(const std::string& data_dir, const std::string& out) {
  auto summary = server::Backup(BlobLayout(data_dir), out);
  if (!summary.ok()) {
    std::cerr << "citymesh-server backup: " << summary.status().message() << "\n";
    return 1;
  }
  std::cout << summary->ToJson().dump(2) << std::endl;
  return 0;
}

int Restore(const std::string& from, const std::string& data_dir) {
  auto report = server::Restore(from, data_dir);
  if (!report.ok()) {
    std::cerr << "citymesh-server restore: " << report.status().message() << "\n";
    return 1;
  }
  std::cout << report->ToJson().dump(2) << std::endl;
  return report->clean() ? 0 : 1;
}

// Parses the arguments after a maintenance subcommand word with `cli`.
int ParseRest(CLI::App& cli, const std::vector<std::string>& args) {
  std::vector<std::string> rest(args.begin() + 1, args.end());
  std::reverse(rest.begin(), rest.end());
  try {
    cli.parse(rest);
  } catch (const CLI::ParseError& e) {
    int code = cli.exit(e);  // prints the help or the error
    return code == 0 ? -1 : code;
  }
  return 0;
}

}  // namespace
}  // namespace citymesh::server

int main(int argc, char** argv) {
  using namespace citymesh::server;
  std::vector<std::string> args(argv + 1, argv + argc);
  if (!args.empty() && args[0] == "token") {
    CLI::App cli{"citymesh-server token: manage bearer tokens"};
    cli.require_subcommand(1);
    auto* create = cli.add_subcommand("create",
                                      "print a new token on stdout (works while the "
                                      "server runs)");
    std::string data, tenant, label;
    bool worker = false;
    create->add_option("--data", data, "the server's data directory")->required();
    create->add_option("--tenant", tenant, "tenant the token belongs to (created if new)")
        ->required();
    create->add_flag("--worker", worker, "a worker token (reaches only /v1/worker/*)");
    create->add_option("--label", label, "free text stored with the token");
    std::vector<std::string> rest(args.begin() + 1, args.end());
    std::reverse(rest.begin(), rest.end());
    try {
      cli.parse(rest);
    } catch (const CLI::ParseError& e) {
      return cli.exit(e);
    }
    return TokenCreate(data, tenant, worker, label);
  }
  if (!args.empty() && args[0] == "fsck") {
    CLI::App cli{"citymesh-server fsck: compare the database with the files of a data directory"};
    std::string data;
    bool repair = false, deep = false;
    cli.add_option("--data", data, "the server's data directory")->required();
    cli.add_flag("--repair", repair,
                 "fix what can be fixed (the server must be stopped): lost files are marked for "
                 "upload again, jobs with lost artifacts fail, orphan files are removed");
    cli.add_flag("--deep", deep, "also re-hash every complete file and artifact");
    if (int parsed = ParseRest(cli, args); parsed != 0) return parsed < 0 ? 0 : parsed;
    return Fsck(data, repair, deep);
  }
  if (!args.empty() && args[0] == "backup") {
    CLI::App cli{"citymesh-server backup: consistent copy of a data directory (server may run)"};
    std::string data, out;
    cli.add_option("--data", data, "the server's data directory")->required();
    cli.add_option("--out", out, "new directory for the backup")->required();
    if (int parsed = ParseRest(cli, args); parsed != 0) return parsed < 0 ? 0 : parsed;
    return Backup(data, out);
  }
  if (!args.empty() && args[0] == "restore") {
    CLI::App cli{"citymesh-server restore: restore a backup into an empty data directory"};
    std::string from, data;
    cli.add_option("--from", from, "a directory written by citymesh-server backup")->required();
    cli.add_option("--data", data, "the new data directory (empty or absent)")->required();
    if (int parsed = ParseRest(cli, args); parsed != 0) return parsed < 0 ? 0 : parsed;
    return Restore(from, data);
  }
  if (!args.empty() && args[0] == "serve") args.erase(args.begin());
  CLI::App cli{"citymesh-server: the citymesh HTTP job server"};
  std::string data, listen = "127.0.0.1:8080", config;
  int local_workers = 0;
  bool enable_test_stages = false;
  cli.add_option("--data", data, "data directory (SQLite store and files)")->required();
  cli.add_option("--listen", listen, "ADDR:PORT to listen on; port 0 picks a free one")
      ->capture_default_str();
  cli.add_option("--local-workers", local_workers,
                 "spawn N citymesh-worker processes (from this binary's directory)")
      ->check(CLI::Range(0, 256));
  cli.add_option("--config", config,
                 "JSON file: lease_seconds, max_attempts, backoff_cap_seconds, io_threads, limits");
  cli.add_flag("--enable-test-stages", enable_test_stages,
               "allow the testing_sleep stage (scheduler tests only)");
  DispatchFlags dispatch;
  cli.add_option("--dispatch", dispatch.engine,
                 "start workers through a cluster engine when tasks wait: none or slurm "
                 "(sbatch/squeue/scancel on PATH)")
      ->check(CLI::IsMember({"none", "slurm"}))
      ->capture_default_str();
  cli.add_option("--dispatch-max-workers", dispatch.max_workers,
                 "workers pending + running in the cluster at most")
      ->check(CLI::Range(1, 10000))
      ->capture_default_str();
  cli.add_option("--dispatch-worker-slots", dispatch.worker_slots,
                 "--slots of each dispatched worker (and its --cpus-per-task)")
      ->check(CLI::Range(1, 256))
      ->capture_default_str();
  cli.add_option("--dispatch-idle-seconds", dispatch.idle_seconds,
                 "cancel the dispatched workers after this long with nothing queued or leased")
      ->check(CLI::Range(0.0, 1e7))
      ->capture_default_str();
  cli.add_option("--dispatch-poll-seconds", dispatch.poll_seconds,
                 "how often the queue and squeue are compared")
      ->check(CLI::Range(0.2, 3600.0))
      ->capture_default_str();
  cli.add_option("--dispatch-server-url", dispatch.server_url,
                 "URL the dispatched workers reach this server at (default: the listening "
                 "URL; 0.0.0.0 becomes this host's name)");
  cli.add_option("--dispatch-worker-binary", dispatch.worker_binary,
                 "citymesh-worker path on the compute nodes (default: beside this binary)");
  cli.add_option("--dispatch-log-dir", dispatch.log_dir,
                 "sbatch --output directory, reachable from the nodes (default: DATA/slurm)");
  cli.add_option("--slurm-bin-dir", dispatch.slurm_bin_dir,
                 "directory holding sbatch, squeue and scancel (default: PATH)");
  cli.add_option("--sbatch-arg", dispatch.sbatch_args,
                 "extra sbatch flag, repeatable, e.g. --sbatch-arg=--partition=cpu")
      ->allow_extra_args(false);
  cli.add_option("--dispatch-worker-arg", dispatch.worker_args,
                 "extra citymesh-worker flag, repeatable, e.g. "
                 "--dispatch-worker-arg=--memory-limit=8000000000")
      ->allow_extra_args(false);
  std::reverse(args.begin(), args.end());
  try {
    cli.parse(args);
  } catch (const CLI::ParseError& e) {
    return cli.exit(e);
  }
  SetUpLogging();
  std::error_code ec;
  std::filesystem::create_directories(data, ec);
  return Serve(data, listen, local_workers, config, enable_test_stages, dispatch);
}
