// Plain request/response values between the Beast session (server/http/listener.*, the only code
// that knows Beast) and the application (router + handlers), so handlers can be unit-tested and
// fuzzed in-process without sockets.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "nlohmann/json.hpp"

namespace citymesh::server {

struct Request {
  std::string method;  // upper case: GET, PUT, ...
  std::string target;  // as received: path and query, percent-encoded
  std::map<std::string, std::string> headers;  // keys lower-case
  std::string body;    // buffered bodies only (see Plan::stream_body)
  std::optional<uint64_t> content_length;

  // The header's value, or "" when absent; `name` in lower case.
  const std::string& Header(const std::string& name) const;
  bool HasHeader(const std::string& name) const { return headers.count(name) > 0; }
};

// Bytes of a file sent as the body: [offset, offset + length).
struct FileBody {
  std::filesystem::path path;
  uint64_t offset = 0;
  uint64_t length = 0;
};

// A Server-Sent Events source. The session calls Poll() every poll interval and writes what it
// returns (already in text/event-stream framing); `done` ends the stream.
class EventStream {
 public:
  virtual ~EventStream() = default;
  virtual std::string Poll(bool& done) = 0;
};

struct Response {
  int status = 200;
  std::string content_type;  // empty: no body
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;
  std::optional<FileBody> file;          // body from a file instead of `body`
  std::shared_ptr<EventStream> events;   // a streaming text/event-stream body
  bool close_connection = false;

  Response& Header(std::string name, std::string value) {
    headers.emplace_back(std::move(name), std::move(value));
    return *this;
  }
  const std::string* FindHeader(std::string_view name) const;
};

Response JsonResponse(int status, const nlohmann::json& body);
Response TextResponse(int status, std::string content_type, std::string body);

// Receives a streamed request body (file uploads, archives, task outputs) in the order it
// arrives. Exactly one of Finish() (the whole body arrived) or Abort() (the connection broke)
// is called. Write() may refuse the rest of the body with an error status.
class BodySink {
 public:
  virtual ~BodySink() = default;
  virtual absl::Status Write(const char* data, size_t size) = 0;
  virtual Response Finish() = 0;
  virtual void Abort() = 0;
};

// How the session should treat a request's body, decided from its head alone.
struct Plan {
  bool stream_body = false;     // true: OpenSink, then Write chunks; false: buffer into body
  uint64_t body_limit = 0;      // larger bodies are answered 413
  bool blocking = false;        // may block (fsync, database write): run off the I/O threads
};

// What the session talks to.
class HttpApplication {
 public:
  virtual ~HttpApplication() = default;
  virtual Plan PlanFor(const Request& head) = 0;
  virtual Response Handle(Request& request) = 0;
  // Either a sink for the body, or (sink == nullptr) the response to send without reading it.
  struct Opened {
    std::unique_ptr<BodySink> sink;
    Response response;
  };
  virtual Opened OpenSink(const Request& head) = 0;
  // Called once per finished request, for metrics and the access log.
  virtual void Observe(const Request& request, int status, double seconds) = 0;
};

// Runs one request through `app` as the session would, with the body already in request.body
// (streamed bodies are fed to the sink in `chunk` sized pieces). For tests and fuzzing.
Response ServeInProcess(HttpApplication& app, Request request, size_t chunk = 1 << 16);

// ---- errors -------------------------------------------------------------------------------------
// Handlers fail with an absl::Status built by HttpError; ProblemResponse turns any status into an
// application/problem+json response (RFC 9457) with its HTTP status, stable type and field.
absl::Status HttpError(int http_status, std::string_view type_slug, std::string_view detail,
                       std::optional<std::string> field = std::nullopt);
// Adds (or replaces) the field at fault to an existing status.
absl::Status WithProblemField(absl::Status status, std::string field);
int HttpStatusOf(const absl::Status& status);
std::optional<std::string> ProblemFieldOf(const absl::Status& status);
Response ProblemResponse(const absl::Status& status,
                         const nlohmann::json& extra = nlohmann::json::object());

// Called with every status that ProblemResponse turns into a 5xx answer (whose detail the client
// does not see), so the process can log the cause. Not thread-safe to change while serving.
void SetInternalErrorHook(void (*hook)(const absl::Status& status));

// Percent-decodes `text`; returns nullopt on a malformed escape.
std::optional<std::string> PercentDecode(std::string_view text);
// Splits a target into its path and decoded query parameters.
void SplitTarget(std::string_view target, std::string& path,
                 std::map<std::string, std::string>& query);

}  // namespace citymesh::server
