// SubmitBlock against an in-test HTTP server that keeps uploads in memory and misbehaves on
// request (503, a connection cut in the middle of a chunk, a partly stored file), so the resume
// logic is exercised without the real server.
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <random>
#include <thread>

#include "api/sha256.h"
#include "cli/commands.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace citymesh::cli {
namespace {
namespace fs = std::filesystem;
namespace beast = boost::beast;
namespace http = beast::http;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using ::testing::Contains;
using ::testing::HasSubstr;

std::string Str(beast::string_view s) { return std::string(s.data(), s.size()); }

std::string PercentDecode(const std::string& text) {
  std::string out;
  for (size_t i = 0; i < text.size(); ++i) {
    if (text[i] == '%' && i + 2 < text.size()) {
      out.push_back(static_cast<char>(std::stoi(text.substr(i + 1, 2), nullptr, 16)));
      i += 2;
    } else {
      out.push_back(text[i]);
    }
  }
  return out;
}

class FakeDatasetServer {
 public:
  explicit FakeDatasetServer(std::vector<std::string> expected_files)
      : acceptor_(ioc_, tcp::endpoint(net::ip::make_address("127.0.0.1"), 0)) {
    for (std::string& path : expected_files) files_[path];
    port_ = acceptor_.local_endpoint().port();
    accept_thread_ = std::thread([this] { AcceptLoop(); });
  }
  ~FakeDatasetServer() {
    stopping_ = true;
    {
      net::io_context ioc;
      tcp::socket s(ioc);
      beast::error_code ec;
      s.connect(tcp::endpoint(net::ip::make_address("127.0.0.1"), port_), ec);
    }
    accept_thread_.join();
    {
      std::lock_guard lock(mutex);
      for (int fd : open_fds_) ::shutdown(fd, SHUT_RDWR);
    }
    for (auto& t : threads_) t.join();
  }
  std::string url() const { return "http://127.0.0.1:" + std::to_string(port_); }

  struct File {
    std::string data;
    bool complete = false;
  };
  std::mutex mutex;
  std::map<std::string, File> files_;
  std::vector<std::string> content_ranges;
  nlohmann::json job_request;
  int puts = 0;
  // Fault switches.
  int unavailable_puts = 0;    // answer the first N PUTs with 503
  int cut_put = 0;             // the Nth PUT stores half its body, then the connection drops
  std::string create_problem;  // POST /v1/datasets answers 400 with this problem body

 private:
  void AcceptLoop() {
    while (true) {
      tcp::socket socket(ioc_);
      beast::error_code ec;
      acceptor_.accept(socket, ec);
      if (stopping_ || ec) return;
      std::lock_guard lock(mutex);
      open_fds_.push_back(socket.native_handle());
      threads_.emplace_back([this, s = std::move(socket)]() mutable { Serve(std::move(s)); });
    }
  }

  static http::response<http::string_body> Answer(int status, nlohmann::json body) {
    http::response<http::string_body> res{static_cast<http::status>(status), 11};
    res.set(http::field::content_type, "application/json");
    if (!body.is_null()) res.body() = body.dump();
    res.prepare_payload();
    return res;
  }

  void Serve(tcp::socket socket) {
    beast::flat_buffer buffer;
    while (!stopping_) {
      http::request_parser<http::string_body> parser;
      parser.body_limit(64u << 20);
      beast::error_code ec;
      http::read(socket, buffer, parser, ec);
      if (ec) break;
      http::request<http::string_body> req = parser.release();
      std::optional<http::response<http::string_body>> res = Handle(req);
      if (!res) break;  // drop the connection without an answer
      res->keep_alive(req.keep_alive());
      http::write(socket, *res, ec);
      if (ec || !req.keep_alive()) break;
    }
    beast::error_code ignored;
    socket.shutdown(tcp::socket::shutdown_both, ignored);
    socket.close(ignored);
  }

  std::optional<http::response<http::string_body>> Handle(http::request<http::string_body>& req) {
    std::lock_guard lock(mutex);
    const std::string target = PercentDecode(Str(req.target()));
    const std::string files_prefix = "/v1/datasets/ds1/files/";
    if (req.method() == http::verb::post && target == "/v1/datasets") {
      if (!create_problem.empty()) return Answer(400, nlohmann::json::parse(create_problem));
      nlohmann::json files = nlohmann::json::array();
      files.push_back({{"path", "block.json"}, {"complete", true}});
      for (auto& [path, file] : files_) {
        files.push_back({{"path", path},
                         {"complete", file.complete},
                         {"stored_bytes", file.data.size()},
                         {"size", nullptr},
                         {"sha256", nullptr}});
      }
      return Answer(201, {{"id", "ds1"}, {"status", "uploading"}, {"files", files}});
    }
    if (target.rfind(files_prefix, 0) == 0) {
      auto it = files_.find(target.substr(files_prefix.size()));
      if (it == files_.end()) return Answer(404, {{"status", 404}, {"detail", "no such file"}});
      File& file = it->second;
      if (req.method() == http::verb::head) {
        auto res = Answer(200, nullptr);
        res.set("Upload-Offset", std::to_string(file.data.size()));
        res.set("X-Upload-Complete", file.complete ? "true" : "false");
        return res;
      }
      if (req.method() == http::verb::put) {
        ++puts;
        const std::string range = Str(req[http::field::content_range]);
        content_ranges.push_back(range);
        if (puts <= unavailable_puts) return Answer(503, {{"status", 503}, {"detail", "busy"}});
        uint64_t start = 0, end = 0, total = req.body().size();
        if (!range.empty() &&
            std::sscanf(range.c_str(), "bytes %lu-%lu/%lu", &start, &end, &total) != 3) {
          return Answer(400, {{"status", 400}, {"detail", "bad Content-Range"}});
        }
        if (start > file.data.size()) {
          return Answer(409, {{"status", 409}, {"stored_bytes", file.data.size()}});
        }
        std::string body = req.body();
        const bool cut = puts == cut_put;
        if (cut) body.resize(body.size() / 2);
        const uint64_t skip = file.data.size() - start;
        if (skip < body.size()) file.data += body.substr(skip);
        if (cut) return std::nullopt;
        if (file.data.size() == total) {
          if (api::Sha256Hex(file.data) != Str(req["X-Content-SHA256"])) {
            file.data.clear();
            return Answer(422, {{"status", 422}, {"detail", "sha256 mismatch"}});
          }
          file.complete = true;
        }
        return Answer(200, {{"stored_bytes", file.data.size()}, {"complete", file.complete}});
      }
    }
    if (req.method() == http::verb::post && target == "/v1/datasets/ds1/commit") {
      for (auto& [path, file] : files_) {
        if (!file.complete) return Answer(409, {{"status", 409}, {"detail", path + " missing"}});
      }
      return Answer(200, {{"id", "ds1"}, {"status", "ready"}});
    }
    if (req.method() == http::verb::post && target == "/processes/reconstruct/execution") {
      job_request = nlohmann::json::parse(req.body());
      return Answer(201, {{"jobID", "job1"}, {"status", "accepted"}});
    }
    return Answer(404, {{"status", 404}, {"detail", "unknown " + target}});
  }

  net::io_context ioc_;
  tcp::acceptor acceptor_;
  int port_ = 0;
  std::atomic<bool> stopping_{false};
  std::thread accept_thread_;
  std::vector<int> open_fds_;
  std::vector<std::thread> threads_;
};

std::string RandomBytes(size_t n, unsigned seed) {
  std::mt19937 random(seed);
  std::string bytes(n, '\0');
  for (char& c : bytes) c = static_cast<char>(random());
  return bytes;
}

class SubmitTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("citymesh_submit_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    Write("block.json", R"({"format": "citymesh-block/1"})");
    Write("images/a.png", RandomBytes(300'000, 1));
    Write("images/b b.png", RandomBytes(20'000, 2));
    Write("masks/empty.png", "");
    options_.block_dir = dir_;
    options_.chunk_bytes = 64 * 1024;
    options_.parallel = 2;
    options_.platforms = {"aerial"};
    options_.extra_options = {{"testing", {{"seconds", 1}}}, {"platforms", {"mms"}}};
  }
  void TearDown() override {
    if (dir_.filename().string().starts_with("citymesh_submit_test_")) fs::remove_all(dir_);
  }
  void Write(const std::string& name, const std::string& bytes) {
    fs::create_directories((dir_ / name).parent_path());
    std::ofstream(dir_ / name, std::ios::binary) << bytes;
    contents_[name] = bytes;
  }
  std::vector<std::string> Names() { return {"images/a.png", "images/b b.png", "masks/empty.png"}; }

  fs::path dir_;
  SubmitOptions options_;
  std::map<std::string, std::string> contents_;
};

TEST_F(SubmitTest, UploadsEveryFileInChunksThroughFaults) {
  FakeDatasetServer server(Names());
  server.unavailable_puts = 1;
  server.cut_put = 3;
  absl::StatusOr<std::string> job = SubmitBlock({server.url(), "cmu_t"}, options_);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(*job, "job1");
  for (const std::string& name : Names()) {
    EXPECT_TRUE(server.files_[name].complete) << name;
    EXPECT_EQ(server.files_[name].data, contents_[name]) << name;
  }
  EXPECT_THAT(server.content_ranges, Contains("bytes 0-65535/300000"));
  EXPECT_THAT(server.content_ranges, Contains("bytes 262144-299999/300000"));
  EXPECT_EQ(server.job_request["dataset"], "ds1");
  EXPECT_EQ(server.job_request["options"]["platforms"], nlohmann::json({"aerial"}));
  EXPECT_EQ(server.job_request["options"]["testing"]["seconds"], 1);
}

TEST_F(SubmitTest, ResumesAPartlyStoredFileFromItsOffset) {
  FakeDatasetServer server(Names());
  server.files_["images/a.png"].data = contents_["images/a.png"].substr(0, 100'000);
  server.files_["images/b b.png"] = {contents_["images/b b.png"], true};
  options_.parallel = 1;
  absl::StatusOr<std::string> job = SubmitBlock({server.url(), "cmu_t"}, options_);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(server.files_["images/a.png"].data, contents_["images/a.png"]);
  // Nothing below the stored offset is sent again; the complete file is not sent at all.
  for (const std::string& range : server.content_ranges) {
    if (range.find("/300000") != std::string::npos) {
      EXPECT_EQ(range.rfind("bytes 0-", 0), std::string::npos) << range;
    }
    EXPECT_EQ(range.find("/20000"), std::string::npos) << range;
  }
  EXPECT_THAT(server.content_ranges, Contains("bytes 100000-165535/300000"));
}

TEST_F(SubmitTest, ManifestProblemNamesTheField) {
  FakeDatasetServer server(Names());
  server.create_problem =
      R"({"type": "urn:citymesh:problem:invalid-input", "title": "Invalid input", "status": 400,
          "detail": "/images/0/sensor: unknown sensor 'x'", "field": "/images/0/sensor"})";
  absl::Status status = SubmitBlock({server.url(), "cmu_t"}, options_).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(), "block.json: /images/0/sensor: unknown sensor 'x'");
}

TEST_F(SubmitTest, MissingLocalFileIsNamedBeforeAnyUpload) {
  FakeDatasetServer server(Names());
  fs::remove(dir_ / "images/b b.png");
  absl::Status status = SubmitBlock({server.url(), "cmu_t"}, options_).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(status.message()), HasSubstr("images/b b.png: missing in"));
  EXPECT_EQ(server.puts, 0);
}

TEST_F(SubmitTest, ServerThatNeverRecoversGivesUpWithTheFileName) {
  FakeDatasetServer server(Names());
  server.unavailable_puts = 1000;
  options_.max_attempts = 3;
  absl::Status status = SubmitBlock({server.url(), "cmu_t"}, options_).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(std::string(status.message()), HasSubstr("upload failed after 3 attempts"));
}

}  // namespace
}  // namespace citymesh::cli
