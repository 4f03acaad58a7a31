// Fuzz target: the HTTP request path — App::PlanFor/Handle/OpenSink (server/app/router.*) and
// every handler behind it, over a real store: one SQLite file and blob directory in a scratch
// directory, created once per process, with two tenants, a worker, a committed dataset, a job and
// a leased task, so inputs reach the deep handlers (uploads, archives, leases, artifacts) and not
// only the 401 path. Requests go through ServeInProcess, the same Plan / buffered-or-streamed
// body logic as the Beast session (server/http/message.h), without sockets.
//
// Input: up to 8 requests separated by a line "%%". Each request is
//   METHOD TARGET            (e.g. "PUT /v1/datasets/{open}/files/images/a.jpg")
//   name: value              headers, names lower-cased; "x-fuzz-token: user|other|worker|none"
//   ...                      picks the bearer token (default user: tenant acme), any other value
//                            is sent as the token itself
//   <empty line>
//   body
// In the target, headers and body, "{dataset}" (committed dataset), "{open}" (a dataset awaiting
// uploads), "{job}", "{task}", "{lease}" become the ids made at start-up, "{created}" the id of
// the last resource this input created (Location header of a 201).
//
// Findings besides crashes and sanitizer reports: a 5xx other than 503/507 (a handler error or
// an exception turned into 500 — hostile input must get a 4xx), an error response that is not a
// problem+json body with the same status, a file body outside its file.
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "nlohmann/json.hpp"
#include "server/app/auth.h"
#include "server/app/router.h"
#include "server/http/message.h"
#include "tests/fuzz/fuzz_util.h"

namespace {

namespace fs = std::filesystem;
using citymesh::server::App;
using citymesh::server::Request;
using citymesh::server::Response;

std::string last_internal_error;  // the cause of the last 5xx (the client only sees "internal")

void RememberInternalError(const absl::Status& status) { last_internal_error = status.ToString(); }

struct World {
  std::unique_ptr<App> app;
  std::string user, other, worker;
  std::map<std::string, std::string> ids;  // "{dataset}" → id, ...
};

[[noreturn]] void SetupFailed(const std::string& what) {
  std::fprintf(stderr, "http fuzzer set-up failed: %s\n", what.c_str());
  std::abort();
}

Response Call(World& w, const std::string& method, const std::string& target,
              const std::string& token, std::string body,
              std::map<std::string, std::string> headers = {}) {
  Request request;
  request.method = method;
  request.target = target;
  if (!token.empty()) headers["authorization"] = "Bearer " + token;
  request.headers = std::move(headers);
  request.body = std::move(body);
  return citymesh::server::ServeInProcess(*w.app, std::move(request), 4096);
}

nlohmann::json JsonOf(const Response& r) { return nlohmann::json::parse(r.body, nullptr, false); }

// A two-image aerial block (as server/app/test_util.h's Harness::Block).
nlohmann::json SeedBlock(const std::string& name) {
  nlohmann::json pose = {{"center_sigma_m", {0.1, 0.1, 0.1}},
                         {"world_from_cam", {{1, 0, 0}, {0, -1, 0}, {0, 0, -1}}},
                         {"rotation_sigma_deg", 1.0}};
  nlohmann::json a = pose, b = pose;
  a["file"] = "images/a.jpg";
  a["sensor"] = "cam";
  a["center"] = {0, 0, 10};
  a["sha256"] = "ca978112ca1bbdcafac231b39a23dc4da786eff8147c4e72b9807785afee48bb";  // "a"
  b["file"] = "images/b.jpg";
  b["sensor"] = "cam";
  b["center"] = {1, 0, 10};
  return {{"format", "citymesh-block/1"},
          {"name", name},
          {"crs", "LOCAL"},
          {"sensors",
           {{{"id", "cam"}, {"platform", "aerial"}, {"width", 100}, {"height", 100},
             {"fx", 100.0}, {"fy", 100.0}, {"cx", 50.0}, {"cy", 50.0}, {"k1", 0}, {"k2", 0},
             {"k3", 0}, {"p1", 0}, {"p2", 0}}}},
          {"images", {a, b}},
          {"gcps", nlohmann::json::array()}};
}

std::string CreateDataset(World& w, const std::string& name) {
  Response r = Call(w, "POST", "/v1/datasets", w.user, SeedBlock(name).dump(),
                    {{"content-type", "application/json"}});
  if (r.status != 201) SetupFailed("create dataset: " + r.body);
  return JsonOf(r)["id"].get<std::string>();
}

World& TheWorld() {
  static World* world = [] {
    auto* w = new World;
    citymesh::server::SetInternalErrorHook(&RememberInternalError);
    const fs::path data = citymesh::fuzz::ScratchDir() / "data";
    fs::create_directories(data);
    citymesh::server::ServerConfig config;
    config.enable_test_stages = true;
    // Small limits so inputs can reach the 413 paths, and a quota so the data directory stays
    // small however many uploads a long run makes.
    config.max_body_bytes = 1 << 20;
    config.max_file_bytes = 1 << 20;
    config.max_archive_bytes = 4 << 20;
    config.tenant_max_bytes = 64 << 20;
    config.tenant_max_active_jobs = 1000;
    auto app = App::Open(data, config);
    if (!app.ok()) SetupFailed(app.status().ToString());
    w->app = std::move(*app);
    using citymesh::server::TokenKind;
    auto user = citymesh::server::CreateToken(w->app->store(), "acme", TokenKind::kUser);
    auto other = citymesh::server::CreateToken(w->app->store(), "globex", TokenKind::kUser);
    auto worker = citymesh::server::CreateToken(w->app->store(), "acme", TokenKind::kWorker);
    if (!user.ok() || !other.ok() || !worker.ok()) SetupFailed("tokens");
    w->user = *user, w->other = *other, w->worker = *worker;

    const std::string ready = CreateDataset(*w, "ready");
    for (const auto& [file, bytes] : {std::pair{"a.jpg", "a"}, std::pair{"b.jpg", "bb"}}) {
      Response put = Call(*w, "PUT", "/v1/datasets/" + ready + "/files/images/" + file, w->user,
                          bytes);
      if (put.status != 200) SetupFailed("upload: " + put.body);
    }
    if (Response c = Call(*w, "POST", "/v1/datasets/" + ready + "/commit", w->user, "");
        c.status != 200) {
      SetupFailed("commit: " + c.body);
    }
    Response job = Call(*w, "POST", "/processes/reconstruct/execution", w->user,
                        nlohmann::json{{"dataset", ready}, {"options", {{"stages", {"validate"}}}}}
                            .dump(),
                        {{"content-type", "application/json"}});
    if (job.status != 201) SetupFailed("submit: " + job.body);
    Response lease = Call(*w, "POST", "/v1/worker/lease", w->worker, R"({"worker":"fuzz:1"})",
                          {{"content-type", "application/json"}});
    if (lease.status != 200) SetupFailed("lease: " + lease.body);
    const nlohmann::json task = JsonOf(lease)["task"];
    w->ids = {{"{dataset}", ready},
              {"{open}", CreateDataset(*w, "open")},
              {"{job}", JsonOf(job)["jobID"].get<std::string>()},
              {"{task}", task["id"].get<std::string>()},
              {"{lease}", task["lease_id"].get<std::string>()}};
    return w;
  }();
  return *world;
}

void ReplaceAll(std::string& text, const std::string& from, const std::string& to) {
  for (size_t at = text.find(from); at != std::string::npos; at = text.find(from, at + to.size()))
    text.replace(at, from.size(), to);
}

void Substitute(std::string& text, const World& w, const std::string& created) {
  if (text.find('{') == std::string::npos) return;
  for (const auto& [name, id] : w.ids) ReplaceAll(text, name, id);
  ReplaceAll(text, "{created}", created);
}

std::string Lower(std::string text) {
  for (char& c : text) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return text;
}

void CheckResponse(const Request& request, const Response& r) {
  const std::string what = request.method + " " + request.target;
  CITYMESH_FUZZ_CHECK(r.status >= 100 && r.status <= 599, "%s: status %d", what.c_str(), r.status);
  CITYMESH_FUZZ_CHECK(r.status < 500 || r.status == 503 || r.status == 507,
                      "%s: answered %d (%s); cause: %s", what.c_str(), r.status, r.body.c_str(),
                      last_internal_error.c_str());
  if (r.status >= 400) {
    CITYMESH_FUZZ_CHECK(r.content_type == "application/problem+json",
                        "%s: %d with content type '%s'", what.c_str(), r.status,
                        r.content_type.c_str());
    nlohmann::json problem = JsonOf(r);
    CITYMESH_FUZZ_CHECK(problem.is_object() && problem.value("status", 0) == r.status,
                        "%s: %d with body %s", what.c_str(), r.status, r.body.c_str());
  }
  if (r.file) {
    std::error_code ec;
    const uintmax_t size = fs::file_size(r.file->path, ec);
    CITYMESH_FUZZ_CHECK(!ec && r.file->offset + r.file->length <= size,
                        "%s: file body [%llu, +%llu) outside %s", what.c_str(),
                        static_cast<unsigned long long>(r.file->offset),
                        static_cast<unsigned long long>(r.file->length), r.file->path.c_str());
  }
  if (r.events) {
    bool done = false;
    r.events->Poll(done);  // one poll: the stream's first frames (and its end for a done job)
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  World& w = TheWorld();
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  std::string created;
  size_t start = 0;
  for (int n = 0; n < 8 && start <= input.size(); ++n) {
    size_t end = input.find("\n%%\n", start);
    std::string text(input.substr(start, end == std::string_view::npos ? end : end - start));
    start = end == std::string_view::npos ? input.size() + 1 : end + 4;

    Substitute(text, w, created);
    Request request;
    size_t line_end = text.find('\n');
    std::string line = text.substr(0, line_end);
    size_t space = line.find(' ');
    if (space == std::string::npos) continue;
    request.method = line.substr(0, space);
    request.target = line.substr(space + 1);
    if (!line.empty() && request.target.ends_with('\r')) request.target.pop_back();
    std::string token = w.user;
    size_t pos = line_end == std::string::npos ? text.size() : line_end + 1;
    while (pos < text.size()) {
      size_t eol = text.find('\n', pos);
      if (eol == std::string::npos) eol = text.size();
      std::string header = text.substr(pos, eol - pos);
      pos = eol + 1;
      if (header.empty() || header == "\r") break;  // the body follows
      size_t colon = header.find(':');
      if (colon == std::string::npos) continue;
      std::string name = Lower(header.substr(0, colon));
      std::string value = header.substr(colon + 1);
      while (!value.empty() && (value.front() == ' ' || value.front() == '\t')) value.erase(0, 1);
      if (name == "x-fuzz-token") {
        token = value == "user"     ? w.user
                : value == "other"  ? w.other
                : value == "worker" ? w.worker
                : value == "none"   ? std::string()
                                    : value;
        continue;
      }
      request.headers[name] = value;
    }
    if (pos < text.size()) request.body = text.substr(pos);
    if (!token.empty() && !request.headers.count("authorization")) {
      request.headers["authorization"] = "Bearer " + token;
    }
    const Request sent = request;
    last_internal_error.clear();
    Response response = citymesh::server::ServeInProcess(*w.app, std::move(request), 4096);
    CheckResponse(sent, response);
    // CITYMESH_FUZZ_VERBOSE=1: one line per request, to see which handlers a corpus reaches.
    static const bool verbose = std::getenv("CITYMESH_FUZZ_VERBOSE") != nullptr;
    if (verbose) {
      std::fprintf(stderr, "http: %s %s -> %d %.200s\n", sent.method.c_str(),
                   sent.target.c_str(), response.status, response.body.c_str());
    }
    if (response.status == 201) {
      if (const std::string* location = response.FindHeader("Location")) {
        created = location->substr(location->rfind('/') + 1);
      }
    }
  }
  return 0;
}
