#include "api/http_client.h"

#include <sys/socket.h>

#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <limits>
#include <optional>
#include <system_error>

#include "absl/status/status.h"
#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "api/absl_compat.h"

namespace citymesh::api {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace net = boost::asio;
using tcp = net::ip::tcp;

constexpr std::size_t kChunkBytes = 256 * 1024;

bool IsConnectionDrop(const beast::error_code& ec) {
  return ec == http::error::end_of_stream || ec == net::error::eof ||
         ec == net::error::connection_reset || ec == net::error::broken_pipe ||
         ec == net::error::connection_aborted || ec == net::error::not_connected ||
         ec == http::error::partial_message;
}

absl::Status TransportError(std::string_view what, const beast::error_code& ec) {
  std::string message = absl::StrCat(ToAbsl(what), ": ", ec.message());
  if (ec == beast::error::timeout) return absl::DeadlineExceededError(message);
  return absl::UnavailableError(message);
}

template <class Fields>
void CopyHeaders(const Fields& fields, HttpResponse& out) {
  for (const auto& field : fields) {
    std::string name = absl::AsciiStrToLower(
        absl::string_view(field.name_string().data(), field.name_string().size()));
    std::string value(field.value());
    auto [it, inserted] = out.headers.emplace(name, value);
    if (!inserted) absl::StrAppend(&it->second, ", ", value);
  }
}

bool HasHeader(const HttpHeaders& headers, std::string_view name) {
  for (const auto& [key, value] : headers) {
    if (absl::EqualsIgnoreCase(key, ToAbsl(name))) return true;
  }
  return false;
}

// Incremental text/event-stream parser (WHATWG HTML §9.2.6, without reconnection handling).
class SseParser {
 public:
  explicit SseParser(const std::function<bool(const SseEvent&)>& on_event) : on_event_(on_event) {}

  // Returns false when the callback asked to stop.
  bool Feed(std::string_view bytes) {
    for (char c : bytes) {
      if (c == '\n' || c == '\r') {
        // "\r\n" is one line end: skip the '\n' right after a '\r'.
        if (c == '\n' && last_was_cr_) {
          last_was_cr_ = false;
          continue;
        }
        last_was_cr_ = c == '\r';
        if (!Line(line_)) return false;
        line_.clear();
      } else {
        last_was_cr_ = false;
        line_.push_back(c);
      }
    }
    return true;
  }

 private:
  bool Line(std::string_view line) {
    if (line.empty()) return Dispatch();
    if (line.front() == ':') return true;  // comment / keep-alive
    std::size_t colon = line.find(':');
    std::string_view field = line.substr(0, colon);
    std::string_view value;
    if (colon != std::string_view::npos) {
      value = line.substr(colon + 1);
      if (!value.empty() && value.front() == ' ') value.remove_prefix(1);
    }
    if (field == "event") {
      event_.event = std::string(value);
    } else if (field == "data") {
      if (has_data_) event_.data.push_back('\n');
      event_.data.append(value);
      has_data_ = true;
    } else if (field == "id") {
      event_.id = std::string(value);
    }
    return true;
  }

  bool Dispatch() {
    bool keep_going = true;
    if (has_data_) keep_going = on_event_(event_);
    std::string id = event_.id;  // the last event id persists across events
    event_ = SseEvent();
    event_.id = std::move(id);
    has_data_ = false;
    return keep_going;
  }

  const std::function<bool(const SseEvent&)>& on_event_;
  std::string line_;
  bool last_was_cr_ = false;
  SseEvent event_;
  bool has_data_ = false;
};

}  // namespace

std::string HttpResponse::Header(std::string_view name) const {
  auto it = headers.find(absl::AsciiStrToLower(ToAbsl(name)));
  return it == headers.end() ? std::string() : it->second;
}

struct HttpClient::Impl {
  HttpClientOptions options;
  std::string token;
  std::string host, port, prefix, host_header;
  std::string url_error;
  net::io_context ioc;
  std::optional<beast::tcp_stream> stream;
  beast::flat_buffer buffer;
  int opened = 0;

  Impl(std::string base_url, std::string token_in, HttpClientOptions options_in)
      : options(std::move(options_in)), token(std::move(token_in)) {
    ParseUrl(base_url);
  }

  void ParseUrl(std::string_view url) {
    constexpr std::string_view kScheme = "http://";
    if (!url.starts_with(kScheme)) {
      url_error = absl::StrCat("base URL '", ToAbsl(url), "' must start with http://");
      return;
    }
    url.remove_prefix(kScheme.size());
    std::size_t slash = url.find('/');
    std::string_view authority = url.substr(0, slash);
    if (slash != std::string_view::npos) prefix = std::string(url.substr(slash));
    while (!prefix.empty() && prefix.back() == '/') prefix.pop_back();
    std::string_view port_part;
    if (authority.starts_with('[')) {  // [IPv6]:port
      std::size_t close = authority.find(']');
      if (close == std::string_view::npos) {
        url_error = absl::StrCat("base URL: unbalanced '[' in '", ToAbsl(authority), "'");
        return;
      }
      host = std::string(authority.substr(1, close - 1));
      std::string_view rest = authority.substr(close + 1);
      if (rest.starts_with(':')) port_part = rest.substr(1);
    } else {
      std::size_t colon = authority.rfind(':');
      host = std::string(authority.substr(0, colon));
      if (colon != std::string_view::npos) port_part = authority.substr(colon + 1);
    }
    int port_number = 80;
    if (!port_part.empty() && (!absl::SimpleAtoi(ToAbsl(port_part), &port_number) ||
                               port_number <= 0 || port_number > 65535)) {
      url_error = absl::StrCat("base URL: bad port '", ToAbsl(port_part), "'");
      return;
    }
    if (host.empty()) {
      url_error = absl::StrCat("base URL '", ToAbsl(url), "' has no host");
      return;
    }
    port = std::to_string(port_number);
    host_header = std::string(authority);
  }

  // Runs one asynchronous operation to completion on this client's own io_context, with the
  // stream's timer as the deadline; this is how Beast gives timeouts to blocking-style code.
  template <class Start>
  beast::error_code Run(std::chrono::milliseconds timeout, Start&& start) {
    beast::error_code result = net::error::would_block;
    stream->expires_after(timeout);
    start([&result](beast::error_code ec, auto&&...) { result = ec; });
    ioc.restart();
    ioc.run();
    if (stream) stream->expires_never();
    return result;
  }

  // A kept connection the server closed while idle shows as readable with EOF (or with an
  // unsolicited answer such as 408); detecting it before sending avoids resending a request.
  bool IdleConnectionAlive() {
    if (!stream || !stream->socket().is_open()) return false;
    // Bytes left over after the last answer mean the peer and this client are out of step.
    if (buffer.size() > 0) return false;
    char c;
    ssize_t n = ::recv(stream->socket().native_handle(), &c, 1, MSG_PEEK | MSG_DONTWAIT);
    if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) return true;
    return false;
  }

  void Close() {
    if (stream) {
      beast::error_code ignored;
      stream->socket().shutdown(tcp::socket::shutdown_both, ignored);
      stream->close();
      stream.reset();
    }
    buffer.clear();
  }

  absl::Status Connect() {
    Close();
    tcp::resolver resolver(ioc);
    beast::error_code ec;
    auto endpoints = resolver.resolve(host, port, ec);
    if (ec) return absl::UnavailableError(absl::StrCat("resolve ", host, ": ", ec.message()));
    stream.emplace(ioc);
    ec = Run(options.connect_timeout,
             [&](auto handler) { stream->async_connect(endpoints, std::move(handler)); });
    if (ec) {
      Close();
      return TransportError(absl::StrCat("connect to ", host, ":", port), ec);
    }
    stream->socket().set_option(tcp::no_delay(true), ec);
    ++opened;
    return absl::OkStatus();
  }

  template <class Body>
  void SetCommonHeaders(http::request<Body>& req, const HttpHeaders& headers,
                        std::string_view default_type, bool has_body) {
    req.set(http::field::host, host_header);
    req.set(http::field::user_agent, options.user_agent);
    if (!token.empty()) req.set(http::field::authorization, absl::StrCat("Bearer ", token));
    if (has_body && !default_type.empty() && !HasHeader(headers, "content-type")) {
      req.set(http::field::content_type, std::string(default_type));
    }
    for (const auto& [name, value] : headers) req.insert(name, value);
    req.keep_alive(true);
  }

  absl::StatusOr<http::verb> Verb(std::string_view method) {
    http::verb verb = http::string_to_verb(absl::AsciiStrToUpper(ToAbsl(method)));
    if (verb == http::verb::unknown) {
      return absl::InvalidArgumentError(absl::StrCat("unknown HTTP method '", ToAbsl(method), "'"));
    }
    return verb;
  }

  absl::StatusOr<std::string> Target(std::string_view target) {
    if (!url_error.empty()) return absl::InvalidArgumentError(url_error);
    if (!target.starts_with('/')) {
      return absl::InvalidArgumentError(
          absl::StrCat("target '", ToAbsl(target), "' must start with /"));
    }
    return absl::StrCat(prefix, ToAbsl(target));
  }

  // What one attempt reports: either a response, or a transport error and whether any byte of
  // a response had arrived (then the request must not be sent again).
  struct Attempt {
    std::optional<HttpResponse> response;
    beast::error_code ec;
    std::string what;
    bool got_response_bytes = false;
    bool keep_alive = true;
    absl::Status local_error;  // e.g. a file error: never retried
  };

  // Opens (or reuses) the connection and runs `attempt`; when a reused connection turns out to
  // be dead before any answer arrived, reconnects and runs it once more.
  template <class Fn>
  absl::StatusOr<HttpResponse> WithReconnect(Fn&& attempt) {
    for (int round = 0; round < 2; ++round) {
      bool reused = stream.has_value() && IdleConnectionAlive();
      if (!reused) {
        if (absl::Status s = Connect(); !s.ok()) return s;
      }
      Attempt a = attempt();
      if (!a.local_error.ok()) {
        Close();
        return a.local_error;
      }
      if (a.response) {
        if (!a.keep_alive) Close();
        return *std::move(a.response);
      }
      Close();
      if (round == 0 && reused && !a.got_response_bytes && IsConnectionDrop(a.ec)) continue;
      return TransportError(a.what, a.ec);
    }
    return absl::UnavailableError("unreachable");
  }

  // Reads a whole response into memory.
  Attempt ReadStringResponse(bool head, std::chrono::milliseconds timeout) {
    Attempt a;
    http::response_parser<http::string_body> parser;
    parser.body_limit(options.max_body_bytes);
    if (head) parser.skip(true);
    a.ec = Run(timeout, [&](auto handler) {
      http::async_read(*stream, buffer, parser, std::move(handler));
    });
    a.got_response_bytes = parser.got_some();
    if (a.ec) {
      a.what = "reading the response";
      return a;
    }
    http::response<http::string_body> res = parser.release();
    HttpResponse out;
    out.status = static_cast<int>(res.result_int());
    CopyHeaders(res.base(), out);
    out.body = std::move(res.body());
    a.keep_alive = res.keep_alive();
    a.response = std::move(out);
    return a;
  }

  // Reads the header, then hands each body chunk of a 2xx answer to `sink` (which returns false
  // to stop early); other answers are read into the body.
  template <class Sink>
  Attempt ReadStreamingResponse(std::chrono::milliseconds timeout, Sink&& sink) {
    Attempt a;
    http::response_parser<http::buffer_body> parser;
    // Streamed bodies go to disk or a callback, so their size is not bounded here (Beast 1.74
    // takes boost::none as a limit of 0).
    parser.body_limit(std::numeric_limits<std::uint64_t>::max());
    a.ec = Run(options.io_timeout, [&](auto handler) {
      http::async_read_header(*stream, buffer, parser, std::move(handler));
    });
    a.got_response_bytes = parser.got_some();
    if (a.ec) {
      a.what = "reading the response header";
      return a;
    }
    HttpResponse out;
    out.status = static_cast<int>(parser.get().result_int());
    CopyHeaders(parser.get().base(), out);
    bool to_sink = out.status >= 200 && out.status < 300;
    std::vector<char> chunk(kChunkBytes);
    bool stopped = false;
    while (!parser.is_done()) {
      parser.get().body().data = chunk.data();
      parser.get().body().size = chunk.size();
      // read_some, not read: read would wait until the chunk buffer is full, holding back
      // events that have already arrived.
      a.ec = Run(timeout, [&](auto handler) {
        http::async_read_some(*stream, buffer, parser, std::move(handler));
      });
      if (a.ec == http::error::need_buffer) a.ec = {};
      if (a.ec) {
        a.what = "reading the response body";
        return a;
      }
      std::size_t n = chunk.size() - parser.get().body().size;
      if (to_sink) {
        absl::StatusOr<bool> more = sink(std::string_view(chunk.data(), n));
        if (!more.ok()) {
          a.local_error = more.status();
          return a;
        }
        if (!*more) {
          stopped = true;
          break;
        }
      } else {
        if (out.body.size() + n > options.max_body_bytes) {
          a.local_error = absl::ResourceExhaustedError("response body too large");
          return a;
        }
        out.body.append(chunk.data(), n);
      }
    }
    // A body not read to its end leaves the connection unusable for the next request.
    a.keep_alive = !stopped && parser.get().keep_alive();
    a.response = std::move(out);
    return a;
  }
};

HttpClient::HttpClient(std::string base_url, std::string token)
    : HttpClient(std::move(base_url), std::move(token), HttpClientOptions()) {}

HttpClient::HttpClient(std::string base_url, std::string token, HttpClientOptions options)
    : impl_(std::make_unique<Impl>(std::move(base_url), std::move(token), std::move(options))) {}

HttpClient::~HttpClient() = default;
HttpClient::HttpClient(HttpClient&&) noexcept = default;
HttpClient& HttpClient::operator=(HttpClient&&) noexcept = default;

int HttpClient::connections_opened() const { return impl_->opened; }

void HttpClient::Close() { impl_->Close(); }

absl::StatusOr<HttpResponse> HttpClient::Request(std::string_view method, std::string_view target,
                                                 std::string_view body, const HttpHeaders& headers,
                                                 std::chrono::milliseconds timeout) {
  Impl& im = *impl_;
  absl::StatusOr<std::string> full_target = im.Target(target);
  if (!full_target.ok()) return full_target.status();
  absl::StatusOr<http::verb> verb = im.Verb(method);
  if (!verb.ok()) return verb.status();

  http::request<http::string_body> req{*verb, *full_target, 11};
  im.SetCommonHeaders(req, headers, "application/json", !body.empty());
  req.body() = std::string(body);
  bool sends_body = !body.empty() || *verb == http::verb::post || *verb == http::verb::put ||
                    *verb == http::verb::patch;
  if (sends_body) req.prepare_payload();

  return im.WithReconnect([&]() -> Impl::Attempt {
    beast::error_code ec = im.Run(
        timeout, [&](auto handler) { http::async_write(*im.stream, req, std::move(handler)); });
    if (ec) {
      Impl::Attempt a;
      a.ec = ec;
      a.what = "sending the request";
      return a;
    }
    return im.ReadStringResponse(*verb == http::verb::head, timeout);
  });
}

absl::StatusOr<HttpResponse> HttpClient::PutFile(std::string_view target,
                                                 const std::filesystem::path& path,
                                                 std::uint64_t offset, std::uint64_t length,
                                                 const HttpHeaders& headers) {
  Impl& im = *impl_;
  absl::StatusOr<std::string> full_target = im.Target(target);
  if (!full_target.ok()) return full_target.status();

  std::error_code fs_ec;
  std::uint64_t file_size = std::filesystem::file_size(path, fs_ec);
  if (fs_ec) return absl::NotFoundError(absl::StrCat(path.string(), ": ", fs_ec.message()));
  if (offset > file_size) {
    return absl::OutOfRangeError(
        absl::StrCat(path.string(), ": offset ", offset, " beyond the file size ", file_size));
  }
  if (length == UINT64_MAX) length = file_size - offset;
  if (length > file_size - offset) {
    return absl::OutOfRangeError(absl::StrCat(path.string(), ": range ", offset, "+", length,
                                              " beyond the file size ", file_size));
  }

  return im.WithReconnect([&]() -> Impl::Attempt {
    Impl::Attempt a;
    std::FILE* file = std::fopen(path.c_str(), "rb");
    if (file == nullptr) {
      a.local_error = absl::NotFoundError(absl::StrCat(path.string(), ": ", std::strerror(errno)));
      return a;
    }
    struct Closer {
      std::FILE* f;
      ~Closer() { std::fclose(f); }
    } closer{file};
    if (fseeko(file, static_cast<off_t>(offset), SEEK_SET) != 0) {
      a.local_error = absl::InternalError(absl::StrCat(path.string(), ": cannot seek"));
      return a;
    }

    http::request<http::buffer_body> req{http::verb::put, *full_target, 11};
    im.SetCommonHeaders(req, headers, "application/octet-stream", true);
    req.content_length(length);
    req.body().data = nullptr;
    req.body().more = length > 0;
    http::request_serializer<http::buffer_body> serializer{req};

    auto send_failed = [&](beast::error_code ec) {
      // The server may have answered early (e.g. 409 for a chunk beyond the stored offset) and
      // closed; its answer is still readable, and it says more than "broken pipe".
      Impl::Attempt answer = im.ReadStringResponse(false, im.options.io_timeout);
      if (answer.response) {
        answer.keep_alive = false;
        return answer;
      }
      a.ec = ec;
      a.what = "sending the file";
      return a;
    };

    beast::error_code ec = im.Run(im.options.io_timeout, [&](auto handler) {
      http::async_write_header(*im.stream, serializer, std::move(handler));
    });
    if (ec) return send_failed(ec);
    std::vector<char> chunk(kChunkBytes);
    std::uint64_t remaining = length;
    while (remaining > 0) {
      std::size_t want = static_cast<std::size_t>(std::min<std::uint64_t>(remaining, chunk.size()));
      std::size_t got = std::fread(chunk.data(), 1, want, file);
      if (got != want) {
        a.local_error =
            absl::InternalError(absl::StrCat(path.string(), ": read error or file shrank"));
        return a;
      }
      remaining -= got;
      req.body().data = chunk.data();
      req.body().size = got;
      req.body().more = remaining > 0;
      ec = im.Run(im.options.io_timeout, [&](auto handler) {
        http::async_write(*im.stream, serializer, std::move(handler));
      });
      if (ec == http::error::need_buffer) ec = {};
      if (ec) return send_failed(ec);
    }
    if (!serializer.is_done()) {
      req.body().data = nullptr;
      req.body().size = 0;
      req.body().more = false;
      ec = im.Run(im.options.io_timeout, [&](auto handler) {
        http::async_write(*im.stream, serializer, std::move(handler));
      });
      if (ec) return send_failed(ec);
    }
    return im.ReadStringResponse(false, im.options.io_timeout);
  });
}

absl::StatusOr<HttpResponse> HttpClient::GetToFile(std::string_view target,
                                                   const std::filesystem::path& path,
                                                   const HttpHeaders& headers) {
  Impl& im = *impl_;
  absl::StatusOr<std::string> full_target = im.Target(target);
  if (!full_target.ok()) return full_target.status();
  http::request<http::empty_body> req{http::verb::get, *full_target, 11};
  im.SetCommonHeaders(req, headers, "", false);
  std::filesystem::path part = path;
  part += ".part";
  if (path.has_parent_path()) {
    std::error_code fs_ec;
    std::filesystem::create_directories(path.parent_path(), fs_ec);
    if (fs_ec) {
      return absl::InternalError(
          absl::StrCat("create ", path.parent_path().string(), ": ", fs_ec.message()));
    }
  }

  absl::StatusOr<HttpResponse> result = im.WithReconnect([&]() -> Impl::Attempt {
    beast::error_code ec = im.Run(im.options.io_timeout, [&](auto handler) {
      http::async_write(*im.stream, req, std::move(handler));
    });
    if (ec) {
      Impl::Attempt a;
      a.ec = ec;
      a.what = "sending the request";
      return a;
    }
    std::FILE* file = nullptr;
    auto sink = [&](std::string_view bytes) -> absl::StatusOr<bool> {
      if (file == nullptr) {
        file = std::fopen(part.c_str(), "wb");
        if (file == nullptr) {
          return absl::InternalError(absl::StrCat(part.string(), ": ", std::strerror(errno)));
        }
      }
      if (std::fwrite(bytes.data(), 1, bytes.size(), file) != bytes.size()) {
        return absl::InternalError(absl::StrCat(part.string(), ": write failed"));
      }
      return true;
    };
    Impl::Attempt a = im.ReadStreamingResponse(im.options.io_timeout, sink);
    bool ok =
        a.response && a.local_error.ok() && a.response->status >= 200 && a.response->status < 300;
    if (file != nullptr) {
      if (std::fclose(file) != 0 && ok) {
        a.local_error = absl::InternalError(absl::StrCat(part.string(), ": close failed"));
        ok = false;
      }
    }
    if (ok) {
      if (!std::filesystem::exists(part)) {  // empty body: the sink never ran
        std::FILE* empty = std::fopen(part.c_str(), "wb");
        if (empty != nullptr) std::fclose(empty);
      }
      std::error_code fs_ec;
      std::filesystem::rename(part, path, fs_ec);
      if (fs_ec) {
        a.local_error = absl::InternalError(
            absl::StrCat("rename ", part.string(), " to ", path.string(), ": ", fs_ec.message()));
      }
    }
    if (!ok || !a.local_error.ok()) {
      std::error_code ignored;
      std::filesystem::remove(part, ignored);
    }
    return a;
  });
  return result;
}

absl::StatusOr<HttpResponse> HttpClient::StreamEvents(
    std::string_view target, const std::function<bool(const SseEvent&)>& on_event,
    const HttpHeaders& headers) {
  Impl& im = *impl_;
  absl::StatusOr<std::string> full_target = im.Target(target);
  if (!full_target.ok()) return full_target.status();
  http::request<http::empty_body> req{http::verb::get, *full_target, 11};
  im.SetCommonHeaders(req, headers, "", false);
  if (!HasHeader(headers, "accept")) req.set(http::field::accept, "text/event-stream");

  return im.WithReconnect([&]() -> Impl::Attempt {
    beast::error_code ec = im.Run(im.options.io_timeout, [&](auto handler) {
      http::async_write(*im.stream, req, std::move(handler));
    });
    if (ec) {
      Impl::Attempt a;
      a.ec = ec;
      a.what = "sending the request";
      return a;
    }
    SseParser parser(on_event);
    Impl::Attempt a = im.ReadStreamingResponse(
        im.options.sse_idle_timeout,
        [&](std::string_view bytes) -> absl::StatusOr<bool> { return parser.Feed(bytes); });
    if (a.response && a.response->status >= 200 && a.response->status < 300) {
      // An event stream ends with the connection; never reuse it.
      a.keep_alive = false;
    }
    return a;
  });
}

std::string EncodeUrlPath(std::string_view path) {
  static constexpr char kHex[] = "0123456789ABCDEF";
  std::string out;
  out.reserve(path.size());
  for (unsigned char c : path) {
    if (std::isalnum(c) || c == '-' || c == '_' || c == '.' || c == '~' || c == '/') {
      out.push_back(static_cast<char>(c));
    } else {
      out += {'%', kHex[c >> 4], kHex[c & 15]};
    }
  }
  return out;
}

}  // namespace citymesh::api
