// Synchronous HTTP/1.1 client for the citymesh API (plain HTTP on Boost.Beast), used by the
// worker, the CLI and the tests. One keep-alive connection per client, reused across requests
// and re-opened once when the server has dropped it while idle. Not thread-safe: use one client
// per thread (clients share nothing, so any number may run in parallel).
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"

namespace citymesh::api {

// Request headers in sending order. Host, Authorization, User-Agent and Content-Length are set
// by the client; a Content-Type given here replaces the default.
using HttpHeaders = std::vector<std::pair<std::string, std::string>>;

struct HttpResponse {
  int status = 0;
  // Lower-cased names; repeated headers are joined with ", ".
  std::map<std::string, std::string> headers;
  std::string body;  // empty for HEAD, and for GetToFile/StreamEvents with a 2xx status

  // Value of header `name` (any case), "" when absent.
  std::string Header(std::string_view name) const;
};

// One Server-Sent Event (text/event-stream): "event:" (default "message"), joined "data:" lines,
// "id:".
struct SseEvent {
  std::string event = "message";
  std::string data;
  std::string id;
};

struct HttpClientOptions {
  // Bound on each network step (resolve+connect, sending, waiting for / reading the response);
  // a stalled peer fails with DeadlineExceeded. Streaming calls apply it per chunk.
  std::chrono::milliseconds connect_timeout{10'000};
  std::chrono::milliseconds io_timeout{60'000};
  // StreamEvents waits this long for the next bytes (servers send comments to keep it alive).
  std::chrono::milliseconds sse_idle_timeout{300'000};
  // Largest in-memory response body (Request, and error bodies of the streaming calls).
  std::uint64_t max_body_bytes = 256ull << 20;
  std::string user_agent = "citymesh/0.1";
};

class HttpClient {
 public:
  static constexpr std::chrono::milliseconds kDefaultTimeout{60'000};

  // base_url "http://host:port" optionally followed by a path prefix that is put before every
  // target; token "" sends no Authorization header. A malformed URL makes every call fail with
  // InvalidArgument.
  HttpClient(std::string base_url, std::string token);
  HttpClient(std::string base_url, std::string token, HttpClientOptions options);
  ~HttpClient();
  HttpClient(HttpClient&&) noexcept;
  HttpClient& operator=(HttpClient&&) noexcept;

  // method "GET", "POST", "PUT", "DELETE", "HEAD", ...; target "/jobs/abc?x=1". A non-empty body
  // is sent as application/json unless headers name a Content-Type. Any HTTP status is a
  // successful call; only transport failures are errors (Unavailable: cannot connect or the
  // connection broke; DeadlineExceeded: timeout; InvalidArgument: bad method/URL).
  absl::StatusOr<HttpResponse> Request(std::string_view method, std::string_view target,
                                       std::string_view body = {}, const HttpHeaders& headers = {},
                                       std::chrono::milliseconds timeout = kDefaultTimeout);

  // PUT of bytes [offset, offset + length) of the file at `path`, streamed from disk in chunks.
  // length UINT64_MAX = to the end of the file. Content-Type application/octet-stream unless
  // given; the caller adds Content-Range / X-Content-SHA256 as the API needs. NotFound /
  // OutOfRange when the file is missing or shorter than the range.
  absl::StatusOr<HttpResponse> PutFile(std::string_view target, const std::filesystem::path& path,
                                       std::uint64_t offset, std::uint64_t length,
                                       const HttpHeaders& headers = {});

  // GET streamed to `path` (missing parent directories are created). Only a 2xx body goes to
  // the file: it is written to "PATH.part" and
  // renamed once complete, so an interrupted download never looks like a finished file; other
  // answers keep the body in HttpResponse::body and leave `path` alone.
  absl::StatusOr<HttpResponse> GetToFile(std::string_view target, const std::filesystem::path& path,
                                         const HttpHeaders& headers = {});

  // GET of a text/event-stream: calls on_event for every complete event until it returns false
  // or the stream ends (then the connection is closed). Comment lines (":...") are skipped. A
  // non-2xx answer is returned with its body without calling on_event.
  absl::StatusOr<HttpResponse> StreamEvents(std::string_view target,
                                            const std::function<bool(const SseEvent&)>& on_event,
                                            const HttpHeaders& headers = {});

  // Connections opened so far (tests use it to observe keep-alive reuse and reconnects).
  int connections_opened() const;
  // Closes the connection; the next call opens a new one.
  void Close();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Percent-encodes a '/'-separated path for a request target (dataset file paths, artifact and
// input names), keeping the slashes and RFC 3986 unreserved characters.
std::string EncodeUrlPath(std::string_view path);

}  // namespace citymesh::api
