// Starts the real citymesh-server on port 0 and talks to it over plain sockets: keep-alive,
// a body cut mid-chunk, 100-continue, limits, Server-Sent Events, SIGTERM.
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <optional>
#include <string>
#include <thread>

#include "nlohmann/json.hpp"
#include "server/store/blob.h"

namespace citymesh::server {
namespace {
namespace fs = std::filesystem;

std::string BinDir() {
  const char* dir = std::getenv("CITYMESH_BIN_DIR");
  // Without ctest's environment: test binaries live in build/bin beside the server.
  return dir ? dir : fs::read_symlink("/proc/self/exe").parent_path().string();
}

std::string RunCommand(const std::string& command) {
  std::string out;
  FILE* pipe = popen(command.c_str(), "r");
  char buffer[512];
  while (pipe && fgets(buffer, sizeof buffer, pipe)) out += buffer;
  if (pipe) pclose(pipe);
  while (!out.empty() && (out.back() == '\n' || out.back() == '\r')) out.pop_back();
  return out;
}

class Connection {
 public:
  explicit Connection(int port) {
    fd_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(static_cast<uint16_t>(port));
    inet_pton(AF_INET, "127.0.0.1", &addr.sin_addr);
    timeval timeout{5, 0};
    setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof timeout);
    connected_ = connect(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0;
  }
  ~Connection() { Close(); }
  void Close() {
    if (fd_ >= 0) close(fd_);
    fd_ = -1;
  }
  bool connected() const { return connected_; }
  void Send(const std::string& data) {
    size_t done = 0;
    while (done < data.size()) {
      ssize_t n = send(fd_, data.data() + done, data.size() - done, MSG_NOSIGNAL);
      if (n <= 0) return;
      done += n;
    }
  }
  // Reads one response with a Content-Length body (or until `until` appears).
  struct Reply {
    int status = 0;
    std::string head, body;
  };
  Reply Read(const std::string& until = "") {
    Reply reply;
    for (;;) {
      size_t end = buffer_.find("\r\n\r\n");
      if (end != std::string::npos) {
        reply.head = buffer_.substr(0, end + 2);
        reply.status = std::atoi(buffer_.substr(9, 3).c_str());
        size_t length = 0;
        size_t pos = Lower(reply.head).find("content-length: ");
        bool has_length = pos != std::string::npos;
        if (has_length) length = std::stoul(reply.head.substr(pos + 16));
        if (!until.empty()) {
          if (buffer_.find(until, end) != std::string::npos) {
            reply.body = buffer_.substr(end + 4);
            buffer_.clear();
            return reply;
          }
        } else if (!has_length || buffer_.size() >= end + 4 + length) {
          reply.body = buffer_.substr(end + 4, length);
          buffer_.erase(0, end + 4 + length);
          return reply;
        }
      }
      char chunk[65536];
      ssize_t n = recv(fd_, chunk, sizeof chunk, 0);
      if (n <= 0) return reply;
      buffer_.append(chunk, n);
    }
  }
  // Raw bytes until `needle` appears (a continuing event stream).
  std::string ReadRaw(const std::string& needle) {
    while (buffer_.find(needle) == std::string::npos) {
      char chunk[65536];
      ssize_t n = recv(fd_, chunk, sizeof chunk, 0);
      if (n <= 0) break;
      buffer_.append(chunk, n);
    }
    std::string out;
    out.swap(buffer_);
    return out;
  }
  // A HEAD answer: the head only, whatever Content-Length says.
  Reply ReadHead() {
    Reply reply;
    while (buffer_.find("\r\n\r\n") == std::string::npos) {
      char chunk[65536];
      ssize_t n = recv(fd_, chunk, sizeof chunk, 0);
      if (n <= 0) return reply;
      buffer_.append(chunk, n);
    }
    size_t end = buffer_.find("\r\n\r\n");
    reply.head = buffer_.substr(0, end + 2);
    reply.status = std::atoi(buffer_.substr(9, 3).c_str());
    buffer_.erase(0, end + 4);
    return reply;
  }
  bool ClosedByPeer() {
    char c;
    return recv(fd_, &c, 1, 0) == 0;
  }

 private:
  static std::string Lower(std::string s) {
    for (char& c : s) c = static_cast<char>(std::tolower(c));
    return s;
  }
  int fd_ = -1;
  bool connected_ = false;
  std::string buffer_;
};

class BinaryTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("citymesh-binary-" + RandomHex(6));
    fs::create_directories(dir_);
    std::ofstream(dir_ / "config.json")
        << R"({"lease_seconds": 30, "limits": {"max_body_bytes": 100000, "max_header_bytes": 8192}})";
    pid_ = fork();
    if (pid_ == 0) {
      std::string binary = BinDir() + "/citymesh-server";
      std::string data = dir_.string(), config = (dir_ / "config.json").string();
      std::string log = (dir_ / "server.log").string();
      freopen(log.c_str(), "w", stderr);
      execl(binary.c_str(), binary.c_str(), "serve", "--data", data.c_str(), "--listen",
            "127.0.0.1:0", "--config", config.c_str(), "--enable-test-stages", nullptr);
      _exit(127);
    }
    for (int i = 0; i < 100 && !fs::exists(dir_ / "server.json"); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    ASSERT_TRUE(fs::exists(dir_ / "server.json"));
    auto info = nlohmann::json::parse(*ReadFileToString(dir_ / "server.json"));
    EXPECT_EQ(info["pid"], pid_);
    std::string url = info["url"];
    port_ = std::stoi(url.substr(url.rfind(':') + 1));
    token_ = RunCommand(BinDir() + "/citymesh-server token create --data " + dir_.string() +
                 " --tenant acme");
    ASSERT_EQ(token_.rfind("cmu_", 0), 0u) << token_;
  }
  void TearDown() override {
    if (pid_ > 0) {
      kill(pid_, SIGKILL);
      waitpid(pid_, nullptr, 0);
    }
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  std::string Auth() const { return "Authorization: Bearer " + token_ + "\r\n"; }
  std::string CreateDataset(Connection& c, const std::string& file_sha) {
    nlohmann::json block = {
        {"format", "citymesh-block/1"}, {"name", "bin"}, {"crs", "LOCAL"},
        {"sensors", {{{"id", "cam"}, {"platform", "aerial"}, {"width", 100}, {"height", 100},
                      {"fx", 100.0}, {"fy", 100.0}, {"cx", 50.0}, {"cy", 50.0}, {"k1", 0},
                      {"k2", 0}, {"k3", 0}, {"p1", 0}, {"p2", 0}}}},
        {"images", {{{"file", "images/a.jpg"}, {"sensor", "cam"}, {"center", {0, 0, 10}},
                     {"center_sigma_m", {0.1, 0.1, 0.1}},
                     {"world_from_cam", {{1, 0, 0}, {0, -1, 0}, {0, 0, -1}}},
                     {"rotation_sigma_deg", 1.0}, {"time", "2016-11-07T02:31:05.120Z"},
                     {"sha256", file_sha}}}},
        {"gcps", nlohmann::json::array()}};
    std::string body = block.dump();
    c.Send("POST /v1/datasets HTTP/1.1\r\nHost: x\r\n" + Auth() +
           "Content-Type: application/json\r\nContent-Length: " + std::to_string(body.size()) +
           "\r\n\r\n" + body);
    auto reply = c.Read();
    EXPECT_EQ(reply.status, 201) << reply.body;
    return nlohmann::json::parse(reply.body, nullptr, false).value("id", "");
  }

  fs::path dir_;
  pid_t pid_ = -1;
  int port_ = 0;
  std::string token_;
};

TEST_F(BinaryTest, KeepAliveHealthAndProblems) {
  Connection c(port_);
  ASSERT_TRUE(c.connected());
  for (int i = 0; i < 3; ++i) {
    c.Send("GET /health HTTP/1.1\r\nHost: x\r\n\r\n");
    auto reply = c.Read();
    EXPECT_EQ(reply.status, 200);
    EXPECT_NE(reply.body.find("\"ok\""), std::string::npos);
  }
  c.Send("GET /jobs HTTP/1.1\r\nHost: x\r\n\r\n");
  auto unauthorized = c.Read();
  EXPECT_EQ(unauthorized.status, 401);
  EXPECT_NE(unauthorized.head.find("application/problem+json"), std::string::npos);
  // Oversize JSON body (config: 100000 bytes) → 413 before the body is read.
  Connection big(port_);
  big.Send("POST /v1/datasets HTTP/1.1\r\nHost: x\r\n" + Auth() +
           "Content-Length: 50000000\r\n\r\n");
  EXPECT_EQ(big.Read().status, 413);
  // Oversize head → 431.
  Connection head(port_);
  head.Send("GET /health HTTP/1.1\r\nHost: x\r\nX-Junk: " + std::string(20000, 'j') + "\r\n\r\n");
  EXPECT_EQ(head.Read().status, 431);
  // Garbage → 400, and the server keeps serving.
  Connection garbage(port_);
  garbage.Send("\x01\x02 NOT HTTP\r\n\r\n");
  EXPECT_EQ(garbage.Read().status, 400);
  Connection after(port_);
  after.Send("GET /health HTTP/1.1\r\nHost: x\r\n\r\n");
  EXPECT_EQ(after.Read().status, 200);
}

TEST_F(BinaryTest, UploadCutMidChunkResumesFromTheStoredOffset) {
  std::string file(300000, 'q');
  for (size_t i = 0; i < file.size(); ++i) file[i] = static_cast<char>('a' + i % 26);
  Connection c(port_);
  std::string id = CreateDataset(c, Sha256Hex(file));
  ASSERT_FALSE(id.empty());
  std::string target = "/v1/datasets/" + id + "/files/images/a.jpg";
  {
    Connection cut(port_);
    cut.Send("PUT " + target + " HTTP/1.1\r\nHost: x\r\n" + Auth() +
             "Content-Length: 300000\r\n\r\n" + file.substr(0, 120000));
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
  }  // the connection drops with 180000 bytes missing
  int offset = -1;
  for (int i = 0; i < 50 && offset != 120000; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    c.Send("HEAD " + target + " HTTP/1.1\r\nHost: x\r\n" + Auth() + "\r\n");
    auto head = c.ReadHead();
    size_t pos = head.head.find("Upload-Offset: ");
    if (pos != std::string::npos) offset = std::stoi(head.head.substr(pos + 15));
    // HEAD answers carry Content-Length of the would-be body but no body.
  }
  ASSERT_EQ(offset, 120000);
  // Resume with Expect: 100-continue, as curl does for big bodies.
  c.Send("PUT " + target + " HTTP/1.1\r\nHost: x\r\n" + Auth() +
         "Content-Range: bytes 120000-299999/300000\r\nContent-Length: 180000\r\n"
         "Expect: 100-continue\r\n\r\n");
  auto cont = c.Read();
  EXPECT_EQ(cont.status, 100);
  c.Send(file.substr(120000));
  auto done = c.Read();
  ASSERT_EQ(done.status, 200) << done.body;
  auto json = nlohmann::json::parse(done.body);
  EXPECT_EQ(json["complete"], true);
  EXPECT_EQ(json["sha256"], Sha256Hex(file));
  EXPECT_EQ(*ReadFileToString(dir_ / "datasets" / id / "files" / "images" / "a.jpg"), file);
}

TEST_F(BinaryTest, EventsStreamAndGracefulShutdown) {
  std::string file = "tiny";
  Connection c(port_);
  std::string id = CreateDataset(c, Sha256Hex(file));
  c.Send("PUT /v1/datasets/" + id + "/files/images/a.jpg HTTP/1.1\r\nHost: x\r\n" + Auth() +
         "Content-Length: 4\r\n\r\ntiny");
  ASSERT_EQ(c.Read().status, 200);
  c.Send("POST /v1/datasets/" + id + "/commit HTTP/1.1\r\nHost: x\r\n" + Auth() +
         "Content-Length: 0\r\n\r\n");
  ASSERT_EQ(c.Read().status, 200);
  std::string request = "{\"dataset\": \"" + id + "\", \"options\": {\"stages\": [\"validate\"]}}";
  c.Send("POST /processes/reconstruct/execution HTTP/1.1\r\nHost: x\r\n" + Auth() +
         "Content-Length: " + std::to_string(request.size()) + "\r\n\r\n" + request);
  auto submitted = c.Read();
  ASSERT_EQ(submitted.status, 201);
  EXPECT_NE(submitted.head.find("Location: /jobs/"), std::string::npos);
  std::string job = nlohmann::json::parse(submitted.body)["jobID"];
  Connection events(port_);
  events.Send("GET /jobs/" + job + "/events HTTP/1.1\r\nHost: x\r\n" + Auth() + "\r\n");
  auto first = events.Read("event: status");
  EXPECT_EQ(first.status, 200);
  EXPECT_NE(first.head.find("text/event-stream"), std::string::npos);
  c.Send("DELETE /jobs/" + job + " HTTP/1.1\r\nHost: x\r\n" + Auth() + "\r\n");
  EXPECT_EQ(c.Read().status, 200);
  std::string dismissed = events.ReadRaw("\"status\":\"dismissed\"");
  EXPECT_NE(dismissed.find("\"status\":\"dismissed\""), std::string::npos);

  kill(pid_, SIGTERM);
  int status = 0;
  waitpid(pid_, &status, 0);
  pid_ = -1;
  EXPECT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0);
  EXPECT_FALSE(fs::exists(dir_ / "server.json"));
}

}  // namespace
}  // namespace citymesh::server
