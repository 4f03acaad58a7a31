#include "cli/commands.h"

#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <mutex>
#include <thread>

#include "CLI/CLI.hpp"
#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "api/block.h"
#include "api/http_client.h"
#include "api/pipeline.h"
#include "api/problem.h"
#include "api/schemas.h"
#include "api/sha256.h"
#include "cli/compare_command.h"
#include "cli/evaluate_command.h"
#include "cli/process.h"
#include "cli/progress_bar.h"
#include "cli/upload_plan.h"

namespace citymesh::cli {
namespace fs = std::filesystem;

namespace {

absl::string_view AbslView(std::string_view text) { return {text.data(), text.size()}; }

// Set by SIGINT/SIGTERM during `citymesh run`: uploads and watching stop, the embedded server is
// told to stop (by the handler itself, kill() being async-signal-safe), and RunBlock cleans up.
std::atomic<bool> g_interrupted{false};
std::atomic<pid_t> g_embedded_server{0};

extern "C" void OnInterrupt(int) {
  g_interrupted = true;
  if (pid_t pid = g_embedded_server.load(); pid > 0) ::kill(pid, SIGTERM);
}

absl::Status Interrupted() { return absl::CancelledError("interrupted"); }
std::string MessageOf(const absl::Status& status) { return std::string(status.message()); }

void SleepMillis(uint64_t ms) { std::this_thread::sleep_for(std::chrono::milliseconds(ms)); }

bool IsTransient(const absl::StatusOr<api::HttpResponse>& response) {
  return !response.ok() || response->status >= 500;
}

std::string TransientText(const absl::StatusOr<api::HttpResponse>& response) {
  return response.ok() ? absl::StrCat("HTTP ", response->status) : MessageOf(response.status());
}

absl::StatusOr<nlohmann::json> JsonBody(std::string_view what, const api::HttpResponse& response) {
  nlohmann::json json = nlohmann::json::parse(response.body, nullptr, false);
  if (json.is_discarded()) {
    return absl::InternalError(absl::StrCat(AbslView(what), ": the server's answer is not JSON"));
  }
  return json;
}

bool IsTerminalStatus(std::string_view status) {
  return status == "successful" || status == "failed" || status == "dismissed";
}

// One file of the block: HEAD for the stored offset, then the missing chunks; on a dropped
// connection or a 5xx it waits and starts again from HEAD, so nothing is sent twice needlessly.
absl::Status UploadFile(api::HttpClient& client, const std::string& dataset_id,
                        const std::string& name, const fs::path& local, uint64_t size,
                        const SubmitOptions& options, TransferProgress& progress) {
  absl::StatusOr<std::string> sha = api::Sha256File(local);
  if (!sha.ok()) return sha.status();
  const std::string target =
      absl::StrCat("/v1/datasets/", dataset_id, "/files/", api::EncodeUrlPath(name));
  uint64_t counted = 0;  // bytes of this file shown in the progress bar
  auto show_stored = [&](uint64_t stored) {
    progress.AddBytes(static_cast<int64_t>(stored) - static_cast<int64_t>(counted));
    counted = stored;
  };
  int failures = 0;
  auto retry_or_give_up = [&](const std::string& why) -> absl::Status {
    if (g_interrupted) return Interrupted();
    if (++failures >= options.max_attempts) {
      return absl::UnavailableError(
          absl::StrCat(name, ": upload failed after ", failures, " attempts: ", why));
    }
    SleepMillis(BackoffMillis(failures));
    return absl::OkStatus();
  };
  while (true) {
    absl::StatusOr<api::HttpResponse> head = client.Request("HEAD", target);
    if (IsTransient(head)) {
      if (absl::Status s = retry_or_give_up(TransientText(head)); !s.ok()) return s;
      continue;
    }
    if (head->status != 200) return StatusOfAnswer(name, *head);
    if (absl::AsciiStrToLower(head->Header("x-upload-complete")) == "true") {
      show_stored(size);
      return absl::OkStatus();
    }
    uint64_t stored = 0;
    if (std::string offset = head->Header("upload-offset");
        !offset.empty() && !absl::SimpleAtoi(offset, &stored)) {
      return absl::InternalError(absl::StrCat(name, ": bad Upload-Offset \"", offset, "\""));
    }
    if (stored > size) {
      return absl::FailedPreconditionError(absl::StrCat(name, ": the server holds ", stored,
                                                        " bytes but the local file has ", size,
                                                        " (did the file change?)"));
    }
    show_stored(stored);
    bool again = false;
    for (const Chunk& chunk : PlanChunks(size, stored, options.chunk_bytes)) {
      api::HttpHeaders headers = {{"X-Content-SHA256", *sha}};
      if (std::string range = ContentRange(chunk, size); !range.empty()) {
        headers.emplace_back("Content-Range", range);
      }
      absl::StatusOr<api::HttpResponse> put =
          client.PutFile(target, local, chunk.offset, chunk.length, headers);
      if (IsTransient(put) || put->status == 409) {
        // 409: the server's offset is not ours (an earlier chunk was lost): ask again.
        if (absl::Status s = retry_or_give_up(TransientText(put)); !s.ok()) return s;
        again = true;
        break;
      }
      if (put->status >= 300) return StatusOfAnswer(name, *put);
      failures = 0;
      show_stored(chunk.offset + chunk.length);
    }
    if (!again) return absl::OkStatus();
  }
}

}  // namespace

std::string TargetOfHref(std::string_view href) {
  for (std::string_view scheme : {"http://", "https://"}) {
    if (href.substr(0, scheme.size()) == scheme) {
      size_t slash = href.find('/', scheme.size());
      return slash == std::string_view::npos ? "/" : std::string(href.substr(slash));
    }
  }
  return std::string(href);
}

absl::Status StatusOfAnswer(std::string_view what, const api::HttpResponse& response) {
  if (response.status >= 200 && response.status < 300) return absl::OkStatus();
  nlohmann::json body = nlohmann::json::parse(response.body, nullptr, false);
  std::string message;
  std::string field;
  if (body.is_object()) {
    absl::StatusOr<api::Problem> problem = api::ProblemFromJson(body);
    if (problem.ok()) {
      message = !problem->detail.empty() ? problem->detail : problem->title;
      field = problem->field.value_or("");
    }
  }
  if (message.empty()) {
    message = absl::StrCat("HTTP ", response.status, response.body.empty() ? "" : ": ",
                           response.body.substr(0, 300));
  }
  if (!field.empty() && message.find(field) == std::string::npos) {
    absl::StrAppend(&message, " (field ", field, ")");
  }
  std::string text = what.empty() ? message : absl::StrCat(AbslView(what), ": ", message);
  absl::Status status;
  if (response.status == 401 || response.status == 403) {
    status = absl::PermissionDeniedError(text);
  } else if (response.status == 404) {
    status = absl::NotFoundError(text);
  } else if (response.status >= 500) {
    status = absl::UnavailableError(text);
  } else {
    status = absl::InvalidArgumentError(text);
  }
  return field.empty() ? status : api::WithField(status, field);
}

absl::StatusOr<std::vector<std::string>> ParseList(std::string_view text, std::string_view what,
                                                   const std::vector<std::string>& allowed) {
  std::vector<std::string> items;
  for (absl::string_view item : absl::StrSplit(AbslView(text), ',', absl::SkipWhitespace())) {
    std::string name(absl::StripAsciiWhitespace(item));
    if (!allowed.empty() && std::find(allowed.begin(), allowed.end(), name) == allowed.end()) {
      return absl::InvalidArgumentError(absl::StrCat("--", AbslView(what), ": unknown '", name,
                                                     "' (one of ", absl::StrJoin(allowed, ", "),
                                                     ")"));
    }
    if (std::find(items.begin(), items.end(), name) == items.end()) items.push_back(name);
  }
  if (items.empty())
    return absl::InvalidArgumentError(absl::StrCat("--", AbslView(what), ": empty list"));
  return items;
}

absl::StatusOr<std::string> SubmitBlock(const Connection& connection,
                                        const SubmitOptions& options) {
  const fs::path manifest_path = options.block_dir / "block.json";
  std::ifstream in(manifest_path, std::ios::binary);
  if (!in) return absl::InvalidArgumentError(absl::StrCat(manifest_path.string(), ": cannot open"));
  std::string manifest((std::istreambuf_iterator<char>(in)), {});
  absl::StatusOr<nlohmann::json> parsed = api::ParseJsonText(manifest);
  if (!parsed.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat(manifest_path.string(), ": ", MessageOf(parsed.status())));
  }

  api::HttpClient client(connection.server, connection.token);
  absl::StatusOr<api::HttpResponse> created = client.Request("POST", "/v1/datasets", manifest);
  if (!created.ok()) return created.status();
  if (created->status != 201 && created->status != 200)
    return StatusOfAnswer("block.json", *created);
  absl::StatusOr<nlohmann::json> dataset = JsonBody("POST /v1/datasets", *created);
  if (!dataset.ok()) return dataset.status();
  const std::string dataset_id = dataset->value("id", "");
  if (dataset_id.empty()) return absl::InternalError("POST /v1/datasets: answer without id");
  std::fprintf(stderr, "dataset %s created\n", dataset_id.c_str());

  // The files the server expects that are not complete yet, checked locally before any upload.
  struct Pending {
    std::string name;
    fs::path local;
    uint64_t size;
  };
  std::vector<Pending> pending;
  uint64_t total_bytes = 0;
  if (auto files = dataset->find("files"); files != dataset->end() && files->is_array()) {
    for (const nlohmann::json& file : *files) {
      const std::string name = file.value("path", "");
      if (name.empty() || file.value("complete", false)) continue;
      if (absl::Status s = api::CheckRelativePath(name); !s.ok()) {
        return absl::InvalidArgumentError(absl::StrCat(name, ": ", MessageOf(s)));
      }
      fs::path local = options.block_dir / name;
      std::error_code error;
      if (!fs::is_regular_file(local, error)) {
        return api::WithField(absl::InvalidArgumentError(
                                  absl::StrCat(name, ": missing in ", options.block_dir.string())),
                              name);
      }
      const uint64_t size = fs::file_size(local, error);
      if (file.contains("size") && file["size"].is_number_unsigned() &&
          file["size"].get<uint64_t>() != size) {
        return api::WithField(absl::InvalidArgumentError(absl::StrCat(
                                  name, ": the manifest says ", file["size"].get<uint64_t>(),
                                  " bytes, the file has ", size)),
                              name);
      }
      pending.push_back({name, local, size});
      total_bytes += size;
    }
  }

  TransferProgress progress(stderr, IsTerminal(stderr), "upload", total_bytes,
                            static_cast<int>(pending.size()));
  std::atomic<size_t> next{0};
  std::mutex error_mutex;
  absl::Status first_error;
  std::atomic<bool> failed{false};
  std::vector<std::thread> threads;
  const int thread_count =
      std::max(1, std::min<int>(options.parallel, static_cast<int>(pending.size())));
  for (int t = 0; t < thread_count; ++t) {
    threads.emplace_back([&] {
      api::HttpClient worker_client(connection.server, connection.token);
      for (size_t i = next++; i < pending.size() && !failed && !g_interrupted; i = next++) {
        absl::Status s = UploadFile(worker_client, dataset_id, pending[i].name, pending[i].local,
                                    pending[i].size, options, progress);
        if (!s.ok()) {
          std::lock_guard lock(error_mutex);
          if (first_error.ok()) first_error = s;
          failed = true;
          return;
        }
        progress.FileDone();
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  progress.Finish();
  if (!first_error.ok()) return first_error;
  if (g_interrupted) return Interrupted();

  absl::StatusOr<api::HttpResponse> commit =
      client.Request("POST", absl::StrCat("/v1/datasets/", dataset_id, "/commit"));
  if (!commit.ok()) return commit.status();
  if (commit->status != 200) return StatusOfAnswer("commit", *commit);

  nlohmann::json request = {
      {"dataset", dataset_id},
      {"options",
       options.extra_options.is_object() ? options.extra_options : nlohmann::json::object()}};
  if (!options.platforms.empty()) request["options"]["platforms"] = options.platforms;
  if (!options.stages.empty()) request["options"]["stages"] = options.stages;
  absl::StatusOr<api::HttpResponse> job =
      client.Request("POST", "/processes/reconstruct/execution", request.dump());
  if (!job.ok()) return job.status();
  if (job->status != 201 && job->status != 200) return StatusOfAnswer("start job", *job);
  absl::StatusOr<nlohmann::json> status = JsonBody("start job", *job);
  if (!status.ok()) return status.status();
  std::string job_id = status->value("jobID", "");
  if (job_id.empty()) return absl::InternalError("start job: answer without jobID");
  return job_id;
}

absl::StatusOr<nlohmann::json> WatchJob(const Connection& connection, const std::string& job_id) {
  api::HttpClientOptions client_options;
  client_options.sse_idle_timeout = std::chrono::seconds(60);
  api::HttpClient client(connection.server, connection.token, client_options);
  JobBoard board(stderr, IsTerminal(stderr));
  const std::string job_target = absl::StrCat("/jobs/", api::EncodeUrlPath(job_id));
  nlohmann::json last;
  int failures = 0;
  while (true) {
    bool done = false;
    absl::StatusOr<api::HttpResponse> stream =
        client.StreamEvents(job_target + "/events", [&](const api::SseEvent& event) {
          if (event.event == "status") {
            nlohmann::json status = nlohmann::json::parse(event.data, nullptr, false);
            if (!status.is_object()) return true;
            last = status;
            board.Update(status);
            failures = 0;
            if (IsTerminalStatus(status.value("status", ""))) {
              done = true;
              return false;
            }
          } else if (event.event == "log" && !event.data.empty()) {
            board.Log(event.data);
          }
          return true;
        });
    if (done) return last;
    if (g_interrupted) return Interrupted();
    if (stream.ok() && stream->status >= 400 && stream->status < 500 && stream->status != 404 &&
        stream->status != 405 && stream->status != 501) {
      return StatusOfAnswer(absl::StrCat("job ", job_id), *stream);
    }
    // The stream ended or broke (a restarting server, a proxy timeout): ask directly, then
    // reconnect; without an event stream this degrades to polling once a second.
    absl::StatusOr<api::HttpResponse> get = client.Request("GET", job_target);
    if (get.ok() && get->status == 200) {
      nlohmann::json status = nlohmann::json::parse(get->body, nullptr, false);
      if (status.is_object()) {
        last = status;
        board.Update(status);
        if (IsTerminalStatus(status.value("status", ""))) return status;
      }
      failures = 0;
      SleepMillis(1000);
    } else if (get.ok() && get->status < 500) {
      return StatusOfAnswer(absl::StrCat("job ", job_id), *get);
    } else {
      if (++failures > 40) {
        return absl::UnavailableError(
            absl::StrCat("lost the server while watching job ", job_id, ": ", TransientText(get)));
      }
      SleepMillis(BackoffMillis(failures, 250, 5000));
    }
  }
}

absl::Status FetchResults(const Connection& connection, const std::string& job_id,
                          const fs::path& out_dir) {
  api::HttpClient client(connection.server, connection.token);
  absl::StatusOr<api::HttpResponse> answer =
      client.Request("GET", absl::StrCat("/jobs/", api::EncodeUrlPath(job_id), "/results"));
  if (!answer.ok()) return answer.status();
  if (answer->status != 200)
    return StatusOfAnswer(absl::StrCat("results of job ", job_id), *answer);
  absl::StatusOr<nlohmann::json> results = JsonBody("results", *answer);
  if (!results.ok()) return results.status();
  auto artifacts = results->find("artifacts");
  if (artifacts == results->end() || !artifacts->is_array()) {
    return absl::InternalError("results: answer without \"artifacts\"");
  }
  std::error_code error;
  fs::create_directories(out_dir, error);
  if (error) return absl::InternalError(absl::StrCat(out_dir.string(), ": ", error.message()));
  uint64_t total = 0;
  for (const nlohmann::json& artifact : *artifacts) {
    const std::string name = artifact.value("name", "");
    const std::string href = artifact.value("href", "");
    const std::string expected = artifact.value("sha256", "");
    // The name becomes a path under out_dir: it must not climb out of it.
    if (absl::Status s = api::CheckRelativePath(name); !s.ok()) {
      return absl::InvalidArgumentError(absl::StrCat("artifact '", name, "': ", MessageOf(s)));
    }
    const fs::path path = out_dir / name;
    fs::create_directories(path.parent_path(), error);
    absl::Status last;
    for (int attempt = 1; attempt <= 4; ++attempt) {
      absl::StatusOr<api::HttpResponse> got =
          client.GetToFile(href.empty() ? absl::StrCat("/jobs/", api::EncodeUrlPath(job_id),
                                                       "/artifacts/", api::EncodeUrlPath(name))
                                        : TargetOfHref(href),
                           path);
      if (IsTransient(got)) {
        last = absl::UnavailableError(absl::StrCat(name, ": ", TransientText(got)));
        SleepMillis(BackoffMillis(attempt));
        continue;
      }
      if (got->status != 200) return StatusOfAnswer(name, *got);
      if (!expected.empty()) {
        absl::StatusOr<std::string> actual = api::Sha256File(path);
        if (!actual.ok()) return actual.status();
        if (*actual != expected) {
          fs::remove(path, error);
          last = absl::DataLossError(absl::StrCat(name, ": downloaded sha256 ", *actual,
                                                  " differs from the server's ", expected));
          continue;
        }
      }
      last = absl::OkStatus();
      break;
    }
    if (!last.ok()) return last;
    total += fs::file_size(path, error);
    std::fprintf(stderr, "fetched %s\n", path.c_str());
  }
  std::fprintf(stderr, "fetched %zu artifacts (%s) to %s\n", artifacts->size(),
               FormatBytes(total).c_str(), out_dir.c_str());
  return absl::OkStatus();
}

absl::Status PrintStatus(const Connection& connection, const std::string& job_id, bool as_json) {
  api::HttpClient client(connection.server, connection.token);
  const std::string target =
      job_id.empty() ? "/jobs?limit=500" : absl::StrCat("/jobs/", api::EncodeUrlPath(job_id));
  absl::StatusOr<api::HttpResponse> answer = client.Request("GET", target);
  if (!answer.ok()) return answer.status();
  if (answer->status != 200) return StatusOfAnswer(job_id.empty() ? "jobs" : job_id, *answer);
  absl::StatusOr<nlohmann::json> json = JsonBody("status", *answer);
  if (!json.ok()) return json.status();
  if (as_json) {
    std::printf("%s\n", json->dump(2).c_str());
    return absl::OkStatus();
  }
  if (!job_id.empty()) {
    for (const std::string& line : FormatJobLines(*json, 20)) std::printf("%s\n", line.c_str());
    if (std::string message = json->value("message", ""); !message.empty()) {
      std::printf("message: %s\n", message.c_str());
    }
    return absl::OkStatus();
  }
  auto items = json->find("items");
  if (items == json->end() || !items->is_array()) return absl::InternalError("jobs: no items");
  for (const nlohmann::json& job : *items) {
    std::printf("%-24s %-11s %3d%%  %-24s %s\n", job.value("jobID", "").c_str(),
                job.value("status", "").c_str(), static_cast<int>(job.value("progress", 0.0)),
                job.value("created", "").c_str(), job.value("message", "").c_str());
  }
  if (items->empty()) std::printf("no jobs\n");
  return absl::OkStatus();
}

int ExitCodeOfJob(const nlohmann::json& job, std::string* message) {
  const std::string status = job.value("status", "");
  std::string text = absl::StrCat("job ", job.value("jobID", ""), " ", status);
  if (std::string detail = job.value("message", ""); !detail.empty()) {
    absl::StrAppend(&text, ": ", detail);
  }
  if (status != "successful") {
    if (auto stages = job.find("stages"); stages != job.end() && stages->is_array()) {
      for (const nlohmann::json& stage : *stages) {
        const std::string stage_message = stage.value("message", "");
        // The job's message often is the failed stage's already; say it once.
        if (stage.value("status", "") == "failed" &&
            text.find(stage_message) == std::string::npos) {
          absl::StrAppend(&text, "\n  stage ", stage.value("name", ""),
                          " failed: ", stage.value("message", ""));
        }
      }
    }
  }
  if (message != nullptr) *message = text;
  return status == "successful" ? kExitOk : kExitFailed;
}

namespace {

int ReportError(const absl::Status& status) {
  std::fprintf(stderr, "citymesh: error: %s\n", MessageOf(status).c_str());
  if (status.code() == absl::StatusCode::kCancelled) return 130;  // as a shell reports SIGINT
  return status.code() == absl::StatusCode::kInvalidArgument ||
                 status.code() == absl::StatusCode::kFailedPrecondition
             ? kExitUsage
             : kExitFailed;
}

int WatchAndReport(const Connection& connection, const std::string& job_id) {
  absl::StatusOr<nlohmann::json> final_status = WatchJob(connection, job_id);
  if (!final_status.ok()) return ReportError(final_status.status());
  std::string message;
  int code = ExitCodeOfJob(*final_status, &message);
  std::fprintf(stderr, "%s\n", message.c_str());
  return code;
}

}  // namespace

int RunBlock(const RunOptions& options) {
  const fs::path bin_dir = OwnBinaryDir();
  const fs::path server_binary = bin_dir / "citymesh-server";
  std::error_code error;
  if (!fs::exists(server_binary, error)) {
    std::fprintf(stderr, "citymesh: error: %s not found (citymesh run needs it beside citymesh)\n",
                 server_binary.c_str());
    return kExitFailed;
  }
  if (!fs::is_regular_file(options.block_dir / "block.json", error)) {
    std::fprintf(stderr, "citymesh: error: %s: no block.json in this folder\n",
                 options.block_dir.c_str());
    return kExitUsage;
  }
  fs::path data_dir;
  if (options.keep_data) {
    data_dir = *options.keep_data;
    fs::create_directories(data_dir, error);
  } else {
    std::string pattern = (fs::temp_directory_path() / "citymesh-run-XXXXXX").string();
    if (::mkdtemp(pattern.data()) == nullptr) {
      std::fprintf(stderr, "citymesh: error: cannot create a temporary directory\n");
      return kExitFailed;
    }
    data_dir = pattern;
  }
  // Removes the temporary data directory on every way out; a kept one stays.
  struct Cleanup {
    fs::path dir;
    bool keep;
    ~Cleanup() {
      std::error_code ignored;
      if (!keep) fs::remove_all(dir, ignored);
    }
  } cleanup{data_dir, options.keep_data.has_value()};
  const fs::path log_path = data_dir / "citymesh-run.log";

  absl::StatusOr<std::string> token_output =
      RunAndCapture({server_binary.string(), "token", "create", "--data", data_dir.string(),
                     "--tenant", "local"});
  if (!token_output.ok()) return ReportError(token_output.status());
  std::vector<std::string> token_lines =
      absl::StrSplit(*token_output, '\n', absl::SkipWhitespace());
  if (token_lines.empty()) {
    std::fprintf(stderr, "citymesh: error: citymesh-server token create printed no token\n");
    return kExitFailed;
  }
  Connection connection;
  connection.token = std::string(absl::StripAsciiWhitespace(token_lines.back()));

  // A kept data directory may hold the server.json of an earlier server: only a fresh one counts.
  const fs::path server_json = data_dir / "server.json";
  fs::remove(server_json, error);
  std::vector<std::string> server_argv = {server_binary.string(),
                                          "--data",
                                          data_dir.string(),
                                          "--listen",
                                          "127.0.0.1:0",
                                          "--local-workers",
                                          std::to_string(options.workers)};
  if (options.enable_test_stages) server_argv.push_back("--enable-test-stages");
  absl::StatusOr<pid_t> server = StartWithLog(server_argv, log_path);
  if (!server.ok()) return ReportError(server.status());
  struct StopServer {
    pid_t pid;
    ~StopServer() {
      StopProcess(pid, std::chrono::seconds(20));
      g_embedded_server = 0;
    }
  } stop_server{*server};
  g_embedded_server = *server;
  struct sigaction action {};
  action.sa_handler = OnInterrupt;
  sigemptyset(&action.sa_mask);
  ::sigaction(SIGINT, &action, nullptr);
  ::sigaction(SIGTERM, &action, nullptr);

  // server.json appears once the server listens; it names the port it got.
  const auto deadline =
      std::chrono::steady_clock::now() +
      std::chrono::milliseconds(static_cast<int64_t>(options.server_start_timeout_s * 1000));
  while (connection.server.empty()) {
    if (fs::exists(server_json, error)) {
      std::ifstream in(server_json);
      nlohmann::json info = nlohmann::json::parse(in, nullptr, false);
      if (info.is_object() && info.contains("url") && info["url"].is_string()) {
        connection.server = info["url"];
        break;
      }
    }
    if (g_interrupted) return ReportError(Interrupted());
    if (ExitedStatus(*server)) {
      std::fprintf(stderr, "citymesh: error: citymesh-server exited while starting:\n%s",
                   TailOfFile(log_path, 20).c_str());
      return kExitFailed;
    }
    if (std::chrono::steady_clock::now() > deadline) {
      std::fprintf(stderr, "citymesh: error: citymesh-server did not start within %.0f s:\n%s",
                   options.server_start_timeout_s, TailOfFile(log_path, 20).c_str());
      return kExitFailed;
    }
    SleepMillis(50);
  }
  std::fprintf(stderr, "embedded server at %s (data %s, %d local workers)\n",
               connection.server.c_str(), data_dir.c_str(), options.workers);

  SubmitOptions submit;
  submit.block_dir = options.block_dir;
  submit.parallel = options.parallel;
  submit.platforms = options.platforms;
  submit.stages = options.stages;
  submit.extra_options = options.extra_options;
  absl::StatusOr<std::string> job_id = SubmitBlock(connection, submit);
  if (!job_id.ok()) return ReportError(job_id.status());
  std::printf("%s\n", job_id->c_str());
  std::fflush(stdout);
  absl::StatusOr<nlohmann::json> final_status = WatchJob(connection, *job_id);
  if (!final_status.ok()) {
    int code = ReportError(final_status.status());
    std::fprintf(stderr, "server log:\n%s", TailOfFile(log_path, 20).c_str());
    return code;
  }
  std::string message;
  int code = ExitCodeOfJob(*final_status, &message);
  std::fprintf(stderr, "%s\n", message.c_str());
  if (code != kExitOk) return code;
  if (absl::Status s = FetchResults(connection, *job_id, options.out_dir); !s.ok()) {
    return ReportError(s);
  }
  if (options.keep_data) std::fprintf(stderr, "data kept in %s\n", data_dir.c_str());
  // A simulated block's truth/ is not part of the dataset (block.json does not name it), so the
  // job's report has no truth scores; the same evaluation adds them here, where truth is at hand.
  if (fs::is_regular_file(options.block_dir / "truth" / "cameras.json", error) &&
      fs::is_regular_file(options.out_dir / "report.json", error)) {
    std::fprintf(stderr, "simulated block: scoring the result against %s\n",
                 (options.block_dir / "truth").c_str());
    EvaluateCommandOptions evaluate;
    evaluate.result_dir = options.out_dir;
    evaluate.truth_dir = options.block_dir / "truth";
    evaluate.block_dir = options.block_dir;
    if (int code = EvaluateResult(evaluate); code != kExitOk) return code;
  }
  return kExitOk;
}

int CitymeshMain(int argc, char** argv) {
  CLI::App app{"citymesh: submit survey blocks to a citymesh server, watch jobs, fetch results"};
  app.set_version_flag("--version", "citymesh 0.1.0");
  app.require_subcommand(1);
  Connection connection;
  app.add_option("--server", connection.server, "server URL, e.g. http://127.0.0.1:8080")
      ->envname("CITYMESH_SERVER");
  app.add_option("--token", connection.token, "user token (cmu_...)")->envname("CITYMESH_TOKEN");

  const std::vector<std::string> platform_names = {"aerial", "mms", "backpack"};
  std::vector<std::string> stage_names;
  for (const api::StageSpec& stage : api::PipelineStages()) stage_names.emplace_back(stage.name);

  SubmitOptions submit;
  std::string block_dir, platforms, stages, options_json;
  bool watch_after = false;
  CLI::App* submit_cmd = app.add_subcommand("submit", "upload a block folder and start a job");
  submit_cmd->add_option("BLOCK_DIR", block_dir, "folder with block.json and its files")
      ->required();
  submit_cmd->add_flag("--watch", watch_after, "watch the job afterwards");
  submit_cmd->add_option("--parallel", submit.parallel, "parallel uploads")
      ->check(CLI::Range(1, 64));
  uint64_t chunk_mib = 8;
  submit_cmd->add_option("--chunk-mib", chunk_mib, "upload chunk size in MiB")
      ->check(CLI::Range(1, 1024));
  submit_cmd->add_option("--platforms", platforms, "comma list of aerial,mms,backpack");
  submit_cmd->add_option("--stages", stages, "comma list of stages to run (default: all)");
  submit_cmd->add_option(
      "--options", options_json,
      "more job options as a JSON object, e.g. '{\"testing\": {\"seconds\": 3}}'");

  std::string job_id;
  bool as_json = false;
  CLI::App* status_cmd = app.add_subcommand("status", "one job's status, or the list of jobs");
  status_cmd->add_option("JOB", job_id, "job id");
  status_cmd->add_flag("--json", as_json, "print the raw JSON");

  CLI::App* watch_cmd = app.add_subcommand("watch", "follow a job until it ends");
  watch_cmd->add_option("JOB", job_id, "job id")->required();

  std::string out_dir;
  CLI::App* fetch_cmd = app.add_subcommand("fetch", "download every artifact of a job");
  fetch_cmd->add_option("JOB", job_id, "job id")->required();
  fetch_cmd->add_option("--out", out_dir, "output folder")->required();

  RunOptions run;
  std::string keep_data;
  CLI::App* run_cmd = app.add_subcommand(
      "run", "reconstruct a block with an embedded server and local workers, fetch the results");
  run_cmd->add_option("BLOCK_DIR", block_dir, "folder with block.json and its files")->required();
  run_cmd->add_option("--out", out_dir, "output folder")->required();
  run_cmd->add_option("--workers", run.workers, "local worker processes")->check(CLI::Range(1, 64));
  run_cmd->add_option("--platforms", platforms, "comma list of aerial,mms,backpack");
  run_cmd->add_option("--stages", stages, "comma list of stages to run (default: all)");
  run_cmd->add_option("--options", options_json, "more job options as a JSON object");
  run_cmd->add_option("--keep-data", keep_data, "use and keep this server data folder");
  run_cmd->add_option("--parallel", run.parallel, "parallel uploads")->check(CLI::Range(1, 64));
  run_cmd->add_flag("--enable-test-stages", run.enable_test_stages,
                    "start the embedded server with testing stages (tests only)");

  EvaluateCommandOptions evaluate;
  std::string evaluate_result, truth_dir, evaluate_block;
  CLI::App* evaluate_cmd = app.add_subcommand(
      "evaluate", "re-score a finished result folder: report.json, report.html, cmd.ply, cmd.glb");
  evaluate_cmd->add_option("RESULT_DIR", evaluate_result, "result folder (citymesh run/fetch)")
      ->required();
  evaluate_cmd->add_option("--truth", truth_dir, "simulator truth folder (BLOCK/truth)");
  evaluate_cmd->add_option("--block", evaluate_block,
                           "block folder (default: the parent of --truth)");

  CompareOptions compare;
  std::vector<std::string> compare_results;
  std::string compare_out;
  CLI::App* compare_cmd = app.add_subcommand(
      "compare",
      "compare jobs run with different --platforms: mean cloud-to-mesh distance per region");
  compare_cmd->add_option("JOB", compare.jobs, "job ids on the server, in column order");
  compare_cmd->add_option("--results", compare_results,
                          "result folders (citymesh run/fetch) instead of job ids");
  compare_cmd->add_option("--out", compare_out, "write comparison.json and comparison.html here");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    int code = app.exit(e);
    return code == 0 ? kExitOk : kExitUsage;
  }

  std::vector<std::string> platform_list, stage_list;
  if (!platforms.empty()) {
    auto parsed = ParseList(platforms, "platforms", platform_names);
    if (!parsed.ok()) return ReportError(parsed.status());
    platform_list = *parsed;
  }
  if (!stages.empty()) {
    auto parsed = ParseList(stages, "stages", stage_names);
    if (!parsed.ok()) return ReportError(parsed.status());
    stage_list = *parsed;
  }

  nlohmann::json extra_options = nlohmann::json::object();
  if (!options_json.empty()) {
    extra_options = nlohmann::json::parse(options_json, nullptr, false);
    if (!extra_options.is_object()) {
      std::fprintf(stderr, "citymesh: error: --options must be a JSON object\n");
      return kExitUsage;
    }
  }

  if (evaluate_cmd->parsed()) {
    evaluate.result_dir = evaluate_result;
    evaluate.truth_dir = truth_dir;
    evaluate.block_dir = evaluate_block;
    return EvaluateResult(evaluate);
  }
  if (compare_cmd->parsed()) {
    compare.result_dirs.assign(compare_results.begin(), compare_results.end());
    compare.out_dir = compare_out;
    return CompareCommand(connection, compare);
  }
  if (run_cmd->parsed()) {
    run.extra_options = extra_options;
    run.block_dir = block_dir;
    run.out_dir = out_dir;
    run.platforms = platform_list;
    run.stages = stage_list;
    if (!keep_data.empty()) run.keep_data = fs::path(keep_data);
    return RunBlock(run);
  }
  if (connection.server.empty() || connection.token.empty()) {
    std::fprintf(stderr,
                 "citymesh: error: give the server and token with --server/--token or "
                 "CITYMESH_SERVER/CITYMESH_TOKEN\n");
    return kExitUsage;
  }
  if (submit_cmd->parsed()) {
    submit.block_dir = block_dir;
    submit.platforms = platform_list;
    submit.stages = stage_list;
    submit.extra_options = extra_options;
    submit.chunk_bytes = chunk_mib << 20;
    absl::StatusOr<std::string> job = SubmitBlock(connection, submit);
    if (!job.ok()) return ReportError(job.status());
    std::printf("%s\n", job->c_str());
    std::fflush(stdout);
    return watch_after ? WatchAndReport(connection, *job) : kExitOk;
  }
  if (status_cmd->parsed()) {
    absl::Status s = PrintStatus(connection, job_id, as_json);
    return s.ok() ? kExitOk : ReportError(s);
  }
  if (watch_cmd->parsed()) return WatchAndReport(connection, job_id);
  if (fetch_cmd->parsed()) {
    absl::Status s = FetchResults(connection, job_id, out_dir);
    return s.ok() ? kExitOk : ReportError(s);
  }
  return kExitUsage;
}

}  // namespace citymesh::cli
