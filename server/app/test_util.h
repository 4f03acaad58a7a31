// In-process test harness: an App on a temporary data directory with a controllable clock,
// tokens for two tenants and a worker, and helpers that drive requests through ServeInProcess.
#pragma once

#include <gtest/gtest.h>

#include <atomic>
#include <filesystem>
#include <map>
#include <memory>
#include <string>

#include "nlohmann/json.hpp"
#include "server/app/router.h"
#include "server/store/blob.h"

namespace citymesh::server::testing {

struct Reply {
  int status = 0;
  std::string body;
  std::string content_type;
  Response raw;
  nlohmann::json json() const { return nlohmann::json::parse(body, nullptr, false); }
  std::string header(const std::string& name) const {
    const std::string* value = raw.FindHeader(name);
    return value ? *value : "";
  }
  // The body a file response would send.
  std::string file_bytes() const {
    if (!raw.file) return body;
    auto all = ReadFileToString(raw.file->path);
    return all.ok() ? all->substr(raw.file->offset, raw.file->length) : "";
  }
};

class Harness {
 public:
  static ServerConfig WithTestStages() {
    ServerConfig config;
    config.enable_test_stages = true;
    return config;
  }
  explicit Harness(ServerConfig config = WithTestStages()) {
    dir_ = std::filesystem::temp_directory_path() / ("citymesh-app-" + RandomHex(6));
    std::filesystem::create_directories(dir_);
    Open(config);
  }
  ~Harness() {
    app_.reset();
    std::error_code ec;
    std::filesystem::remove_all(dir_, ec);
  }

  void Open(ServerConfig config) {
    app_.reset();
    config_ = config;
    SchedulerOptions options;
    options.now_ms = [this] { return now_ms_.load(); };
    auto app = App::Open(dir_, config, options);
    ASSERT_TRUE(app.ok()) << app.status();
    app_ = std::move(*app);
    if (user_.empty()) {
      user_ = *CreateToken(app_->store(), "acme", TokenKind::kUser);
      other_ = *CreateToken(app_->store(), "globex", TokenKind::kUser);
      worker_ = *CreateToken(app_->store(), "acme", TokenKind::kWorker);
    }
  }
  // Simulates a restart of the server on the same data directory.
  void Reopen() { Open(config_); }

  Reply Call(const std::string& method, const std::string& target, const std::string& body = "",
             std::map<std::string, std::string> headers = {}, const std::string* token = nullptr) {
    Request request;
    request.method = method;
    request.target = target;
    request.body = body;
    std::string bearer = token ? *token : user_;
    if (!bearer.empty()) headers["authorization"] = "Bearer " + bearer;
    request.headers = std::move(headers);
    Reply reply;
    reply.raw = ServeInProcess(*app_, std::move(request), 4096);
    reply.status = reply.raw.status;
    reply.body = reply.raw.body;
    reply.content_type = reply.raw.content_type;
    return reply;
  }
  Reply Json(const std::string& method, const std::string& target, const nlohmann::json& body,
             const std::string* token = nullptr) {
    return Call(method, target, body.dump(), {{"content-type", "application/json"}}, token);
  }
  Reply Worker(const std::string& method, const std::string& target, const nlohmann::json& body) {
    return Json(method, target, body, &worker_);
  }

  // A two-image block; image a.jpg declares its sha256.
  static std::string ImageA() { return std::string(10000, 'a'); }
  static std::string ImageB() { return std::string(5000, 'b'); }
  static nlohmann::json Block() {
    nlohmann::json pose = {{"center_sigma_m", {0.1, 0.1, 0.1}},
                           {"world_from_cam", {{1, 0, 0}, {0, -1, 0}, {0, 0, -1}}},
                           {"rotation_sigma_deg", 1.0},
                           {"time", "2016-11-07T02:31:05.120Z"}};
    nlohmann::json a = pose, b = pose;
    a["file"] = "images/a.jpg";
    a["sensor"] = "cam";
    a["center"] = {0, 0, 10};
    a["sha256"] = Sha256Hex(ImageA());
    b["file"] = "images/b.jpg";
    b["sensor"] = "cam";
    b["center"] = {1, 0, 10};
    return {{"format", "citymesh-block/1"},
            {"name", "test"},
            {"crs", "LOCAL"},
            {"sensors",
             {{{"id", "cam"}, {"platform", "aerial"}, {"width", 100}, {"height", 100},
               {"fx", 100.0}, {"fy", 100.0}, {"cx", 50.0}, {"cy", 50.0}, {"k1", 0}, {"k2", 0},
               {"k3", 0}, {"p1", 0}, {"p2", 0}}}},
            {"images", {a, b}},
            {"gcps", nlohmann::json::array()}};
  }
  std::string CreateDataset() {
    Reply r = Json("POST", "/v1/datasets", Block());
    EXPECT_EQ(r.status, 201) << r.body;
    return r.json()["id"];
  }
  std::string ReadyDataset() {
    std::string id = CreateDataset();
    EXPECT_EQ(Call("PUT", "/v1/datasets/" + id + "/files/images/a.jpg", ImageA()).status, 200);
    EXPECT_EQ(Call("PUT", "/v1/datasets/" + id + "/files/images/b.jpg", ImageB()).status, 200);
    EXPECT_EQ(Call("POST", "/v1/datasets/" + id + "/commit").status, 200);
    return id;
  }
  std::string Submit(const nlohmann::json& options) {
    std::string dataset = ReadyDataset();
    Reply r = Json("POST", "/processes/reconstruct/execution",
                   {{"dataset", dataset}, {"options", options}});
    EXPECT_EQ(r.status, 201) << r.body;
    return r.json()["jobID"];
  }
  nlohmann::json Lease() {
    Reply r = Worker("POST", "/v1/worker/lease", {{"worker", "test:1"}});
    if (r.status == 204) return nullptr;
    EXPECT_EQ(r.status, 200) << r.body;
    return r.json()["task"];
  }
  nlohmann::json Status(const std::string& job) { return Call("GET", "/jobs/" + job).json(); }

  App& app() { return *app_; }
  const std::filesystem::path& dir() const { return dir_; }
  void Advance(int64_t ms) { now_ms_ += ms; }
  const std::string& user() const { return user_; }
  const std::string& other() const { return other_; }
  const std::string& worker() const { return worker_; }

 private:
  std::filesystem::path dir_;
  ServerConfig config_;
  std::unique_ptr<App> app_;
  std::atomic<int64_t> now_ms_{1'800'000'000'000};
  std::string user_, other_, worker_;
};

}  // namespace citymesh::server::testing
