// The citymesh HTTP application: routing, authentication, and the handlers of every endpoint of
// api/README.md, on plain Request/Response values (server/http/message.h), so the whole API can
// be driven in-process by tests and fuzzers.
#pragma once

#include <array>
#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <string>

#include "server/app/auth.h"
#include "server/app/comparisons.h"
#include "server/app/datasets.h"
#include "server/app/scheduler.h"
#include "server/http/message.h"
#include "server/store/blob.h"
#include "server/store/db.h"

namespace citymesh::server {

struct ServerConfig {
  int lease_seconds = 30;
  int max_attempts = 3;
  int backoff_cap_seconds = 60;
  bool enable_test_stages = false;
  int64_t max_body_bytes = int64_t{64} << 20;      // buffered (JSON) request bodies
  int64_t max_file_bytes = int64_t{64} << 30;      // one dataset file or task output
  int64_t max_archive_bytes = int64_t{256} << 30;  // one archive upload
  int64_t max_header_bytes = 16 * 1024;
  // Per-tenant quotas; 0 = unlimited. Bytes of dataset files stored (complete or partial), and
  // jobs accepted or running at once.
  int64_t tenant_max_bytes = 0;
  int tenant_max_active_jobs = 0;
  int header_timeout_seconds = 30;
  int idle_timeout_seconds = 60;
  int body_timeout_seconds = 60;
  int io_threads = 0;  // 0: one per core (at least 2)
  std::string version = "0.1.0";
  // The built web console (server/app/web.h FindWebDir); empty: found next to the executable.
  std::string web_dir;
};

// Reads a --config JSON file: {"lease_seconds", "max_attempts", "backoff_cap_seconds",
// "limits": {"max_body_bytes", "max_file_bytes", "max_archive_bytes", "max_header_bytes",
// "header_timeout_seconds", "idle_timeout_seconds", "body_timeout_seconds", "tenant_max_bytes",
// "tenant_max_active_jobs"}, "io_threads"}.
// Unknown keys are refused, naming them.
absl::Status LoadConfigFile(const std::string& path, ServerConfig& config);

class Metrics {
 public:
  void Observe(const std::string& method, int status, double seconds);
  std::string Render(const Scheduler::Gauges& gauges) const;

 private:
  static constexpr std::array<double, 12> kBuckets = {0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025,
                                                      0.05,   0.1,   0.25,   0.5,   1,    5};
  mutable std::mutex mutex_;
  std::map<std::pair<std::string, int>, int64_t> requests_;
  std::array<int64_t, kBuckets.size() + 1> bucket_counts_{};
  double seconds_sum_ = 0;
  int64_t seconds_count_ = 0;
};

class App : public HttpApplication {
 public:
  // `data_dir` must exist; opens (and migrates) the store inside it, reconciles partial uploads
  // and re-queues tasks whose lease expired while the server was down.
  static absl::StatusOr<std::unique_ptr<App>> Open(const std::filesystem::path& data_dir,
                                                   ServerConfig config,
                                                   SchedulerOptions scheduler_options = {});

  Plan PlanFor(const Request& head) override;
  Response Handle(Request& request) override;
  Opened OpenSink(const Request& head) override;
  void Observe(const Request& request, int status, double seconds) override;

  Store& store() { return *store_; }
  Scheduler& scheduler() { return *scheduler_; }
  Datasets& datasets() { return *datasets_; }
  const BlobLayout& layout() const { return layout_; }
  const ServerConfig& config() const { return config_; }

 private:
  App(const std::filesystem::path& data_dir, ServerConfig config)
      : layout_(data_dir), config_(std::move(config)) {}

  absl::StatusOr<Response> Route(Request& request);
  absl::StatusOr<Principal> RequireUser(const Request& request);
  absl::StatusOr<Principal> RequireWorker(const Request& request);
  absl::StatusOr<Response> ServeBlob(const Request& request, const BlobRef& blob,
                                     const std::string& content_type, bool cors);

  BlobLayout layout_;
  ServerConfig config_;
  std::unique_ptr<Store> store_;
  std::unique_ptr<Authenticator> auth_;
  std::unique_ptr<Scheduler> scheduler_;
  std::unique_ptr<Datasets> datasets_;
  std::unique_ptr<Comparisons> comparisons_;
  Metrics metrics_;
  std::filesystem::path web_dir_;  // the built console; empty when none was found
};

}  // namespace citymesh::server
