// The commands of the `citymesh` CLI client (api/README.md user endpoints). Each returns the
// process exit code: 0 success, 1 the job or transfer failed, 2 bad usage or bad input.
#pragma once

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/http_client.h"
#include "nlohmann/json.hpp"

namespace citymesh::cli {

enum ExitCode : int { kExitOk = 0, kExitFailed = 1, kExitUsage = 2 };

struct Connection {
  std::string server;  // http://host:port
  std::string token;
};

struct SubmitOptions {
  std::filesystem::path block_dir;
  int parallel = 4;
  uint64_t chunk_bytes = 8ull << 20;
  std::vector<std::string> platforms;  // empty: the server's default (all)
  std::vector<std::string> stages;     // empty: every stage
  // More job options (job_request.schema.json "options"), e.g. {"testing": {"seconds": 3}};
  // platforms/stages above take precedence.
  nlohmann::json extra_options = nlohmann::json::object();
  int max_attempts = 8;  // per chunk, on connection errors and 5xx
};

// Uploads the block and starts a job; returns the job id. Progress on stderr.
absl::StatusOr<std::string> SubmitBlock(const Connection& connection, const SubmitOptions& options);

// Streams the job's events (reconnecting when the stream breaks), showing a bar per stage;
// returns the final job status JSON.
absl::StatusOr<nlohmann::json> WatchJob(const Connection& connection, const std::string& job_id);

// Downloads every artifact of a finished job to out_dir/<name>, verifying each sha256.
absl::Status FetchResults(const Connection& connection, const std::string& job_id,
                          const std::filesystem::path& out_dir);

// Prints one job (or the list when job_id is empty) on stdout.
absl::Status PrintStatus(const Connection& connection, const std::string& job_id, bool as_json);

struct RunOptions {
  std::filesystem::path block_dir;
  std::filesystem::path out_dir;
  int workers = 2;
  std::vector<std::string> platforms;
  std::vector<std::string> stages;
  nlohmann::json extra_options = nlohmann::json::object();
  std::optional<std::filesystem::path> keep_data;  // use and keep this data directory
  int parallel = 4;
  bool enable_test_stages = false;  // passed to the embedded server (tests only)
  double server_start_timeout_s = 60;
};

// The one-command job: embedded server with local workers on a temporary data directory.
int RunBlock(const RunOptions& options);

// Exit code and message for a terminal job status: 0 for successful, 1 otherwise.
int ExitCodeOfJob(const nlohmann::json& job_status, std::string* message);

// The error of a non-2xx answer: the problem's detail and field when it is problem+json.
absl::Status StatusOfAnswer(std::string_view what, const api::HttpResponse& response);

// Turns an href from the server into a request target ("/jobs/..."), accepting absolute URLs.
std::string TargetOfHref(std::string_view href);

// Splits "aerial,mms" and checks every name against `allowed` (empty = anything).
absl::StatusOr<std::vector<std::string>> ParseList(std::string_view text, std::string_view what,
                                                   const std::vector<std::string>& allowed);

// Entry point of the binary (argument parsing with CLI11), kept here so tests can drive it.
int CitymeshMain(int argc, char** argv);

}  // namespace citymesh::cli
