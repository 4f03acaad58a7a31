#include "api/http_client.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/socket.h>

#include <atomic>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <chrono>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <random>
#include <thread>

#include "api/sha256.h"

namespace citymesh::api {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using namespace std::chrono_literals;

std::string Str(beast::string_view s) { return std::string(s.data(), s.size()); }

// A small blocking HTTP/1.1 server on 127.0.0.1:0, one thread per connection, with switches
// that make it misbehave the ways real servers and proxies do.
class TestServer {
 public:
  TestServer() : acceptor_(ioc_, tcp::endpoint(net::ip::make_address("127.0.0.1"), 0)) {
    port_ = acceptor_.local_endpoint().port();
    accept_thread_ = std::thread([this] { AcceptLoop(); });
  }

  ~TestServer() {
    stopping_ = true;
    {  // Wake the blocking accept() with a connection of our own.
      net::io_context ioc;
      tcp::socket s(ioc);
      beast::error_code ec;
      s.connect(tcp::endpoint(net::ip::make_address("127.0.0.1"), port_), ec);
    }
    accept_thread_.join();
    {
      std::lock_guard<std::mutex> lock(mu_);
      for (int fd : open_fds_) ::shutdown(fd, SHUT_RDWR);
    }
    for (auto& t : connection_threads_) t.join();
  }

  std::string url() const { return "http://127.0.0.1:" + std::to_string(port_); }

  std::atomic<int> connections{0};
  std::atomic<int> requests{0};
  // Close every connection right after answering (as an idle timeout would, but at once).
  std::atomic<bool> close_after_response{false};
  // Read the next request on an already used connection, then close without answering.
  std::atomic<bool> drop_next_reused_request{false};
  std::string big_body;  // served by GET /big
  std::mutex seen_mu;
  std::vector<std::string> seen_targets;
  std::vector<std::string> seen_content_ranges;

 private:
  void AcceptLoop() {
    while (true) {
      tcp::socket socket(ioc_);
      beast::error_code ec;
      acceptor_.accept(socket, ec);
      if (stopping_ || ec) return;
      ++connections;
      std::lock_guard<std::mutex> lock(mu_);
      open_fds_.push_back(socket.native_handle());
      connection_threads_.emplace_back(
          [this, s = std::move(socket)]() mutable { Serve(std::move(s)); });
    }
  }

  void Serve(tcp::socket socket) {
    beast::flat_buffer buffer;
    int served = 0;
    while (!stopping_) {
      http::request_parser<http::string_body> parser;
      parser.body_limit(64u << 20);
      beast::error_code ec;
      http::read_header(socket, buffer, parser, ec);
      if (ec) break;
      std::string target = Str(parser.get().target());
      if (target == "/reject") {
        // Answers before reading the body, then drains it (lingering close) so the client can
        // read the answer.
        Write(socket, Simple(409, R"({"type":"urn:citymesh:problem:conflict"})", true));
        socket.shutdown(tcp::socket::shutdown_send, ec);
        char sink[65536];
        while (!ec) socket.read_some(net::buffer(sink), ec);
        break;
      }
      http::read(socket, buffer, parser, ec);
      if (ec) break;
      ++requests;
      if (served > 0 && drop_next_reused_request.exchange(false)) break;
      ++served;
      http::request<http::string_body> req = parser.release();
      {
        std::lock_guard<std::mutex> lock(seen_mu);
        seen_targets.push_back(target);
        seen_content_ranges.push_back(Str(req[http::field::content_range]));
      }
      if (!Handle(socket, req)) break;
      if (close_after_response) break;
    }
    beast::error_code ignored;
    socket.shutdown(tcp::socket::shutdown_both, ignored);
    socket.close(ignored);
  }

  static http::response<http::string_body> Simple(int status, std::string body, bool close) {
    http::response<http::string_body> res{static_cast<http::status>(status), 11};
    res.set(http::field::content_type, "application/json");
    res.body() = std::move(body);
    res.keep_alive(!close);
    res.prepare_payload();
    return res;
  }

  static void Write(tcp::socket& socket, http::response<http::string_body> res) {
    beast::error_code ec;
    http::write(socket, res, ec);
  }

  static void WriteRaw(tcp::socket& socket, std::string_view bytes) {
    beast::error_code ec;
    net::write(socket, net::buffer(bytes.data(), bytes.size()), ec);
  }

  static std::string Chunk(std::string_view data) {
    char size[32];
    std::snprintf(size, sizeof size, "%zx\r\n", data.size());
    return std::string(size) + std::string(data) + "\r\n";
  }

  // Returns false to close the connection.
  bool Handle(tcp::socket& socket, const http::request<http::string_body>& req) {
    std::string target = Str(req.target());
    if (target == "/slow") {
      std::this_thread::sleep_for(1500ms);
      Write(socket, Simple(200, "{}", false));
    } else if (target == "/big") {
      http::response<http::string_body> res{http::status::ok, 11};
      res.set(http::field::content_type, "application/octet-stream");
      res.body() = big_body;
      res.keep_alive(true);
      res.prepare_payload();
      Write(socket, std::move(res));
    } else if (target == "/missing") {
      Write(socket, Simple(404, R"({"type":"urn:citymesh:problem:not-found"})", false));
    } else if (target == "/head") {
      http::response<http::string_body> res{http::status::ok, 11};
      res.set("Upload-Offset", "1234");
      res.content_length(1234);  // what a GET would send; HEAD sends no body
      res.keep_alive(true);
      http::response_serializer<http::string_body> sr{res};
      beast::error_code ec;
      http::write_header(socket, sr, ec);
    } else if (target == "/events") {
      // Chunked, CRLF and LF line ends, chunk boundaries inside lines and between CR and LF.
      WriteRaw(socket,
               "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\n"
               "Transfer-Encoding: chunked\r\n\r\n");
      const char* parts[] = {": keep-alive comment\r\nevent: sta",
                             "tus\r\ndata: {\"a\":1}\r",
                             "\n\r\n",
                             "data: line1\ndata: line2\nid: 7\n\n",
                             "event: log\ndata: x\n\n",
                             "data: never finished"};
      for (const char* p : parts) {
        WriteRaw(socket, Chunk(p));
        std::this_thread::sleep_for(5ms);
      }
      WriteRaw(socket, "0\r\n\r\n");
    } else if (target == "/events-forever") {
      WriteRaw(socket,
               "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nConnection: close\r\n\r\n");
      for (int i = 0; i < 2000 && !stopping_; ++i) {
        beast::error_code ec;
        std::string event = "event: tick\ndata: " + std::to_string(i) + "\n\n";
        net::write(socket, net::buffer(event), ec);
        if (ec) break;
        std::this_thread::sleep_for(5ms);
      }
      return false;
    } else {
      // Echo: what arrived, so tests can check method, headers and body.
      nlohmann::json echo = {{"method", Str(req.method_string())},
                             {"target", target},
                             {"authorization", Str(req[http::field::authorization])},
                             {"content_type", Str(req[http::field::content_type])},
                             {"size", req.body().size()},
                             {"sha256", Sha256Hex(req.body())},
                             {"body", req.body().size() < 1000 ? req.body() : ""}};
      http::response<http::string_body> res = Simple(200, echo.dump(), false);
      res.set("X-Upload-Offset", "5");
      res.insert("X-Twice", "a");
      res.insert("X-Twice", "b");
      res.prepare_payload();
      Write(socket, std::move(res));
    }
    return true;
  }

  net::io_context ioc_;
  tcp::acceptor acceptor_;
  unsigned short port_ = 0;
  std::atomic<bool> stopping_{false};
  std::thread accept_thread_;
  std::mutex mu_;
  std::vector<int> open_fds_;
  std::vector<std::thread> connection_threads_;
};

std::filesystem::path TempPath(const std::string& name) {
  return std::filesystem::temp_directory_path() /
         ("citymesh_http_test_" + std::to_string(::getpid()) + "_" + name);
}

std::string RandomBytes(std::size_t n) {
  std::mt19937 rng(42);
  std::string s(n, '\0');
  for (char& c : s) c = static_cast<char>(rng());
  return s;
}

void WriteFile(const std::filesystem::path& p, const std::string& data) {
  std::ofstream out(p, std::ios::binary);
  out.write(data.data(), static_cast<std::streamsize>(data.size()));
}

std::string ReadFile(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

TEST(HttpClientTest, RequestSendsTokenBodyAndLowerCasesHeaders) {
  TestServer server;
  HttpClient client(server.url(), "cmu_secret");
  absl::StatusOr<HttpResponse> r = client.Request("POST", "/v1/datasets?x=1", R"({"a":1})");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 200);
  nlohmann::json echo = nlohmann::json::parse(r->body);
  EXPECT_EQ(echo["method"], "POST");
  EXPECT_EQ(echo["target"], "/v1/datasets?x=1");
  EXPECT_EQ(echo["authorization"], "Bearer cmu_secret");
  EXPECT_EQ(echo["content_type"], "application/json");
  EXPECT_EQ(echo["body"], R"({"a":1})");
  EXPECT_EQ(r->headers.at("x-upload-offset"), "5");
  EXPECT_EQ(r->Header("X-Upload-Offset"), "5");
  EXPECT_EQ(r->headers.at("x-twice"), "a, b");
  EXPECT_EQ(r->headers.at("content-type"), "application/json");
  EXPECT_EQ(r->Header("nope"), "");

  r = client.Request("PUT", "/x", "plain", {{"Content-Type", "text/plain"}});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(nlohmann::json::parse(r->body)["content_type"], "text/plain");

  r = client.Request("GET", "/missing");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 404);  // an HTTP error is an answer, not a transport failure
}

TEST(HttpClientTest, NoTokenNoAuthorizationAndPrefix) {
  TestServer server;
  HttpClient client(server.url() + "/api/", "");
  absl::StatusOr<HttpResponse> r = client.Request("GET", "/echo");
  ASSERT_TRUE(r.ok()) << r.status();
  nlohmann::json echo = nlohmann::json::parse(r->body);
  EXPECT_EQ(echo["authorization"], "");
  EXPECT_EQ(echo["target"], "/api/echo");
}

TEST(HttpClientTest, KeepAliveReusesOneConnection) {
  TestServer server;
  HttpClient client(server.url(), "t");
  for (int i = 0; i < 20; ++i) {
    absl::StatusOr<HttpResponse> r = client.Request("GET", "/echo");
    ASSERT_TRUE(r.ok()) << r.status();
    ASSERT_EQ(r->status, 200);
  }
  EXPECT_EQ(client.connections_opened(), 1);
  EXPECT_EQ(server.connections, 1);
}

TEST(HttpClientTest, ReconnectsWhenServerClosedIdleConnection) {
  TestServer server;
  server.close_after_response = true;
  HttpClient client(server.url(), "t");
  for (int i = 0; i < 3; ++i) {
    absl::StatusOr<HttpResponse> r = client.Request("GET", "/echo");
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->status, 200);
  }
  EXPECT_EQ(client.connections_opened(), 3);
}

TEST(HttpClientTest, ResendsOnceWhenReusedConnectionDropsTheRequest) {
  TestServer server;
  HttpClient client(server.url(), "t");
  ASSERT_TRUE(client.Request("GET", "/echo").ok());
  server.drop_next_reused_request = true;
  absl::StatusOr<HttpResponse> r = client.Request("POST", "/again", "{}");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(client.connections_opened(), 2);
  EXPECT_EQ(server.requests, 3);  // first, the dropped one, the resent one
}

TEST(HttpClientTest, HeadHasHeadersButNoBody) {
  TestServer server;
  HttpClient client(server.url(), "t");
  absl::StatusOr<HttpResponse> r = client.Request("HEAD", "/head");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(r->Header("upload-offset"), "1234");
  EXPECT_EQ(r->body, "");
  // The connection is still in step: the next request works on it.
  r = client.Request("GET", "/echo");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(client.connections_opened(), 1);
}

TEST(HttpClientTest, TransportErrors) {
  unsigned short dead_port;
  {
    TestServer server;
    dead_port = static_cast<unsigned short>(std::stoi(server.url().substr(17)));
  }
  HttpClient refused("http://127.0.0.1:" + std::to_string(dead_port), "t");
  EXPECT_EQ(refused.Request("GET", "/").status().code(), absl::StatusCode::kUnavailable);

  HttpClient bad_url("https://example.org", "t");
  EXPECT_EQ(bad_url.Request("GET", "/").status().code(), absl::StatusCode::kInvalidArgument);
  HttpClient bad_port("http://127.0.0.1:99999", "t");
  EXPECT_EQ(bad_port.Request("GET", "/").status().code(), absl::StatusCode::kInvalidArgument);

  TestServer server;
  HttpClient client(server.url(), "t");
  EXPECT_EQ(client.Request("GET", "no-slash").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client.Request("FROB", "/").status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(HttpClientTest, TimeoutIsDeadlineExceeded) {
  TestServer server;
  HttpClientOptions options;
  options.io_timeout = 200ms;
  HttpClient client(server.url(), "t", options);
  auto start = std::chrono::steady_clock::now();
  absl::StatusOr<HttpResponse> r = client.Request("GET", "/slow", {}, {}, 200ms);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kDeadlineExceeded) << r.status();
  EXPECT_LT(std::chrono::steady_clock::now() - start, 1200ms);
  // The client recovers on a new connection.
  r = client.Request("GET", "/echo");
  ASSERT_TRUE(r.ok()) << r.status();
}

TEST(HttpClientTest, PutFileSendsExactlyTheRange) {
  TestServer server;
  std::string data = RandomBytes(3 * 1024 * 1024 + 123);
  std::filesystem::path path = TempPath("put");
  WriteFile(path, data);
  HttpClient client(server.url(), "t");

  absl::StatusOr<HttpResponse> r =
      client.PutFile("/v1/datasets/d/files/images/a.jpg", path, 1000, 1'500'000,
                     {{"Content-Range", "bytes 1000-1500999/" + std::to_string(data.size())}});
  ASSERT_TRUE(r.ok()) << r.status();
  nlohmann::json echo = nlohmann::json::parse(r->body);
  EXPECT_EQ(echo["method"], "PUT");
  EXPECT_EQ(echo["size"], 1'500'000);
  EXPECT_EQ(echo["sha256"], Sha256Hex(data.substr(1000, 1'500'000)));
  EXPECT_EQ(echo["content_type"], "application/octet-stream");
  {
    std::lock_guard<std::mutex> lock(server.seen_mu);
    EXPECT_EQ(server.seen_content_ranges.back(), "bytes 1000-1500999/3145851");
  }

  r = client.PutFile("/rest", path, 2'000'000, UINT64_MAX);  // to the end
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(nlohmann::json::parse(r->body)["sha256"], Sha256Hex(data.substr(2'000'000)));

  r = client.PutFile("/empty", path, data.size(), 0);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(nlohmann::json::parse(r->body)["size"], 0);
  EXPECT_EQ(client.connections_opened(), 1);

  EXPECT_EQ(client.PutFile("/x", path, data.size() + 1, 1).status().code(),
            absl::StatusCode::kOutOfRange);
  EXPECT_EQ(client.PutFile("/x", path, 10, data.size()).status().code(),
            absl::StatusCode::kOutOfRange);
  EXPECT_EQ(client.PutFile("/x", TempPath("nope"), 0, 1).status().code(),
            absl::StatusCode::kNotFound);
  std::filesystem::remove(path);
}

TEST(HttpClientTest, PutFileReturnsAnEarlyAnswer) {
  TestServer server;
  std::string data = RandomBytes(8 * 1024 * 1024);
  std::filesystem::path path = TempPath("reject");
  WriteFile(path, data);
  HttpClient client(server.url(), "t");
  absl::StatusOr<HttpResponse> r = client.PutFile("/reject", path, 0, UINT64_MAX);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 409);
  // And the client carries on with a fresh connection.
  r = client.Request("GET", "/echo");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 200);
  std::filesystem::remove(path);
}

TEST(HttpClientTest, PutFileResendsAfterDroppedConnection) {
  TestServer server;
  std::string data = RandomBytes(300'000);
  std::filesystem::path path = TempPath("resend");
  WriteFile(path, data);
  HttpClient client(server.url(), "t");
  ASSERT_TRUE(client.Request("GET", "/echo").ok());
  server.drop_next_reused_request = true;
  absl::StatusOr<HttpResponse> r = client.PutFile("/up", path, 0, UINT64_MAX);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(nlohmann::json::parse(r->body)["sha256"], Sha256Hex(data));
  EXPECT_EQ(client.connections_opened(), 2);
  std::filesystem::remove(path);
}

TEST(HttpClientTest, GetToFileStreamsToDisk) {
  TestServer server;
  server.big_body = RandomBytes(5 * 1024 * 1024 + 7);
  std::filesystem::path dir = TempPath("getdir");
  std::filesystem::path path = dir / "sub" / "big.bin";
  HttpClient client(server.url(), "t");
  absl::StatusOr<HttpResponse> r = client.GetToFile("/big", path);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(r->body, "");
  EXPECT_EQ(r->Header("content-length"), std::to_string(server.big_body.size()));
  EXPECT_EQ(ReadFile(path), server.big_body);
  EXPECT_FALSE(std::filesystem::exists(path.string() + ".part"));

  // An error answer keeps its body in memory and leaves the file alone.
  std::filesystem::path other = TempPath("get404");
  r = client.GetToFile("/missing", other);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 404);
  EXPECT_THAT(r->body, ::testing::HasSubstr("not-found"));
  EXPECT_FALSE(std::filesystem::exists(other));
  EXPECT_FALSE(std::filesystem::exists(other.string() + ".part"));
  EXPECT_EQ(client.connections_opened(), 1);
  std::filesystem::remove_all(dir);
}

TEST(HttpClientTest, StreamEventsParsesTheEventStream) {
  TestServer server;
  HttpClient client(server.url(), "t");
  std::vector<SseEvent> events;
  absl::StatusOr<HttpResponse> r = client.StreamEvents("/events", [&](const SseEvent& e) {
    events.push_back(e);
    return true;
  });
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(r->Header("content-type"), "text/event-stream");
  ASSERT_EQ(events.size(), 3u);  // the unterminated last event is not dispatched
  EXPECT_EQ(events[0].event, "status");
  EXPECT_EQ(events[0].data, R"({"a":1})");
  EXPECT_EQ(events[1].event, "message");
  EXPECT_EQ(events[1].data, "line1\nline2");
  EXPECT_EQ(events[1].id, "7");
  EXPECT_EQ(events[2].event, "log");
  EXPECT_EQ(events[2].data, "x");
  EXPECT_EQ(events[2].id, "7");
}

TEST(HttpClientTest, StreamEventsStopsWhenTheCallbackSaysSo) {
  TestServer server;
  HttpClient client(server.url(), "t");
  int seen = 0;
  auto start = std::chrono::steady_clock::now();
  absl::StatusOr<HttpResponse> r = client.StreamEvents("/events-forever", [&](const SseEvent& e) {
    EXPECT_EQ(e.event, "tick");
    EXPECT_EQ(e.data, std::to_string(seen));
    return ++seen < 3;
  });
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(seen, 3);
  EXPECT_LT(std::chrono::steady_clock::now() - start, 2s);
  // Non-2xx: no callback, the body is returned.
  r = client.StreamEvents("/missing", [&](const SseEvent&) {
    ADD_FAILURE() << "callback on an error answer";
    return false;
  });
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->status, 404);
  EXPECT_THAT(r->body, ::testing::HasSubstr("not-found"));
}

TEST(HttpClientTest, OneClientPerThread) {
  TestServer server;
  std::atomic<int> ok{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&] {
      HttpClient client(server.url(), "t");
      for (int i = 0; i < 50; ++i) {
        absl::StatusOr<HttpResponse> r = client.Request("GET", "/echo");
        if (r.ok() && r->status == 200) ++ok;
      }
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_EQ(ok, 200);
}

TEST(HttpClientTest, MovedClientKeepsWorking) {
  TestServer server;
  HttpClient a(server.url(), "t");
  ASSERT_TRUE(a.Request("GET", "/echo").ok());
  HttpClient b = std::move(a);
  absl::StatusOr<HttpResponse> r = b.Request("GET", "/echo");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(b.connections_opened(), 1);
}

}  // namespace
}  // namespace citymesh::api
