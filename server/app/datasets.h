// Datasets: a survey block manifest and the files it references, uploaded file by file in
// resumable chunks (PUT with Content-Range, HEAD for the stored offset) or as one archive.
// A partial upload lives in parts/<hash>.part; its durable length is recorded after every
// request (and reconciled with the file at start-up), so an upload cut by a dropped connection
// or kill -9 resumes where the bytes on disk end.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>

#include "absl/status/statusor.h"
#include "api/sha256.h"
#include "nlohmann/json.hpp"
#include "server/app/archive.h"
#include "server/app/scheduler.h"
#include "server/http/message.h"
#include "server/store/blob.h"
#include "server/store/db.h"

namespace citymesh::server {

struct DatasetLimits {
  int64_t max_file_bytes = int64_t{64} << 30;
  int64_t max_archive_bytes = int64_t{256} << 30;
  int64_t tenant_max_bytes = 0;  // dataset bytes stored per tenant; 0 = unlimited
};

struct UploadOffset {
  int64_t stored_bytes = 0;
  bool complete = false;
  std::optional<int64_t> size;
};

class Datasets {
 public:
  Datasets(Store& store, const BlobLayout& layout, DatasetLimits limits);
  ~Datasets();

  absl::StatusOr<nlohmann::json> Create(const std::string& tenant, const std::string& body);
  absl::StatusOr<nlohmann::json> Get(const std::string& tenant, const std::string& id);
  absl::StatusOr<nlohmann::json> List(const std::string& tenant, int64_t limit, int64_t offset,
                                      int64_t* total);
  absl::StatusOr<BlobRef> Manifest(const std::string& tenant, const std::string& id);
  absl::Status Delete(const std::string& tenant, const std::string& id);
  absl::StatusOr<nlohmann::json> Commit(const std::string& tenant, const std::string& id);
  absl::StatusOr<UploadOffset> Offset(const std::string& tenant, const std::string& id,
                                      const std::string& path);

  // PUT /v1/datasets/{id}/files/{path}: a sink for the body, after checking the head
  // (Content-Range, X-Content-SHA256, the file is expected, the offset fits).
  absl::StatusOr<std::unique_ptr<BodySink>> OpenFileUpload(const std::string& tenant,
                                                           const std::string& id,
                                                           const std::string& path,
                                                           const Request& head);
  // POST /v1/datasets/{id}/archive.
  absl::StatusOr<std::unique_ptr<BodySink>> OpenArchiveUpload(const std::string& tenant,
                                                              const std::string& id,
                                                              const Request& head);

  // Bytes read back from disk to hash a file at its completion (uploads resumed after a
  // restart, or whose chunk hash was not kept); `/metrics` citymesh_upload_rehashed_bytes_total.
  int64_t rehashed_bytes() const { return rehashed_bytes_.load(); }

  // Start-up: sets every partial file's stored_bytes to the length of its .part file (the bytes
  // that reached the disk), and clears tmp/.
  absl::Status Reconcile();

 private:
  friend class FileUploadSink;
  friend class ArchiveUploadSink;

  absl::StatusOr<nlohmann::json> Render(Conn& c, const std::string& id, bool with_files);
  // Dataset bytes the tenant stores (complete files and partial uploads), for the quota.
  static int64_t TenantBytes(Conn& c, const std::string& tenant);
  absl::Status CheckOwned(Conn& c, const std::string& tenant, const std::string& id,
                          std::string* status = nullptr);
  // Per-file upload locks, so two requests never append to the same .part at once. A second
  // request waits (the first may be a connection that is being torn down).
  bool LockFile(const std::string& key, std::chrono::milliseconds wait);
  void UnlockFile(const std::string& key);
  nlohmann::json FileJson(const std::string& id, const std::string& path);
  Response ArchiveFinish(const std::string& id, const std::filesystem::path& archive);

  // The hash of a partial file as far as it is stored, kept between its chunk requests so the
  // request that completes it need not read the whole file back (the console sends 8 MiB
  // chunks). Only in memory: after a restart, or once kMaxPartialHashes are kept, the file is
  // hashed from disk at the end as before.
  static constexpr size_t kMaxPartialHashes = 256;
  struct PartialHash {
    int64_t offset = 0;  // the bytes it covers: [0, offset)
    uint64_t sequence = 0;
    std::unique_ptr<api::Sha256> hasher;
  };
  std::unique_ptr<api::Sha256> TakePartialHash(const std::string& key, int64_t offset);
  void KeepPartialHash(const std::string& key, int64_t offset,
                       std::unique_ptr<api::Sha256> hasher);

  Store& store_;
  const BlobLayout& layout_;
  DatasetLimits limits_;
  std::mutex hashes_mutex_;
  std::map<std::string, PartialHash> partial_hashes_;
  uint64_t partial_hash_sequence_ = 0;
  std::atomic<int64_t> rehashed_bytes_{0};
  std::mutex locks_mutex_;
  std::condition_variable locks_cv_;
  std::set<std::string> locked_files_;
};

}  // namespace citymesh::server
