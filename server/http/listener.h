// The HTTP/1.1 server: Boost.Beast async sessions on a small pool of I/O threads. This and
// listener.cc are the only code that knows Beast; everything else sees Request/Response.
//
// Threads: `io_threads` run the sockets and the fast handlers (GET/HEAD, no database writes);
// handlers whose Plan says `blocking` (database writes, fsync, archive extraction) run on a
// separate pool so a slow fsync never stalls a poll. Streamed bodies are written to their sink
// in large chunks straight from the socket buffer.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"
#include "server/http/message.h"

namespace citymesh::server {

struct HttpServerOptions {
  int io_threads = 2;
  int blocking_threads = 4;
  uint32_t max_header_bytes = 16 * 1024;
  std::chrono::milliseconds header_timeout{30'000};  // to receive a whole request head
  std::chrono::milliseconds idle_timeout{60'000};    // keep-alive connection without a request
  std::chrono::milliseconds body_timeout{60'000};    // between two pieces of a request body
  std::chrono::milliseconds event_poll_interval{200};
  size_t body_chunk_bytes = 1 << 20;
};

class HttpServer {
 public:
  HttpServer(HttpApplication& app, HttpServerOptions options);
  ~HttpServer();
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  // Binds and listens on address:port (port 0 picks a free one); returns the bound port.
  absl::StatusOr<uint16_t> Listen(const std::string& address, uint16_t port);
  // Starts the I/O threads; returns at once.
  void Start();
  // Stops accepting, lets running handlers finish, closes connections, joins the threads.
  void Stop();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace citymesh::server
