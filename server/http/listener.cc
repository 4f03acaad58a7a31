#include "server/http/listener.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <boost/asio.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <limits>
#include <optional>
#include <utility>

#include "absl/strings/ascii.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace {

namespace net = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
using tcp = net::ip::tcp;
using Clock = std::chrono::steady_clock;

struct Shared {
  HttpApplication& app;
  HttpServerOptions options;
  net::thread_pool& blocking;
};

class Session : public std::enable_shared_from_this<Session> {
 public:
  Session(tcp::socket socket, Shared& shared)
      : stream_(std::move(socket)), shared_(shared), timer_(stream_.get_executor()) {
    // Beast reads into the free capacity of this buffer (at most 64 KiB per read): without a
    // reserve it stays at a few hundred bytes and a 1 GiB upload takes millions of reads.
    buffer_.reserve(256 * 1024);
  }

  void Start() {
    net::dispatch(stream_.get_executor(),
                  beast::bind_front_handler(&Session::ReadHead, shared_from_this()));
  }

 private:
  // ---- request head ----------------------------------------------------------------------------
  void ReadHead() {
    parser_.emplace();
    parser_->header_limit(shared_.options.max_header_bytes);
    // Body limits are per route and enforced here (Plan::body_limit), not by Beast's parser,
    // which would otherwise refuse any Content-Length above its 1 MiB default.
    parser_->body_limit(std::numeric_limits<std::uint64_t>::max());
    request_ = Request();
    sink_.reset();
    // Per request: a keep-alive connection's earlier bodies do not count against this one's limit.
    body_bytes_ = 0;
    raw_body_ = false;
    stream_.expires_after(requests_served_ == 0 ? shared_.options.header_timeout
                                                : shared_.options.idle_timeout);
    http::async_read_header(stream_, buffer_, *parser_,
                            beast::bind_front_handler(&Session::OnHead, shared_from_this()));
  }

  void OnHead(beast::error_code ec, size_t) {
    if (ec == http::error::end_of_stream || ec == net::error::eof ||
        ec == beast::error::timeout || ec == net::error::operation_aborted ||
        ec == net::error::connection_reset) {
      return Close();
    }
    started_ = Clock::now();
    if (ec == http::error::header_limit) {
      return SendFinal(ProblemResponse(HttpError(
          431, "header-too-large",
          Cat("the request head is larger than ", shared_.options.max_header_bytes,
                       " bytes"))), /*close=*/true);
    }
    if (ec) {
      return SendFinal(ProblemResponse(HttpError(
          400, "malformed-request", Cat("malformed HTTP request: ", ec.message()))),
          /*close=*/true);
    }
    auto& head = parser_->get();
    request_.method = std::string(head.method_string());
    request_.target = std::string(head.target());
    for (const auto& field : head) {
      std::string name = absl::AsciiStrToLower(std::string(field.name_string()));
      std::string value(field.value());
      auto [it, inserted] = request_.headers.emplace(name, value);
      if (!inserted) it->second += ", " + value;
    }
    if (auto length = parser_->content_length()) request_.content_length = *length;
    keep_alive_ = head.keep_alive();
    version_ = head.version();
    plan_ = shared_.app.PlanFor(request_);

    bool has_body = !parser_->is_done();
    if (request_.content_length && *request_.content_length > plan_.body_limit) {
      return SendFinal(ProblemResponse(HttpError(
          413, "payload-too-large",
          Cat("the request body (", *request_.content_length,
                       " bytes) is larger than the limit of ", plan_.body_limit,
                       " bytes for this endpoint"))), /*close=*/true);
    }
    if (has_body && absl::AsciiStrToLower(request_.Header("expect")) == "100-continue") {
      auto cont = std::make_shared<http::response<http::empty_body>>(http::status::continue_,
                                                                      version_);
      stream_.expires_after(shared_.options.body_timeout);
      return http::async_write(stream_, *cont,
                               [self = shared_from_this(), cont](beast::error_code ec, size_t) {
                                 if (ec) return self->Close();
                                 self->AfterHead();
                               });
    }
    AfterHead();
  }

  void AfterHead() {
    if (!plan_.stream_body) {
      chunk_.resize(std::min<size_t>(shared_.options.body_chunk_bytes, 1 << 16));
      return ReadBodyPiece();
    }
    // Opening a sink may take a per-file lock and touches the database: off the I/O threads.
    net::post(shared_.blocking, [self = shared_from_this()] {
      HttpApplication::Opened opened = self->shared_.app.OpenSink(self->request_);
      net::post(self->stream_.get_executor(), [self, opened = std::make_shared<
                                                         HttpApplication::Opened>(
                                                         std::move(opened))]() mutable {
        if (opened->sink == nullptr) {
          return self->SendRefusal(std::move(opened->response));
        }
        self->sink_ = std::move(opened->sink);
        self->chunk_.resize(self->shared_.options.body_chunk_bytes);
        if (self->request_.content_length && !self->parser_->chunked()) {
          return self->StartRawBody();
        }
        self->ReadBodyPiece();
      });
    });
  }

  // ---- streamed body of known length ----------------------------------------------------------
  // A Content-Length body for a sink is read straight from the socket into chunk_, in reads as
  // large as the socket has ready: through Beast's parser every byte would be read into buffer_
  // (at most 64 KiB per read) and copied again into chunk_, which costs a tenth of the upload
  // rate. Chunked bodies still go through the parser.
  void StartRawBody() {
    raw_body_ = true;
    raw_left_ = *request_.content_length;
    raw_filled_ = 0;
    // Body bytes that arrived together with the head.
    size_t early = static_cast<size_t>(std::min<uint64_t>(buffer_.size(), raw_left_));
    if (early > 0) {
      raw_left_ -= early;
      bool ok = DeliverRaw(static_cast<const char*>(buffer_.data().data()), early);
      buffer_.consume(early);
      if (!ok) return;
    }
    ReadRawPiece();
  }

  void ReadRawPiece() {
    if (raw_left_ == 0) {
      raw_body_ = false;
      return BodyDone();
    }
    size_t want = static_cast<size_t>(std::min<uint64_t>(raw_left_, chunk_.size() - raw_filled_));
    stream_.expires_after(shared_.options.body_timeout);
    stream_.async_read_some(net::buffer(chunk_.data() + raw_filled_, want),
                            beast::bind_front_handler(&Session::OnRawPiece, shared_from_this()));
  }

  void OnRawPiece(beast::error_code ec, size_t bytes) {
    raw_filled_ += bytes;
    raw_left_ -= bytes;
    if (ec) {
      // The client went away mid-body: keep what arrived (as OnBodyPiece does), then close.
      size_t arrived = std::exchange(raw_filled_, 0);
      if (arrived > 0 && sink_ != nullptr && !discarding_) {
        body_bytes_ += arrived;
        sink_->Write(chunk_.data(), arrived).IgnoreError();
      }
      return Close();
    }
    if (raw_filled_ == chunk_.size() || raw_left_ == 0) {
      if (!DeliverRaw(chunk_.data(), std::exchange(raw_filled_, 0))) return;
    }
    ReadRawPiece();
  }

  // Hands body bytes to the sink (or drops them after a refusal). False: the session has moved
  // on to answering.
  bool DeliverRaw(const char* data, size_t size) {
    if (discarding_ || sink_ == nullptr) return true;
    body_bytes_ += size;
    absl::Status written = sink_->Write(data, size);
    if (written.ok()) return true;
    auto sink = std::shared_ptr<BodySink>(std::move(sink_));
    net::post(shared_.blocking, [sink] { sink->Abort(); });
    SendRefusal(ProblemResponse(written));
    return false;
  }

  // ---- request body ----------------------------------------------------------------------------
  void ReadBodyPiece() {
    if (parser_->is_done()) return BodyDone();
    auto& body = parser_->get().body();
    body.data = chunk_.data();
    body.size = chunk_.size();
    body.more = true;
    stream_.expires_after(shared_.options.body_timeout);
    http::async_read(stream_, buffer_, *parser_,
                     beast::bind_front_handler(&Session::OnBodyPiece, shared_from_this()));
  }

  void OnBodyPiece(beast::error_code ec, size_t) {
    if (ec == http::error::need_buffer) ec = {};
    if (ec && sink_ != nullptr) {
      // Bytes that reached the buffer before the connection broke are still the client's data:
      // keep them, so the stored offset covers everything that arrived.
      size_t arrived = chunk_.size() - parser_->get().body().size;
      if (arrived > 0 && body_bytes_ + arrived <= plan_.body_limit) {
        body_bytes_ += arrived;
        sink_->Write(chunk_.data(), arrived).IgnoreError();
      }
    }
    if (ec) {
      // The client went away (or sent garbage) mid-body: keep what arrived, then close.
      if (sink_ != nullptr) {
        auto sink = std::shared_ptr<BodySink>(std::move(sink_));
        net::post(shared_.blocking, [sink] { sink->Abort(); });
      }
      if (ec == beast::error::timeout || ec == net::error::eof ||
          ec == http::error::partial_message || ec == net::error::connection_reset) {
        return Close();
      }
      return SendFinal(ProblemResponse(HttpError(
          400, "malformed-request", Cat("malformed request body: ", ec.message()))),
          /*close=*/true);
    }
    size_t received = chunk_.size() - parser_->get().body().size;
    body_bytes_ += received;
    if (body_bytes_ > plan_.body_limit) {
      if (sink_ != nullptr) {
        auto sink = std::shared_ptr<BodySink>(std::move(sink_));
        net::post(shared_.blocking, [sink] { sink->Abort(); });
      }
      return SendFinal(ProblemResponse(HttpError(
          413, "payload-too-large",
          Cat("the request body is larger than the limit of ", plan_.body_limit,
                       " bytes for this endpoint"))), /*close=*/true);
    }
    if (received > 0) {
      if (sink_ != nullptr) {
        absl::Status written = sink_->Write(chunk_.data(), received);
        if (!written.ok()) {
          auto sink = std::shared_ptr<BodySink>(std::move(sink_));
          net::post(shared_.blocking, [sink] { sink->Abort(); });
          return SendRefusal(ProblemResponse(written));
        }
      } else if (discarding_) {
        // A refused body is read and dropped so the connection can be reused.
      } else {
        request_.body.append(chunk_.data(), received);
      }
    }
    ReadBodyPiece();
  }

  void BodyDone() {
    if (discarding_) {
      discarding_ = false;
      return Send(std::move(refusal_));
    }
    if (sink_ != nullptr) {
      auto sink = std::shared_ptr<BodySink>(std::move(sink_));
      return RunBlocking([sink] { return sink->Finish(); });
    }
    if (plan_.blocking) {
      return RunBlocking([self = shared_from_this()] { return self->shared_.app.Handle(self->request_); });
    }
    Send(shared_.app.Handle(request_));
  }

  // Answers before (or instead of) reading the body. A small rest of the body is read and
  // dropped so the client sees the answer and the connection stays usable; a large one is not
  // worth reading: answer and close.
  void SendRefusal(Response response) {
    constexpr uint64_t kMaxDiscard = 8 << 20;
    uint64_t left = request_.content_length ? *request_.content_length - std::min(
                                                  *request_.content_length, body_bytes_)
                                            : kMaxDiscard + 1;
    if (raw_body_) {
      // The parser never saw this body: drop the rest of it raw.
      if (raw_left_ + raw_filled_ <= kMaxDiscard) {
        discarding_ = true;
        refusal_ = std::move(response);
        ReadRawPiece();
        return;
      }
      raw_body_ = false;
      return SendFinal(std::move(response), /*close=*/true);
    }
    if (parser_->is_done()) return Send(std::move(response));
    if (left <= kMaxDiscard) {
      discarding_ = true;
      refusal_ = std::move(response);
      plan_.body_limit = std::numeric_limits<uint64_t>::max();
      if (chunk_.size() < (1 << 16)) chunk_.resize(1 << 16);
      return ReadBodyPiece();
    }
    SendFinal(std::move(response), /*close=*/true);
  }

  template <typename Fn>
  void RunBlocking(Fn fn) {
    net::post(shared_.blocking, [self = shared_from_this(), fn = std::move(fn)]() mutable {
      auto response = std::make_shared<Response>(fn());
      net::post(self->stream_.get_executor(),
                [self, response] { self->Send(std::move(*response)); });
    });
  }

  // ---- response --------------------------------------------------------------------------------
  void SendFinal(Response response, bool close) {
    response.close_connection = close || response.close_connection;
    Send(std::move(response));
  }

  void Send(Response response) {
    ++requests_served_;
    double seconds = std::chrono::duration<double>(Clock::now() - started_).count();
    shared_.app.Observe(request_, response.status, seconds);
    bool keep = keep_alive_ && !response.close_connection;
    bool head_only = request_.method == "HEAD";
    if (response.events) return SendEvents(std::move(response));
    if (response.file) return SendFile(std::move(response), keep, head_only);

    auto res = std::make_shared<http::response<http::string_body>>();
    res->version(version_ == 10 ? 10 : 11);
    res->result(static_cast<unsigned>(response.status));
    res->set(http::field::server, "citymesh");
    for (auto& [name, value] : response.headers) res->set(name, value);
    if (!response.content_type.empty()) res->set(http::field::content_type, response.content_type);
    res->keep_alive(keep);
    if (head_only) {
      res->content_length(response.body.size());
    } else {
      res->body() = std::move(response.body);
      res->prepare_payload();
    }
    stream_.expires_after(shared_.options.body_timeout);
    http::async_write(stream_, *res, [self = shared_from_this(), res, keep](beast::error_code ec,
                                                                            size_t) {
      self->AfterWrite(ec, keep);
    });
  }

  void AfterWrite(beast::error_code ec, bool keep) {
    if (ec || !keep) return Close();
    ReadHead();
  }

  void SendFile(Response response, bool keep, bool head_only) {
    auto res = std::make_shared<http::response<http::empty_body>>();
    res->version(11);
    res->result(static_cast<unsigned>(response.status));
    res->set(http::field::server, "citymesh");
    for (auto& [name, value] : response.headers) res->set(name, value);
    if (!response.content_type.empty()) res->set(http::field::content_type, response.content_type);
    res->keep_alive(keep);
    res->content_length(response.file->length);
    int fd = head_only ? -1 : ::open(response.file->path.c_str(), O_RDONLY | O_CLOEXEC);
    if (!head_only && fd < 0) {
      return SendFinal(ProblemResponse(HttpError(404, "not-found", "the file is gone")), true);
    }
    file_fd_ = fd;
    file_offset_ = response.file->offset;
    file_left_ = head_only ? 0 : response.file->length;
    auto serializer = std::make_shared<http::response_serializer<http::empty_body>>(*res);
    stream_.expires_after(shared_.options.body_timeout);
    http::async_write_header(
        stream_, *serializer,
        [self = shared_from_this(), res, serializer, keep](beast::error_code ec, size_t) {
          if (ec) {
            self->CloseFile();
            return self->Close();
          }
          self->SendFilePiece(keep);
        });
  }

  void SendFilePiece(bool keep) {
    if (file_left_ == 0) {
      CloseFile();
      return AfterWrite({}, keep);
    }
    if (chunk_.size() < (256 << 10)) chunk_.resize(256 << 10);
    size_t want = std::min<uint64_t>(file_left_, chunk_.size());
    ssize_t n = ::pread(file_fd_, chunk_.data(), want, static_cast<off_t>(file_offset_));
    if (n <= 0) {
      // The file shrank under us; the promised length cannot be kept, so end the connection.
      CloseFile();
      return Close();
    }
    file_offset_ += n;
    file_left_ -= n;
    stream_.expires_after(shared_.options.body_timeout);
    net::async_write(stream_, net::buffer(chunk_.data(), n),
                     [self = shared_from_this(), keep](beast::error_code ec, size_t) {
                       if (ec) {
                         self->CloseFile();
                         return self->Close();
                       }
                       self->SendFilePiece(keep);
                     });
  }

  void CloseFile() {
    if (file_fd_ >= 0) ::close(file_fd_);
    file_fd_ = -1;
  }

  void SendEvents(Response response) {
    events_ = response.events;
    auto res = std::make_shared<http::response<http::empty_body>>();
    res->version(11);
    res->result(static_cast<unsigned>(response.status));
    res->set(http::field::server, "citymesh");
    for (auto& [name, value] : response.headers) res->set(name, value);
    res->set(http::field::content_type, "text/event-stream");
    res->set(http::field::cache_control, "no-cache");
    res->keep_alive(false);
    res->chunked(true);
    auto serializer = std::make_shared<http::response_serializer<http::empty_body>>(*res);
    stream_.expires_after(shared_.options.body_timeout);
    http::async_write_header(stream_, *serializer,
                             [self = shared_from_this(), res, serializer](beast::error_code ec,
                                                                         size_t) {
                               if (ec) return self->Close();
                               self->last_event_write_ = Clock::now();
                               self->PollEvents();
                             });
  }

  void PollEvents() {
    bool done = false;
    event_text_ = events_->Poll(done);
    // A comment line now and then lets both sides notice a dead connection.
    if (event_text_.empty() && Clock::now() - last_event_write_ > std::chrono::seconds(15)) {
      event_text_ = ": keep-alive\n\n";
    }
    if (event_text_.empty() && !done) {
      stream_.expires_never();
      timer_.expires_after(shared_.options.event_poll_interval);
      return timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
        if (ec) return self->Close();
        self->PollEvents();
      });
    }
    last_event_write_ = Clock::now();
    stream_.expires_after(shared_.options.body_timeout);
    if (event_text_.empty()) {
      return net::async_write(stream_, http::make_chunk_last(),
                              [self = shared_from_this()](beast::error_code, size_t) {
                                self->Close();
                              });
    }
    net::async_write(stream_, http::make_chunk(net::buffer(event_text_)),
                     [self = shared_from_this(), done](beast::error_code ec, size_t) {
                       if (ec) return self->Close();
                       if (done) {
                         self->event_text_.clear();
                         return net::async_write(
                             self->stream_, http::make_chunk_last(),
                             [self](beast::error_code, size_t) { self->Close(); });
                       }
                       self->timer_.expires_after(self->shared_.options.event_poll_interval);
                       self->stream_.expires_never();
                       self->timer_.async_wait([self](beast::error_code ec) {
                         if (ec) return self->Close();
                         self->PollEvents();
                       });
                     });
  }

  void Close() {
    if (sink_ != nullptr) {
      auto sink = std::shared_ptr<BodySink>(std::move(sink_));
      net::post(shared_.blocking, [sink] { sink->Abort(); });
    }
    CloseFile();
    beast::error_code ec;
    stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
    stream_.close();
  }

  beast::tcp_stream stream_;
  Shared& shared_;
  net::steady_timer timer_;
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::buffer_body>> parser_;
  Request request_;
  Plan plan_;
  bool keep_alive_ = true;
  unsigned version_ = 11;
  uint64_t requests_served_ = 0;
  uint64_t body_bytes_ = 0;
  Clock::time_point started_ = Clock::now();
  std::vector<char> chunk_;
  std::unique_ptr<BodySink> sink_;
  bool raw_body_ = false;  // the body is read without the parser (StartRawBody)
  uint64_t raw_left_ = 0;  // body bytes not yet read from the socket
  size_t raw_filled_ = 0;  // bytes in chunk_ not yet given to the sink
  bool discarding_ = false;
  Response refusal_;
  int file_fd_ = -1;
  uint64_t file_offset_ = 0;
  uint64_t file_left_ = 0;
  std::shared_ptr<EventStream> events_;
  std::string event_text_;
  Clock::time_point last_event_write_;
};

}  // namespace

// One io_context per I/O thread (each connection lives on one of them, round robin): no lock
// shared between the threads on the hot path of a poll.
struct HttpServer::Impl {
  Impl(HttpApplication& app, HttpServerOptions options)
      : blocking(static_cast<size_t>(options.blocking_threads)),
        shared{app, options, blocking} {
    for (int i = 0; i < std::max(1, options.io_threads); ++i) {
      contexts.push_back(std::make_unique<net::io_context>(1));
      guards.emplace_back(net::make_work_guard(*contexts.back()));
    }
    acceptor.emplace(*contexts.front());
  }

  void Accept() {
    net::io_context& target = *contexts[next_context++ % contexts.size()];
    acceptor->async_accept(target, [this](beast::error_code ec, tcp::socket socket) {
      if (ec == net::error::operation_aborted || !acceptor->is_open()) return;
      if (!ec) {
        socket.set_option(tcp::no_delay(true), ec);
        std::make_shared<Session>(std::move(socket), shared)->Start();
      }
      Accept();
    });
  }

  std::vector<std::unique_ptr<net::io_context>> contexts;
  std::vector<net::executor_work_guard<net::io_context::executor_type>> guards;
  net::thread_pool blocking;
  Shared shared;
  std::optional<tcp::acceptor> acceptor;
  size_t next_context = 0;
  std::vector<std::thread> threads;
  bool stopped = false;
};

HttpServer::HttpServer(HttpApplication& app, HttpServerOptions options)
    : impl_(std::make_unique<Impl>(app, options)) {}

HttpServer::~HttpServer() { Stop(); }

absl::StatusOr<uint16_t> HttpServer::Listen(const std::string& address, uint16_t port) {
  beast::error_code ec;
  auto ip = net::ip::make_address(address, ec);
  if (ec) return absl::InvalidArgumentError(Cat("--listen: bad address '", address, "'"));
  tcp::endpoint endpoint(ip, port);
  auto& acceptor = *impl_->acceptor;
  acceptor.open(endpoint.protocol(), ec);
  if (!ec) acceptor.set_option(net::socket_base::reuse_address(true), ec);
  if (!ec) acceptor.bind(endpoint, ec);
  if (!ec) acceptor.listen(net::socket_base::max_listen_connections, ec);
  if (ec) {
    return absl::UnavailableError(
        Cat("listening on ", address, ":", port, ": ", ec.message()));
  }
  return acceptor.local_endpoint().port();
}

void HttpServer::Start() {
  impl_->Accept();
  for (auto& context : impl_->contexts) {
    impl_->threads.emplace_back([&context] { context->run(); });
  }
}

void HttpServer::Stop() {
  if (impl_->stopped) return;
  impl_->stopped = true;
  net::post(impl_->acceptor->get_executor(), [this] {
    beast::error_code ec;
    impl_->acceptor->close(ec);
  });
  // Running handlers (an upload's final fsync and commit) finish before the sockets go.
  impl_->blocking.wait();
  for (auto& context : impl_->contexts) context->stop();
  for (auto& thread : impl_->threads) thread.join();
  impl_->threads.clear();
}

}  // namespace citymesh::server
