#include "server/app/router.h"

#include <cerrno>
#include <cmath>
#include <fstream>
#include <set>
#include <vector>

#include "absl/strings/numbers.h"
#include "api/comparison.h"
#include "api/http_client.h"
#include "api/pipeline.h"
#include "api/schemas.h"
#include "server/app/common.h"
#include "server/app/comparisons.h"
#include "server/app/maintenance.h"
#include "server/app/web.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace fs = std::filesystem;

namespace {

std::vector<std::string> SplitPath(const std::string& path) {
  std::vector<std::string> parts;
  size_t start = 1;
  while (start <= path.size()) {
    size_t end = path.find('/', start);
    if (end == std::string::npos) end = path.size();
    parts.push_back(path.substr(start, end - start));
    start = end + 1;
  }
  if (!parts.empty() && parts.back().empty()) parts.pop_back();
  return parts;
}

// The raw (still percent-encoded) rest of `path` after its first `n` segments.
std::string RestAfter(const std::string& path, size_t n) {
  size_t pos = 0;
  for (size_t i = 0; i <= n && pos != std::string::npos; ++i) pos = path.find('/', pos + 1);
  return pos == std::string::npos ? std::string() : path.substr(pos + 1);
}

absl::StatusOr<std::string> DecodedRest(const std::string& path, size_t n, const char* what) {
  std::string raw = RestAfter(path, n);
  auto decoded = PercentDecode(raw);
  if (!decoded) {
    return HttpError(400, "invalid-path", Cat("the ", what, " has a malformed %-escape"), raw);
  }
  if (decoded->empty()) return HttpError(400, "invalid-path", Cat("the ", what, " is empty"), "");
  if (absl::Status safe = CheckSafeRelativePath(*decoded); !safe.ok()) {
    return HttpError(400, "invalid-path", Cat("the ", what, ": ", safe.message()), *decoded);
  }
  return *decoded;
}

absl::Status MethodNotAllowed(const std::string& method, const std::string& path) {
  return HttpError(405, "method-not-allowed", Cat(method, " is not allowed on ", path), "");
}

absl::Status NoRoute(const std::string& path) {
  return HttpError(404, "not-found", Cat("no endpoint ", path), "");
}

absl::StatusOr<nlohmann::json> JsonBody(const Request& request) {
  if (request.body.empty()) {
    return HttpError(400, "malformed-json", "the request body is empty; a JSON object is needed",
                     "");
  }
  return ParseJsonBody(request.body);
}

void AddCors(Response& response) {
  response.Header("Access-Control-Allow-Origin", "*");
  response.Header("Access-Control-Expose-Headers",
                  "ETag, Content-Range, Content-Length, Accept-Ranges, Location, Upload-Offset");
}

// Server-Sent Events for one job: "status" whenever the job changes, "log" for new log lines.
class JobEventStream : public EventStream {
 public:
  JobEventStream(Scheduler& scheduler, std::string tenant, std::string job)
      : scheduler_(scheduler), tenant_(std::move(tenant)), job_(std::move(job)) {}

  std::string Poll(bool& done) override {
    uint64_t version = scheduler_.Version(job_);
    if (!first_ && version == last_version_) return {};
    first_ = false;
    last_version_ = version;
    std::string out;
    auto logs = scheduler_.LogSince(tenant_, job_, last_log_id_);
    if (logs.ok()) {
      for (const auto& line : *logs) {
        std::string text = line.text;
        for (char& c : text) {
          if (c == '\n' || c == '\r') c = ' ';
        }
        out += Cat("id: ", line.id, "\nevent: log\ndata: ", text, "\n\n");
        last_log_id_ = line.id;
      }
    }
    auto status = scheduler_.StatusText(tenant_, job_);
    if (!status.ok()) {
      done = true;
      return out + "event: error\ndata: " + std::string(status.status().message()) + "\n\n";
    }
    out += "event: status\ndata: " + *status + "\n\n";
    nlohmann::json parsed = nlohmann::json::parse(*status, nullptr, false);
    if (parsed.is_object() && Scheduler::IsTerminal(parsed.value("status", ""))) done = true;
    return out;
  }

 private:
  Scheduler& scheduler_;
  std::string tenant_, job_;
  bool first_ = true;
  uint64_t last_version_ = 0;
  int64_t last_log_id_ = 0;
};

nlohmann::json ProcessSummary() {
  return {{"id", "reconstruct"},
          {"title", "Seamless 3D city mesh from aerial, MMS and backpack images"},
          {"version", "1.0.0"},
          {"jobControlOptions", {"async-execute", "dismiss"}},
          {"outputTransmission", {"reference"}},
          {"links",
           {{{"href", "/processes/reconstruct"}, {"rel", "self"}, {"type", "application/json"}},
            {{"href", "/processes/reconstruct/execution"},
             {"rel", "http://www.opengis.net/def/rel/ogc/1.0/execute"},
             {"type", "application/json"}}}}};
}

}  // namespace

// ---- config
// ---------------------------------------------------------------------------------------

absl::Status LoadConfigFile(const std::string& path, ServerConfig& config) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(Cat("--config: cannot read ", path));
  nlohmann::json json = nlohmann::json::parse(in, nullptr, false);
  if (!json.is_object())
    return absl::InvalidArgumentError(Cat("--config ", path, ": not a JSON object"));
  auto number = [&](const nlohmann::json& obj, const std::string& key, auto& out,
                    const std::string& where) -> absl::Status {
    if (!obj[key].is_number_integer() || obj[key].get<int64_t>() <= 0) {
      return absl::InvalidArgumentError(
          Cat("--config ", path, ": ", where, key, " must be a positive integer"));
    }
    out = static_cast<std::decay_t<decltype(out)>>(obj[key].get<int64_t>());
    return absl::OkStatus();
  };
  for (const auto& [key, value] : json.items()) {
    absl::Status s = absl::OkStatus();
    if (key == "lease_seconds")
      s = number(json, key, config.lease_seconds, "");
    else if (key == "max_attempts")
      s = number(json, key, config.max_attempts, "");
    else if (key == "backoff_cap_seconds")
      s = number(json, key, config.backoff_cap_seconds, "");
    else if (key == "io_threads")
      s = number(json, key, config.io_threads, "");
    else if (key == "limits") {
      if (!value.is_object())
        return absl::InvalidArgumentError(Cat("--config ", path, ": limits must be an object"));
      for (const auto& [lkey, lvalue] : value.items()) {
        (void)lvalue;
        if (lkey == "max_body_bytes")
          s = number(value, lkey, config.max_body_bytes, "limits.");
        else if (lkey == "max_file_bytes")
          s = number(value, lkey, config.max_file_bytes, "limits.");
        else if (lkey == "max_archive_bytes")
          s = number(value, lkey, config.max_archive_bytes, "limits.");
        else if (lkey == "max_header_bytes")
          s = number(value, lkey, config.max_header_bytes, "limits.");
        else if (lkey == "header_timeout_seconds")
          s = number(value, lkey, config.header_timeout_seconds, "limits.");
        else if (lkey == "idle_timeout_seconds")
          s = number(value, lkey, config.idle_timeout_seconds, "limits.");
        else if (lkey == "body_timeout_seconds")
          s = number(value, lkey, config.body_timeout_seconds, "limits.");
        else if (lkey == "tenant_max_bytes")
          s = number(value, lkey, config.tenant_max_bytes, "limits.");
        else if (lkey == "tenant_max_active_jobs")
          s = number(value, lkey, config.tenant_max_active_jobs, "limits.");
        else
          return absl::InvalidArgumentError(Cat("--config ", path, ": unknown key limits.", lkey));
        if (!s.ok()) return s;
      }
    } else {
      return absl::InvalidArgumentError(Cat("--config ", path, ": unknown key ", key));
    }
    if (!s.ok()) return s;
  }
  return absl::OkStatus();
}

// ---- metrics
// --------------------------------------------------------------------------------------

void Metrics::Observe(const std::string& method, int status, double seconds) {
  static const std::set<std::string> kMethods = {"GET", "HEAD", "POST", "PUT", "DELETE", "OPTIONS"};
  std::lock_guard lock(mutex_);
  ++requests_[{kMethods.count(method) ? method : "OTHER", status}];
  size_t bucket = 0;
  while (bucket < kBuckets.size() && seconds > kBuckets[bucket]) ++bucket;
  ++bucket_counts_[bucket];
  seconds_sum_ += seconds;
  ++seconds_count_;
}

std::string Metrics::Render(const Scheduler::Gauges& gauges) const {
  std::string out;
  std::lock_guard lock(mutex_);
  out += "# HELP citymesh_http_requests_total HTTP requests answered, by method and status code.\n";
  out += "# TYPE citymesh_http_requests_total counter\n";
  for (const auto& [key, count] : requests_) {
    out += Cat("citymesh_http_requests_total{method=\"", key.first, "\",code=\"", key.second,
               "\"} ", count, "\n");
  }
  out += "# HELP citymesh_http_request_seconds Time from request head to response.\n";
  out += "# TYPE citymesh_http_request_seconds histogram\n";
  int64_t cumulative = 0;
  for (size_t i = 0; i < kBuckets.size(); ++i) {
    cumulative += bucket_counts_[i];
    out += Cat("citymesh_http_request_seconds_bucket{le=\"", kBuckets[i], "\"} ", cumulative, "\n");
  }
  cumulative += bucket_counts_[kBuckets.size()];
  out += Cat("citymesh_http_request_seconds_bucket{le=\"+Inf\"} ", cumulative, "\n");
  char sum[64];
  std::snprintf(sum, sizeof sum, "%.6f", seconds_sum_);
  out += Cat("citymesh_http_request_seconds_sum ", sum, "\n");
  out += Cat("citymesh_http_request_seconds_count ", seconds_count_, "\n");
  out +=
      "# HELP citymesh_queue_depth Tasks waiting for a worker.\n# TYPE citymesh_queue_depth "
      "gauge\n";
  out += Cat("citymesh_queue_depth ", gauges.queue_depth, "\n");
  out +=
      "# HELP citymesh_leases_active Tasks leased to a worker now.\n# TYPE citymesh_leases_active "
      "gauge\n";
  out += Cat("citymesh_leases_active ", gauges.leases_active, "\n");
  // The worker autoscaler's metric (deploy/k8s/hpa.yaml): work not yet done, queued or leased,
  // so busy workers are not scaled away when the queue drains.
  out +=
      "# HELP citymesh_tasks_outstanding Tasks queued or leased (queue depth + active leases)."
      "\n# TYPE citymesh_tasks_outstanding gauge\n";
  out += Cat("citymesh_tasks_outstanding ", gauges.queue_depth + gauges.leases_active, "\n");
  out += "# HELP citymesh_jobs Jobs by status.\n# TYPE citymesh_jobs gauge\n";
  for (const auto& [status, count] : gauges.jobs_by_status) {
    out += Cat("citymesh_jobs{status=\"", status, "\"} ", count, "\n");
  }
  return out;
}

// ---- app
// ------------------------------------------------------------------------------------------

absl::StatusOr<std::unique_ptr<App>> App::Open(const fs::path& data_dir, ServerConfig config,
                                               SchedulerOptions scheduler_options) {
  if (absl::Status checked = api::CheckPipeline(api::PipelineStages()); !checked.ok()) {
    return checked;
  }
  std::unique_ptr<App> app(new App(data_dir, std::move(config)));
  if (absl::Status made = MakeDirs(data_dir); !made.ok()) return made;
  auto store = Store::Open(app->layout_.DatabasePath().string());
  if (!store.ok()) return store.status();
  app->store_ = std::move(*store);
  if (auto normal = NormaliseBlobPaths(*app->store_, app->layout_); !normal.ok()) {
    return normal.status();
  }
  app->auth_ = std::make_unique<Authenticator>(*app->store_);
  app->web_dir_ = FindWebDir(app->config_.web_dir);
  scheduler_options.lease_seconds = app->config_.lease_seconds;
  scheduler_options.max_attempts = app->config_.max_attempts;
  scheduler_options.backoff_cap_seconds = app->config_.backoff_cap_seconds;
  scheduler_options.enable_test_stages = app->config_.enable_test_stages;
  scheduler_options.tenant_max_active_jobs = app->config_.tenant_max_active_jobs;
  app->scheduler_ = std::make_unique<Scheduler>(*app->store_, app->layout_, scheduler_options);
  DatasetLimits limits;
  limits.max_file_bytes = app->config_.max_file_bytes;
  limits.max_archive_bytes = app->config_.max_archive_bytes;
  limits.tenant_max_bytes = app->config_.tenant_max_bytes;
  app->datasets_ = std::make_unique<Datasets>(*app->store_, app->layout_, limits);
  app->comparisons_ = std::make_unique<Comparisons>(*app->store_, *app->scheduler_);
  if (absl::Status reconciled = app->datasets_->Reconcile(); !reconciled.ok()) return reconciled;
  if (absl::Status reaped = app->scheduler_->ReapExpiredLeases(); !reaped.ok()) return reaped;
  if (auto staged = RemoveUnrecordedStaging(*app->store_, app->layout_); !staged.ok()) {
    return staged.status();
  }
  return app;
}

Plan App::PlanFor(const Request& head) {
  Plan plan;
  plan.body_limit = static_cast<uint64_t>(config_.max_body_bytes);
  std::string path = head.target.substr(0, head.target.find('?'));
  const std::string& m = head.method;
  if (m == "GET" || m == "HEAD" || m == "OPTIONS") return plan;
  plan.blocking = true;
  auto parts = SplitPath(path);
  if (m == "PUT" && parts.size() >= 5 && parts[0] == "v1" && parts[1] == "datasets" &&
      parts[3] == "files") {
    plan.stream_body = true;
    plan.body_limit = static_cast<uint64_t>(config_.max_file_bytes);
  } else if (m == "POST" && parts.size() == 4 && parts[0] == "v1" && parts[1] == "datasets" &&
             parts[3] == "archive") {
    plan.stream_body = true;
    plan.body_limit = static_cast<uint64_t>(config_.max_archive_bytes);
  } else if (m == "PUT" && parts.size() >= 6 && parts[0] == "v1" && parts[1] == "worker" &&
             parts[2] == "tasks" && parts[4] == "outputs") {
    plan.stream_body = true;
    plan.body_limit = static_cast<uint64_t>(config_.max_file_bytes);
  }
  return plan;
}

void App::Observe(const Request& request, int status, double seconds) {
  metrics_.Observe(request.method, status, seconds);
}

absl::StatusOr<Principal> App::RequireUser(const Request& request) {
  auto principal = auth_->Authenticate(request.Header("authorization"));
  if (!principal.ok()) return principal.status();
  if (principal->kind != TokenKind::kUser) {
    return HttpError(403, "forbidden", "a worker token reaches only /v1/worker/ endpoints",
                     "Authorization");
  }
  return principal;
}

absl::StatusOr<Principal> App::RequireWorker(const Request& request) {
  auto principal = auth_->Authenticate(request.Header("authorization"));
  if (!principal.ok()) return principal.status();
  if (principal->kind != TokenKind::kWorker) {
    return HttpError(403, "forbidden", "/v1/worker/ endpoints need a worker token (cmw_...)",
                     "Authorization");
  }
  return principal;
}

Response App::Handle(Request& request) {
  try {
    auto response = Route(request);
    if (!response.ok()) return ProblemResponse(response.status());
    return std::move(*response);
  } catch (const std::exception& e) {
    // Anything unexpected (a JSON type error on hostile input) answers 500 without crashing.
    return ProblemResponse(absl::InternalError(e.what()));
  }
}

HttpApplication::Opened App::OpenSink(const Request& head) {
  Opened opened;
  auto fail = [&](const absl::Status& status) {
    opened.response = ProblemResponse(status);
    if (auto extra = status.GetPayload("citymesh.extra")) {
      nlohmann::json members = nlohmann::json::parse(std::string(*extra), nullptr, false);
      if (members.is_object() && members.contains("stored_bytes")) {
        opened.response.Header("Upload-Offset", Cat(members["stored_bytes"].get<int64_t>()));
      }
    }
    return std::move(opened);
  };
  try {
    std::string path = head.target.substr(0, head.target.find('?'));
    auto parts = SplitPath(path);
    if (parts.size() >= 2 && parts[0] == "v1" && parts[1] == "worker") {
      auto principal = RequireWorker(head);
      if (!principal.ok()) return fail(principal.status());
      std::string task = parts[3];
      auto name = DecodedRest(path, 4, "output name");
      if (!name.ok()) return fail(name.status());
      std::string lease = head.Header("x-lease-id");
      auto staged = scheduler_->StagingPath(task, lease, *name);
      if (!staged.ok()) return fail(staged.status());
      std::optional<std::string> sha;
      if (head.HasHeader("x-content-sha256")) {
        sha = head.Header("x-content-sha256");
        std::transform(sha->begin(), sha->end(), sha->begin(), ::tolower);
        if (!IsSha256Hex(*sha)) {
          return fail(HttpError(400, "invalid-sha256", "X-Content-SHA256 must be 64 hex digits",
                                "X-Content-SHA256"));
        }
      }
      // Task outputs: written whole to a staging name under the lease, verified, recorded.
      class OutputSink : public BodySink {
       public:
        OutputSink(Scheduler& scheduler, std::string task, std::string lease, std::string name,
                   fs::path staged, std::optional<std::string> sha)
            : scheduler_(scheduler),
              task_(std::move(task)),
              lease_(std::move(lease)),
              name_(std::move(name)),
              staged_(std::move(staged)),
              sha_(std::move(sha)) {
          tmp_ = staged_;
          tmp_ += ".tmp";
          if (MakeDirs(staged_.parent_path()).ok()) {
            out_.open(tmp_, std::ios::binary | std::ios::trunc);
          }
        }
        ~OutputSink() override { Abort(); }
        absl::Status Write(const char* data, size_t size) override {
          if (!out_) return absl::InternalError(Cat("cannot write ", tmp_.string()));
          hasher_.Update(data, size);
          errno = 0;
          out_.write(data, static_cast<std::streamsize>(size));
          // The stream buffers; a failed flush (disk full) shows here or at close.
          if (!out_) return FileError("writing", tmp_, errno != 0 ? errno : EIO);
          size_ += static_cast<int64_t>(size);
          return absl::OkStatus();
        }
        Response Finish() override {
          errno = 0;
          out_.close();
          if (out_.fail()) {
            int error = errno != 0 ? errno : EIO;
            Abort();
            return ProblemResponse(FileError("writing", tmp_, error));
          }
          std::string sha = hasher_.FinalHex();
          if (sha_ && *sha_ != sha) {
            Abort();
            return ProblemResponse(HttpError(
                422, "sha256-mismatch",
                Cat("output '", name_, "' has sha256 ", sha, " but X-Content-SHA256 says ", *sha_),
                name_));
          }
          if (absl::Status moved = DurableRename(tmp_, staged_); !moved.ok()) {
            return ProblemResponse(moved);
          }
          absl::Status recorded =
              scheduler_.RecordOutput(task_, lease_, name_, sha, size_, staged_);
          if (!recorded.ok()) return ProblemResponse(recorded);
          finished_ = true;
          return JsonResponse(201, {{"name", name_}, {"sha256", sha}, {"size", size_}});
        }
        void Abort() override {
          if (finished_) return;
          if (out_.is_open()) out_.close();
          std::error_code ec;
          fs::remove(tmp_, ec);
        }

       private:
        Scheduler& scheduler_;
        std::string task_, lease_, name_;
        fs::path staged_, tmp_;
        std::optional<std::string> sha_;
        std::ofstream out_;
        Sha256 hasher_;
        int64_t size_ = 0;
        bool finished_ = false;
      };
      opened.sink = std::make_unique<OutputSink>(*scheduler_, task, lease, *name, *staged, sha);
      return opened;
    }
    auto principal = RequireUser(head);
    if (!principal.ok()) return fail(principal.status());
    std::string id = parts.size() > 2 ? parts[2] : "";
    if (parts.size() == 4 && parts[3] == "archive") {
      auto sink = datasets_->OpenArchiveUpload(principal->tenant, id, head);
      if (!sink.ok()) return fail(sink.status());
      opened.sink = std::move(*sink);
      return opened;
    }
    auto file = DecodedRest(path, 3, "file path");
    if (!file.ok()) return fail(file.status());
    auto sink = datasets_->OpenFileUpload(principal->tenant, id, *file, head);
    if (!sink.ok()) return fail(sink.status());
    opened.sink = std::move(*sink);
    return opened;
  } catch (const std::exception& e) {
    return fail(absl::InternalError(e.what()));
  }
}

absl::StatusOr<Response> App::ServeBlob(const Request& request, const BlobRef& blob,
                                        const std::string& content_type, bool cors) {
  std::error_code ec;
  auto size = fs::file_size(blob.path, ec);
  if (ec) return absl::InternalError(Cat("stored file missing: ", blob.path.string()));
  Response response;
  response.content_type = content_type;
  std::string etag = Cat("\"", blob.sha256, "\"");
  response.Header("ETag", etag);
  response.Header("Accept-Ranges", "bytes");
  response.Header("Cache-Control", "private, max-age=0, must-revalidate");
  if (cors) AddCors(response);
  if (request.Header("if-none-match") == etag) {
    response.status = 304;
    response.content_type.clear();
    return response;
  }
  uint64_t offset = 0, length = size;
  const std::string& range = request.Header("range");
  if (!range.empty() &&
      (request.Header("if-range").empty() || request.Header("if-range") == etag)) {
    auto unsatisfiable = [&]() {
      absl::Status status = HttpError(
          416, "range-not-satisfiable",
          Cat("Range '", range, "' does not fit the ", size, " bytes of the file"), "Range");
      return status;
    };
    if (range.rfind("bytes=", 0) != 0 || range.find(',') != std::string::npos) {
      return unsatisfiable();
    }
    std::string spec = range.substr(6);
    size_t dash = spec.find('-');
    if (dash == std::string::npos) return unsatisfiable();
    std::string first = spec.substr(0, dash), last = spec.substr(dash + 1);
    uint64_t a = 0, b = 0;
    if (first.empty()) {
      if (!absl::SimpleAtoi(last, &b) || b == 0) return unsatisfiable();
      b = std::min<uint64_t>(b, size);
      offset = size - b;
      length = b;
    } else {
      if (!absl::SimpleAtoi(first, &a) || a >= size) return unsatisfiable();
      if (last.empty()) {
        b = size - 1;
      } else if (!absl::SimpleAtoi(last, &b) || b < a) {
        return unsatisfiable();
      }
      b = std::min<uint64_t>(b, size - 1);
      offset = a;
      length = b - a + 1;
    }
    response.status = 206;
    response.Header("Content-Range", Cat("bytes ", offset, "-", offset + length - 1, "/", size));
  }
  response.file = FileBody{blob.path, offset, length};
  return response;
}

absl::StatusOr<Response> App::Route(Request& request) {
  std::string path;
  std::map<std::string, std::string> query;
  SplitTarget(request.target, path, query);
  const std::string& m = request.method;
  auto parts = SplitPath(path);
  const size_t n = parts.size();

  if (m == "OPTIONS") {
    Response response;
    response.status = 204;
    response.Header("Access-Control-Allow-Origin", "*");
    response.Header("Access-Control-Allow-Methods", "GET, HEAD, POST, PUT, DELETE, OPTIONS");
    response.Header("Access-Control-Allow-Headers",
                    "Authorization, Content-Type, Content-Range, Range, If-None-Match, "
                    "X-Content-SHA256");
    response.Header("Access-Control-Max-Age", "86400");
    return response;
  }
  if (path == "/health") {
    if (m != "GET" && m != "HEAD") return MethodNotAllowed(m, path);
    Response response = JsonResponse(200, {{"status", "ok"}, {"version", config_.version}});
    AddCors(response);
    return response;
  }
  if (path == "/metrics") {
    if (m != "GET") return MethodNotAllowed(m, path);
    auto gauges = scheduler_->ReadGauges();
    if (!gauges.ok()) return gauges.status();
    std::string text = metrics_.Render(*gauges);
    text += Cat(
        "# HELP citymesh_upload_rehashed_bytes_total Bytes read back from disk to hash a file "
        "at its completion (its hash was not kept across its chunks, e.g. after a restart).\n"
        "# TYPE citymesh_upload_rehashed_bytes_total counter\n"
        "citymesh_upload_rehashed_bytes_total ",
        datasets_->rehashed_bytes(), "\n");
    return TextResponse(200, "text/plain; version=0.0.4", text);
  }
  // The console, the OGC landing page, /conformance and /api need no token (server/app/web.h).
  if (auto web = ServeWeb(request, path, query, web_dir_)) return std::move(*web);

  // ---- worker endpoints ----
  if (n >= 2 && parts[0] == "v1" && parts[1] == "worker") {
    auto principal = RequireWorker(request);
    if (!principal.ok()) return principal.status();
    if (n == 3 && parts[2] == "lease") {
      if (m != "POST") return MethodNotAllowed(m, path);
      nlohmann::json body = nlohmann::json::object();
      if (!request.body.empty()) {
        auto parsed = ParseJsonBody(request.body);
        if (!parsed.ok()) return parsed.status();
        body = std::move(*parsed);
      }
      auto task = scheduler_->Lease(body);
      if (!task.ok()) return task.status();
      if (!*task) {
        Response none;
        none.status = 204;
        return none;
      }
      return JsonResponse(200, {{"task", **task}});
    }
    if (n >= 5 && parts[2] == "tasks") {
      const std::string& task = parts[3];
      const std::string& action = parts[4];
      if (action == "inputs") {
        if (m != "GET" && m != "HEAD") return MethodNotAllowed(m, path);
        auto name = PercentDecode(RestAfter(path, 4));
        if (!name || name->empty()) {
          return HttpError(400, "invalid-path", "malformed input name", "");
        }
        auto blob = scheduler_->Input(task, request.Header("x-lease-id"), *name);
        if (!blob.ok()) return blob.status();
        return ServeBlob(request, *blob, "application/octet-stream", false);
      }
      if (n != 5) return NoRoute(path);
      if (m != "POST") return MethodNotAllowed(m, path);
      auto body = JsonBody(request);
      if (!body.ok()) return body.status();
      absl::StatusOr<nlohmann::json> answer;
      if (action == "heartbeat") {
        answer = scheduler_->Heartbeat(task, *body);
      } else if (action == "placed") {
        answer = scheduler_->Place(task, *body);
      } else if (action == "complete") {
        answer = scheduler_->Complete(task, *body);
      } else if (action == "fail") {
        answer = scheduler_->Fail(task, *body);
      } else {
        return NoRoute(path);
      }
      if (!answer.ok()) return answer.status();
      return JsonResponse(200, *answer);
    }
    return NoRoute(path);
  }

  // ---- user endpoints ----
  bool is_datasets = n >= 2 && parts[0] == "v1" && parts[1] == "datasets";
  bool is_comparisons = n >= 2 && parts[0] == "v1" && parts[1] == "comparisons";
  bool is_processes = n >= 1 && parts[0] == "processes";
  bool is_jobs = n >= 1 && parts[0] == "jobs";
  if (!is_datasets && !is_comparisons && !is_processes && !is_jobs) return NoRoute(path);

  // Portals that cannot set headers (an <a href>, a viewer loading a tileset) may pass the
  // token as ?access_token= on artifact downloads.
  if (!request.HasHeader("authorization") && is_jobs && n >= 4 &&
      (parts[2] == "artifacts" || parts[2] == "results") && query.count("access_token")) {
    request.headers["authorization"] = "Bearer " + query["access_token"];
  }
  auto principal = RequireUser(request);
  if (!principal.ok()) return principal.status();
  const std::string& tenant = principal->tenant;

  if (is_datasets) {
    if (n == 2) {
      if (m == "POST") {
        auto created = datasets_->Create(tenant, request.body);
        if (!created.ok()) return created.status();
        Response response = JsonResponse(201, *created);
        response.Header("Location", "/v1/datasets/" + (*created)["id"].get<std::string>());
        return response;
      }
      if (m == "GET") {
        auto paging = ParsePaging(query);
        if (!paging.ok()) return paging.status();
        int64_t total = 0;
        auto items = datasets_->List(tenant, paging->limit, paging->offset, &total);
        if (!items.ok()) return items.status();
        return JsonResponse(200, PagedList(*items, total, *paging, "/v1/datasets"));
      }
      return MethodNotAllowed(m, path);
    }
    const std::string& id = parts[2];
    if (n == 3) {
      if (m == "GET") {
        auto dataset = datasets_->Get(tenant, id);
        if (!dataset.ok()) return dataset.status();
        return JsonResponse(200, *dataset);
      }
      if (m == "DELETE") {
        if (absl::Status deleted = datasets_->Delete(tenant, id); !deleted.ok()) return deleted;
        Response response;
        response.status = 204;
        return response;
      }
      return MethodNotAllowed(m, path);
    }
    if (n == 4 && parts[3] == "manifest") {
      if (m != "GET" && m != "HEAD") return MethodNotAllowed(m, path);
      auto blob = datasets_->Manifest(tenant, id);
      if (!blob.ok()) return blob.status();
      return ServeBlob(request, *blob, "application/json", true);
    }
    if (n == 4 && parts[3] == "commit") {
      if (m != "POST") return MethodNotAllowed(m, path);
      auto committed = datasets_->Commit(tenant, id);
      if (!committed.ok()) return committed.status();
      return JsonResponse(200, *committed);
    }
    if (n == 4 && parts[3] == "archive") return MethodNotAllowed(m, path);
    if (n >= 5 && parts[3] == "files") {
      if (m != "HEAD" && m != "GET") return MethodNotAllowed(m, path);
      auto file = DecodedRest(path, 3, "file path");
      if (!file.ok()) return file.status();
      auto offset = datasets_->Offset(tenant, id, *file);
      if (!offset.ok()) return offset.status();
      nlohmann::json body = {
          {"path", *file},
          {"stored_bytes", offset->stored_bytes},
          {"complete", offset->complete},
          {"size", offset->size ? nlohmann::json(*offset->size) : nlohmann::json(nullptr)}};
      Response response = JsonResponse(200, body);
      response.Header("Upload-Offset", Cat(offset->stored_bytes));
      response.Header("X-Upload-Complete", offset->complete ? "true" : "false");
      if (offset->size) response.Header("Upload-Length", Cat(*offset->size));
      response.Header("Cache-Control", "no-store");
      return response;
    }
    return NoRoute(path);
  }

  if (is_comparisons) {
    if (n == 2) {
      if (m == "POST") {
        auto created = comparisons_->Create(tenant, request.body);
        if (!created.ok()) return created.status();
        Response response = JsonResponse(201, *created);
        response.Header("Location", "/v1/comparisons/" + (*created)["id"].get<std::string>());
        return response;
      }
      if (m == "GET") {
        auto paging = ParsePaging(query);
        if (!paging.ok()) return paging.status();
        int64_t total = 0;
        auto items = comparisons_->List(tenant, paging->limit, paging->offset, &total);
        if (!items.ok()) return items.status();
        return JsonResponse(200, PagedList(*items, total, *paging, "/v1/comparisons"));
      }
      return MethodNotAllowed(m, path);
    }
    const std::string& id = parts[2];
    if (n == 3) {
      if (m == "GET") {
        auto comparison = comparisons_->Get(tenant, id);
        if (!comparison.ok()) return comparison.status();
        return JsonResponse(200, *comparison);
      }
      if (m == "DELETE") {
        if (absl::Status deleted = comparisons_->Delete(tenant, id); !deleted.ok()) return deleted;
        Response response;
        response.status = 204;
        return response;
      }
      return MethodNotAllowed(m, path);
    }
    if (n == 4 && parts[3] == "report.html") {
      if (m != "GET") return MethodNotAllowed(m, path);
      auto comparison = comparisons_->Get(tenant, id);
      if (!comparison.ok()) return comparison.status();
      return TextResponse(200, "text/html; charset=utf-8", api::ComparisonHtml(*comparison));
    }
    return NoRoute(path);
  }

  if (is_processes) {
    if (n == 1) {
      if (m != "GET") return MethodNotAllowed(m, path);
      return JsonResponse(
          200,
          {{"processes", {ProcessSummary()}},
           {"links", {{{"href", "/processes"}, {"rel", "self"}, {"type", "application/json"}}}}});
    }
    if (parts[1] != "reconstruct") {
      return HttpError(404, "no-such-process", Cat("no process '", parts[1], "'"), "processID");
    }
    if (n == 2) {
      if (m != "GET") return MethodNotAllowed(m, path);
      nlohmann::json process = ProcessSummary();
      process["description"] =
          "Reconstructs a textured, georeferenced 3D mesh from a committed survey block "
          "(DESIGN.md §3 pipeline).";
      nlohmann::json request_schema =
          nlohmann::json::parse(std::string(api::SchemaText("job_request")), nullptr, false);
      process["inputs"] = {
          {"dataset", {{"title", "id of a committed dataset"}, {"schema", {{"type", "string"}}}}},
          {"options",
           {{"title", "job options"},
            {"schema", request_schema.is_object() && request_schema.contains("definitions")
                           ? request_schema["definitions"]["options"]
                           : nlohmann::json::object()}}}};
      process["outputs"] = {{"artifacts",
                             {{"title", "result files (DESIGN.md §4 result layout)"},
                              {"schema", {{"type", "array"}}}}}};
      nlohmann::json stages = nlohmann::json::array();
      for (const auto& spec : api::PipelineStages()) {
        if (spec.testing_only && !config_.enable_test_stages) continue;
        stages.push_back({{"name", std::string(spec.name)},
                          {"cost_weight", spec.cost_weight},
                          {"testing_only", spec.testing_only}});
      }
      process["stages"] = stages;
      return JsonResponse(200, process);
    }
    if (n == 3 && parts[2] == "execution") {
      if (m != "POST") return MethodNotAllowed(m, path);
      auto body = JsonBody(request);
      if (!body.ok()) return body.status();
      auto status = scheduler_->Submit(tenant, *body);
      if (!status.ok()) return status.status();
      Response response = JsonResponse(201, *status);
      response.Header("Location", "/jobs/" + (*status)["jobID"].get<std::string>());
      return response;
    }
    return NoRoute(path);
  }

  // /jobs...
  if (n == 1) {
    if (m != "GET") return MethodNotAllowed(m, path);
    auto paging = ParsePaging(query);
    if (!paging.ok()) return paging.status();
    std::optional<std::string> status;
    if (query.count("status")) status = query["status"];
    int64_t total = 0;
    auto items = scheduler_->List(tenant, status, paging->limit, paging->offset, &total);
    if (!items.ok()) return items.status();
    nlohmann::json list = PagedList(*items, total, *paging, "/jobs",
                                    status ? "&status=" + api::EncodeUrlPath(*status) : "");
    list["jobs"] = list["items"];  // OGC API - Processes names the list "jobs"
    return JsonResponse(200, list);
  }
  const std::string& job = parts[1];
  if (n == 2) {
    if (m == "GET") {
      auto text = scheduler_->StatusText(tenant, job);
      if (!text.ok()) return text.status();
      Response response = TextResponse(200, "application/json", std::move(*text));
      response.Header("Cache-Control", "no-cache");
      return response;
    }
    if (m == "DELETE") {
      auto status = scheduler_->Cancel(tenant, job);
      if (!status.ok()) return status.status();
      return JsonResponse(200, *status);
    }
    return MethodNotAllowed(m, path);
  }
  const std::string& action = parts[2];
  if (n == 3 && action == "results") {
    if (m != "GET") return MethodNotAllowed(m, path);
    auto results = scheduler_->Results(tenant, job);
    if (!results.ok()) return results.status();
    Response response = JsonResponse(200, *results);
    AddCors(response);
    return response;
  }
  if (n == 3 && action == "restart") {
    if (m != "POST") return MethodNotAllowed(m, path);
    std::optional<std::string> from;
    if (query.count("from")) from = query["from"];
    auto status = scheduler_->Restart(tenant, job, from);
    if (!status.ok()) return status.status();
    return JsonResponse(200, *status);
  }
  if (n == 3 && action == "events") {
    if (m != "GET") return MethodNotAllowed(m, path);
    auto exists = scheduler_->StatusText(tenant, job);
    if (!exists.ok()) return exists.status();
    Response response;
    response.status = 200;
    response.content_type = "text/event-stream";
    response.events = std::make_shared<JobEventStream>(*scheduler_, tenant, job);
    AddCors(response);
    return response;
  }
  if (n == 3 && action == "log") {
    if (m != "GET") return MethodNotAllowed(m, path);
    auto lines = scheduler_->LogSince(tenant, job, 0);
    if (!lines.ok()) return lines.status();
    std::string text;
    for (const auto& line : *lines) text += line.text + "\n";
    return TextResponse(200, "text/plain; charset=utf-8", std::move(text));
  }
  // The stable result URL of a portal: /jobs/{id}/results/tileset.json (+ its tiles), model.glb,
  // cmd.glb, report.html, ... (server/app/web.h ResultArtifactCandidates).
  if (n >= 4 && action == "results") {
    if (m != "GET" && m != "HEAD") return MethodNotAllowed(m, path);
    auto rest = DecodedRest(path, 2, "result file");
    if (!rest.ok()) return rest.status();
    for (const std::string& name : ResultArtifactCandidates(*rest)) {
      auto blob = scheduler_->Artifact(tenant, job, name);
      if (blob.ok()) return ServeBlob(request, *blob, ArtifactMediaType(name), true);
      if (HttpStatusOf(blob.status()) != 404) return blob.status();
    }
    Response response = ProblemResponse(
        HttpError(404, "not-found", Cat("job ", job, " has no result file ", *rest), *rest));
    AddCors(response);  // a portal sees the 404, not a CORS failure
    return response;
  }
  if (n >= 4 && action == "artifacts") {
    if (m != "GET" && m != "HEAD") return MethodNotAllowed(m, path);
    auto name = PercentDecode(RestAfter(path, 2));
    if (!name || name->empty())
      return HttpError(400, "invalid-path", "malformed artifact name", "");
    auto blob = scheduler_->Artifact(tenant, job, *name);
    if (!blob.ok()) return blob.status();
    return ServeBlob(request, *blob, ArtifactMediaType(*name), true);
  }
  return NoRoute(path);
}

}  // namespace citymesh::server
