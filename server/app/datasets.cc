#include "server/app/datasets.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <condition_variable>
#include <map>
#include <mutex>
#include <vector>

#include "absl/strings/numbers.h"
#include "api/block.h"
#include "api/problem.h"
#include "server/app/common.h"
#include "server/app/upload_pipeline.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace fs = std::filesystem;

namespace {
constexpr char kManifestFile[] = "block.json";

absl::Status DatasetNotFound(const std::string& id) {
  return HttpError(404, "not-found", Cat("no dataset '", id, "'"), "id");
}

// "bytes START-END/TOTAL" (TOTAL may be "*").
struct ContentRange {
  int64_t start = 0, end = 0;
  std::optional<int64_t> total;
};
absl::StatusOr<ContentRange> ParseContentRange(const std::string& header) {
  auto bad = [&] {
    return HttpError(400, "invalid-content-range",
                     Cat("Content-Range must be 'bytes START-END/TOTAL'; got '", header, "'"),
                     "Content-Range");
  };
  if (header.rfind("bytes ", 0) != 0) return bad();
  std::string rest = header.substr(6);
  size_t dash = rest.find('-'), slash = rest.find('/');
  if (dash == std::string::npos || slash == std::string::npos || dash > slash) return bad();
  ContentRange range;
  if (!absl::SimpleAtoi(rest.substr(0, dash), &range.start) ||
      !absl::SimpleAtoi(rest.substr(dash + 1, slash - dash - 1), &range.end)) {
    return bad();
  }
  std::string total = rest.substr(slash + 1);
  if (total != "*") {
    int64_t t = 0;
    if (!absl::SimpleAtoi(total, &t) || t < 0) return bad();
    range.total = t;
  }
  if (range.start < 0 || range.end < range.start || (range.total && range.end >= *range.total)) {
    return bad();
  }
  return range;
}

absl::Status FsyncFd(int fd, const fs::path& path) {
  if (::fdatasync(fd) != 0) return FileError("fdatasync", path, errno);
  return absl::OkStatus();
}

}  // namespace

Datasets::Datasets(Store& store, const BlobLayout& layout, DatasetLimits limits)
    : store_(store), layout_(layout), limits_(limits) {}
Datasets::~Datasets() = default;

std::unique_ptr<api::Sha256> Datasets::TakePartialHash(const std::string& key, int64_t offset) {
  std::lock_guard lock(hashes_mutex_);
  auto it = partial_hashes_.find(key);
  if (it == partial_hashes_.end()) return nullptr;
  std::unique_ptr<api::Sha256> hasher =
      it->second.offset == offset ? std::move(it->second.hasher) : nullptr;
  partial_hashes_.erase(it);
  return hasher;
}

void Datasets::KeepPartialHash(const std::string& key, int64_t offset,
                               std::unique_ptr<api::Sha256> hasher) {
  std::lock_guard lock(hashes_mutex_);
  if (partial_hashes_.size() >= kMaxPartialHashes && partial_hashes_.count(key) == 0) {
    // The oldest goes: likely an upload that was abandoned.
    auto oldest = std::min_element(partial_hashes_.begin(), partial_hashes_.end(),
                                   [](const auto& a, const auto& b) {
                                     return a.second.sequence < b.second.sequence;
                                   });
    partial_hashes_.erase(oldest);
  }
  partial_hashes_[key] = {offset, ++partial_hash_sequence_, std::move(hasher)};
}

bool Datasets::LockFile(const std::string& key, std::chrono::milliseconds wait) {
  std::unique_lock lock(locks_mutex_);
  if (!locks_cv_.wait_for(lock, wait, [&] { return locked_files_.count(key) == 0; })) {
    return false;
  }
  locked_files_.insert(key);
  return true;
}

void Datasets::UnlockFile(const std::string& key) {
  {
    std::lock_guard lock(locks_mutex_);
    locked_files_.erase(key);
  }
  locks_cv_.notify_all();
}

absl::Status Datasets::CheckOwned(Conn& c, const std::string& tenant, const std::string& id,
                                  std::string* status) {
  auto s =
      c.Prepare("SELECT status FROM datasets WHERE id = ? AND tenant_id = ?").BindAll(id, tenant);
  if (!s.Step()) return DatasetNotFound(id);
  if (status != nullptr) *status = s.Text(0);
  return absl::OkStatus();
}

absl::StatusOr<nlohmann::json> Datasets::Render(Conn& c, const std::string& id, bool with_files) {
  auto s = c.Prepare("SELECT name, status, created_ms, updated_ms FROM datasets WHERE id = ?")
               .BindAll(id);
  if (!s.Step()) return DatasetNotFound(id);
  nlohmann::json dataset = {{"id", id},
                            {"name", s.Text(0)},
                            {"status", s.Text(1)},
                            {"created", Rfc3339(s.Int(2))},
                            {"updated", Rfc3339(s.Int(3))}};
  nlohmann::json files = nlohmann::json::array();
  int64_t total = 0, complete = 0, stored = 0;
  auto f = c.Prepare(
                "SELECT path, COALESCE(sha256, expected_sha256), stored_bytes, size, complete "
                "FROM files WHERE dataset_id = ? ORDER BY path")
               .BindAll(id);
  while (f.Step()) {
    ++total;
    complete += f.Int(4);
    stored += f.Int(2);
    if (with_files) {
      files.push_back(
          {{"path", f.Text(0)},
           {"sha256", f.IsNull(1) ? nlohmann::json(nullptr) : nlohmann::json(f.Text(1))},
           {"stored_bytes", f.Int(2)},
           {"size", f.IsNull(3) ? nlohmann::json(nullptr) : nlohmann::json(f.Int(3))},
           {"complete", f.Int(4) == 1}});
    }
  }
  if (with_files) dataset["files"] = std::move(files);
  dataset["files_total"] = total;
  dataset["files_complete"] = complete;
  dataset["stored_bytes"] = stored;
  std::string self = "/v1/datasets/" + id;
  dataset["links"] = {
      {{"href", self}, {"rel", "self"}, {"type", "application/json"}},
      {{"href", self + "/manifest"}, {"rel", "manifest"}, {"type", "application/json"}},
      {{"href", self + "/commit"}, {"rel", "commit"}},
  };
  return dataset;
}

absl::StatusOr<nlohmann::json> Datasets::Create(const std::string& tenant,
                                                const std::string& body) {
  auto json = ParseJsonBody(body);
  if (!json.ok()) return json.status();
  auto block = api::ParseBlock(*json);
  if (!block.ok()) {
    std::string field = api::FieldOf(block.status());
    return HttpError(400, "invalid-manifest", std::string(block.status().message()), field);
  }
  struct Expected {
    std::optional<std::string> sha256;
    std::optional<int64_t> size;
  };
  std::map<std::string, Expected> files;
  for (const std::string& path : api::BlockFiles(*block)) files[path] = {};
  for (size_t i = 0; i < block->images.size(); ++i) {
    const api::Image& image = block->images[i];
    if (image.sha256) {
      std::string sha = *image.sha256;
      std::transform(sha.begin(), sha.end(), sha.begin(), ::tolower);
      files[image.file].sha256 = sha;
    }
    const auto& raw = (*json)["images"][i];
    if (raw.is_object() && raw.contains("size") && raw["size"].is_number_integer()) {
      files[image.file].size = raw["size"].get<int64_t>();
    }
  }
  for (const auto& [path, expected] : files) {
    if (absl::Status safe = CheckSafeRelativePath(path); !safe.ok()) {
      return HttpError(400, "invalid-manifest", Cat("file path: ", safe.message()), path);
    }
    if (path == kManifestFile) {
      return HttpError(400, "invalid-manifest",
                       "a block may not reference a file named block.json (that name holds the "
                       "manifest itself)",
                       path);
    }
  }
  std::string id = NewId("ds_");
  // The manifest file is durable before the row that lists it.
  fs::path manifest_path = layout_.DatasetFile(id, kManifestFile);
  if (absl::Status w = WriteFileAtomically(manifest_path, body); !w.ok()) return w;
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    int64_t now = NowMs();
    c.Prepare(
         "INSERT INTO datasets (id, tenant_id, name, status, created_ms, updated_ms) VALUES (?, "
         "?, ?, 'uploading', ?, ?)")
        .BindAll(id, tenant, block->name, now, now)
        .Run();
    c.Prepare(
         "INSERT INTO files (dataset_id, path, expected_sha256, size, stored_bytes, complete, "
         "sha256) VALUES (?, ?, ?, ?, ?, 1, ?)")
        .BindAll(id, kManifestFile, Sha256Hex(body), static_cast<int64_t>(body.size()),
                 static_cast<int64_t>(body.size()), Sha256Hex(body))
        .Run();
    for (const auto& [path, expected] : files) {
      c.Prepare("INSERT INTO files (dataset_id, path, expected_sha256, size) VALUES (?, ?, ?, ?)")
          .BindAll(id, path, expected.sha256, expected.size)
          .Run();
    }
    return absl::OkStatus();
  });
  if (!written.ok()) {
    std::error_code ec;
    fs::remove_all(layout_.DatasetDir(id), ec);
    return written;
  }
  nlohmann::json out;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    auto rendered = Render(c, id, true);
    if (!rendered.ok()) return rendered.status();
    out = std::move(*rendered);
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return out;
}

absl::StatusOr<nlohmann::json> Datasets::Get(const std::string& tenant, const std::string& id) {
  nlohmann::json out;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    if (absl::Status owned = CheckOwned(c, tenant, id); !owned.ok()) return owned;
    auto rendered = Render(c, id, true);
    if (!rendered.ok()) return rendered.status();
    out = std::move(*rendered);
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return out;
}

absl::StatusOr<nlohmann::json> Datasets::List(const std::string& tenant, int64_t limit,
                                              int64_t offset, int64_t* total) {
  nlohmann::json items = nlohmann::json::array();
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    auto count = c.Prepare("SELECT count(*) FROM datasets WHERE tenant_id = ?").BindAll(tenant);
    *total = count.Step() ? count.Int(0) : 0;
    std::vector<std::string> ids;
    {
      auto s = c.Prepare(
                    "SELECT id FROM datasets WHERE tenant_id = ? ORDER BY created_ms DESC, id "
                    "LIMIT ? OFFSET ?")
                   .BindAll(tenant, limit, offset);
      while (s.Step()) ids.push_back(s.Text(0));
    }
    for (const auto& id : ids) {
      auto rendered = Render(c, id, false);
      if (!rendered.ok()) return rendered.status();
      items.push_back(std::move(*rendered));
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return items;
}

absl::StatusOr<BlobRef> Datasets::Manifest(const std::string& tenant, const std::string& id) {
  BlobRef ref;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    if (absl::Status owned = CheckOwned(c, tenant, id); !owned.ok()) return owned;
    auto s = c.Prepare("SELECT sha256, size FROM files WHERE dataset_id = ? AND path = ?")
                 .BindAll(id, kManifestFile);
    if (!s.Step()) return DatasetNotFound(id);
    ref.sha256 = s.Text(0);
    ref.size = s.Int(1);
    ref.path = layout_.DatasetFile(id, kManifestFile);
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return ref;
}

absl::Status Datasets::Delete(const std::string& tenant, const std::string& id) {
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    if (absl::Status owned = CheckOwned(c, tenant, id); !owned.ok()) return owned;
    auto busy = c.Prepare(
                     "SELECT id FROM jobs WHERE dataset_id = ? AND status IN ('accepted', "
                     "'running') LIMIT 1")
                    .BindAll(id);
    if (busy.Step()) {
      return HttpError(409, "dataset-in-use",
                       Cat("job '", busy.Text(0),
                           "' of this dataset is still running; cancel it "
                           "first"),
                       "id");
    }
    c.Prepare("DELETE FROM datasets WHERE id = ?").BindAll(id).Run();
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  // The rows are gone, so nothing points at the files any more.
  std::error_code ec;
  fs::remove_all(layout_.DatasetDir(id), ec);
  return absl::OkStatus();
}

absl::StatusOr<nlohmann::json> Datasets::Commit(const std::string& tenant, const std::string& id) {
  nlohmann::json out;
  absl::Status written = store_.Write([&](Conn& c) -> absl::Status {
    if (absl::Status owned = CheckOwned(c, tenant, id); !owned.ok()) return owned;
    std::vector<std::string> missing;
    {
      auto s =
          c.Prepare("SELECT path FROM files WHERE dataset_id = ? AND complete = 0 ORDER BY path")
              .BindAll(id);
      while (s.Step()) missing.push_back(s.Text(0));
    }
    if (!missing.empty()) {
      std::string list;
      for (size_t i = 0; i < missing.size() && i < 5; ++i) list += (i ? ", " : "") + missing[i];
      absl::Status status =
          HttpError(409, "dataset-incomplete",
                    Cat(missing.size(), " file", missing.size() == 1 ? " is" : "s are",
                        " not uploaded yet: ", list, missing.size() > 5 ? ", ..." : ""),
                    missing.front());
      return api::WithExtra(status, {{"missing", missing}});
    }
    c.Prepare("UPDATE datasets SET status = 'ready', updated_ms = ? WHERE id = ?")
        .BindAll(NowMs(), id)
        .Run();
    auto rendered = Render(c, id, true);
    if (!rendered.ok()) return rendered.status();
    out = std::move(*rendered);
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  return out;
}

absl::StatusOr<UploadOffset> Datasets::Offset(const std::string& tenant, const std::string& id,
                                              const std::string& path) {
  UploadOffset offset;
  absl::Status read = store_.Read([&](Conn& c) -> absl::Status {
    if (absl::Status owned = CheckOwned(c, tenant, id); !owned.ok()) return owned;
    auto s = c.Prepare(
                  "SELECT stored_bytes, complete, size FROM files WHERE dataset_id = ? AND path "
                  "= ?")
                 .BindAll(id, path);
    if (!s.Step()) {
      return HttpError(404, "unknown-file",
                       Cat("'", path, "' is not a file of this dataset's manifest"), path);
    }
    offset.stored_bytes = s.Int(0);
    offset.complete = s.Int(1) == 1;
    offset.size = s.OptInt(2);
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return offset;
}

nlohmann::json Datasets::FileJson(const std::string& id, const std::string& path) {
  nlohmann::json out;
  store_
      .Read([&](Conn& c) {
        auto f = c.Prepare(
                      "SELECT COALESCE(sha256, expected_sha256), stored_bytes, size, complete "
                      "FROM files WHERE dataset_id = ? AND path = ?")
                     .BindAll(id, path);
        if (f.Step()) {
          out = {{"path", path},
                 {"sha256", f.IsNull(0) ? nlohmann::json(nullptr) : nlohmann::json(f.Text(0))},
                 {"stored_bytes", f.Int(1)},
                 {"size", f.IsNull(2) ? nlohmann::json(nullptr) : nlohmann::json(f.Int(2))},
                 {"complete", f.Int(3) == 1}};
        }
        return absl::OkStatus();
      })
      .IgnoreError();
  return out;
}

// ---- file upload
// ----------------------------------------------------------------------------------

class FileUploadSink : public BodySink {
 public:
  FileUploadSink(Datasets& owner, std::string id, std::string path, std::string lock_key)
      : owner_(owner), id_(std::move(id)), path_(std::move(path)), lock_key_(std::move(lock_key)) {}
  ~FileUploadSink() override {
    if (!ended_) Abort();
  }

  // Set up by Datasets::OpenFileUpload.
  bool discard = false;  // the file is already complete: a resend is a no-op
  int fd = -1;
  int64_t stored = 0;                  // durable bytes before this request
  int64_t skip = 0;                    // leading body bytes already stored
  std::optional<int64_t> total;        // the file's full size when known
  std::optional<int64_t> body_length;  // the bytes this request promises
  bool whole_file = false;             // no Content-Range: the body is the file
  std::optional<std::string> expected_sha256;
  bool expected_from_header = false;  // expected_sha256 came from X-Content-SHA256
  int64_t quota_end = INT64_MAX;      // the tenant's byte quota ends at this file offset

  absl::Status Write(const char* data, size_t size) override {
    received_ += static_cast<int64_t>(size);
    if (discard) return absl::OkStatus();
    if (skip > 0) {
      size_t skipped = static_cast<size_t>(std::min<int64_t>(skip, size));
      skip -= skipped;
      data += skipped;
      size -= skipped;
    }
    if (size == 0) return absl::OkStatus();
    int64_t end = stored + accepted_ + static_cast<int64_t>(size);
    if (total && end > *total) {
      return HttpError(400, "body-too-long",
                       Cat("the body runs past the file's size of ", *total, " bytes"), path_);
    }
    if (end > quota_end) {
      return HttpError(413, "quota-exceeded",
                       Cat("the tenant's storage quota of ", owner_.limits_.tenant_max_bytes,
                           " bytes is used up; the bytes before offset ", quota_end,
                           " are kept: delete a dataset or ask for a larger quota, then resume"),
                       path_);
    }
    if (end > owner_.limits_.max_file_bytes) {
      return HttpError(
          413, "file-too-large",
          Cat("the file exceeds the per-file limit of ", owner_.limits_.max_file_bytes, " bytes"),
          path_);
    }
    if (absl::Status added = pipeline_->Add(data, size); !added.ok()) return added;
    accepted_ += static_cast<int64_t>(size);
    return absl::OkStatus();
  }

  // After Datasets::OpenFileUpload has opened and truncated `fd`. `hasher` covers the `stored`
  // bytes (new for an empty file, kept from the previous chunk), or is null: then the file is
  // hashed from disk when it completes.
  void StartWriting(std::unique_ptr<api::Sha256> hasher) {
    hash_from_start_ = hasher != nullptr;
    pipeline_ = std::make_unique<UploadPipeline>(fd, PartPath(), stored, std::move(hasher));
  }

  Response Finish() override {
    ended_ = true;
    if (discard) {
      Release();
      return JsonResponse(200, owner_.FileJson(id_, path_));
    }
    if (body_length && received_ != *body_length) {
      absl::Status kept = Persist();
      Release();
      if (!kept.ok()) return ProblemResponse(kept);
      return ProblemResponse(HttpError(
          400, "body-length-mismatch",
          Cat("the body has ", received_, " bytes but Content-Range announced ", *body_length),
          path_));
    }
    if (absl::Status drained = pipeline_->Drain(); !drained.ok()) {
      Persist().IgnoreError();  // what was written before the error stays stored
      Release();
      return ProblemResponse(drained);
    }
    int64_t now_stored = stored + pipeline_->written();
    bool complete = whole_file ? true : (total && now_stored == *total);
    if (!complete) {
      absl::Status kept = Persist();
      Release();
      if (!kept.ok()) return ProblemResponse(kept);
      return JsonResponse(200, owner_.FileJson(id_, path_));
    }
    Response response = Complete(now_stored);
    Release();
    return response;
  }

  void Abort() override {
    ended_ = true;
    if (!discard) Persist().IgnoreError();
    Release();
  }

 private:
  fs::path PartPath() const { return owner_.layout_.DatasetPart(id_, path_); }

  // Makes the received bytes durable, then records their length.
  absl::Status Persist() {
    if (fd < 0 || pipeline_ == nullptr) return absl::OkStatus();
    pipeline_->Drain().IgnoreError();  // the bytes before a write error still count
    if (absl::Status synced = FsyncFd(fd, PartPath()); !synced.ok()) return synced;
    int64_t now_stored = stored + pipeline_->written();
    absl::Status recorded = owner_.store_.Write([&](Conn& c) {
      c.Prepare(
           "UPDATE files SET stored_bytes = ? WHERE dataset_id = ? AND path = ? AND complete = 0")
          .BindAll(now_stored, id_, path_)
          .Run();
      return absl::OkStatus();
    });
    // Still under the file's lock, so the next chunk finds the hash where it starts.
    if (recorded.ok() && hash_from_start_) {
      if (auto hasher = pipeline_->TakeHasher()) {
        owner_.KeepPartialHash(lock_key_, now_stored, std::move(hasher));
      }
    }
    return recorded;
  }

  Response Complete(int64_t size) {
    if (absl::Status synced = FsyncFd(fd, PartPath()); !synced.ok()) return ProblemResponse(synced);
    std::string sha;
    if (hash_from_start_) {
      sha = pipeline_->FinalHex();
    } else {
      auto hashed = Sha256OfFile(PartPath(), size);
      if (!hashed.ok()) return ProblemResponse(hashed.status());
      sha = *hashed;
      owner_.rehashed_bytes_ += size;
    }
    if (expected_sha256 && sha != *expected_sha256) {
      // The stored bytes are wrong somewhere; keeping them would only make the next resume
      // produce the same wrong file.
      ::ftruncate(fd, 0);
      ::close(fd);
      fd = -1;
      std::error_code ec;
      fs::remove(PartPath(), ec);
      owner_.store_
          .Write([&](Conn& c) {
            c.Prepare("UPDATE files SET stored_bytes = 0 WHERE dataset_id = ? AND path = ?")
                .BindAll(id_, path_)
                .Run();
            // A hash that came with a request (not from the manifest) was wrong or the data
            // was: either way the next attempt starts without it.
            if (expected_from_header) {
              c.Prepare("UPDATE files SET header_sha256 = NULL WHERE dataset_id = ? AND path = ?")
                  .BindAll(id_, path_)
                  .Run();
            }
            return absl::OkStatus();
          })
          .IgnoreError();
      return ProblemResponse(
          HttpError(422, "sha256-mismatch",
                    Cat("'", path_, "' has sha256 ", sha, " but ", *expected_sha256,
                        " was expected; the stored part was discarded, upload the file again"),
                    path_));
    }
    ::close(fd);
    fd = -1;
    fs::path final_path = owner_.layout_.DatasetFile(id_, path_);
    if (absl::Status moved = DurableRename(PartPath(), final_path); !moved.ok()) {
      return ProblemResponse(moved);
    }
    absl::Status recorded = owner_.store_.Write([&](Conn& c) {
      c.Prepare(
           "UPDATE files SET stored_bytes = ?, size = ?, sha256 = ?, complete = 1 WHERE "
           "dataset_id = ? AND path = ?")
          .BindAll(size, size, sha, id_, path_)
          .Run();
      c.Prepare("UPDATE datasets SET updated_ms = ? WHERE id = ?").BindAll(NowMs(), id_).Run();
      return absl::OkStatus();
    });
    if (!recorded.ok()) return ProblemResponse(recorded);
    return JsonResponse(200, owner_.FileJson(id_, path_));
  }

  void Release() {
    pipeline_.reset();  // drains and joins the helpers before the file closes
    if (fd >= 0) ::close(fd);
    fd = -1;
    if (!released_) owner_.UnlockFile(lock_key_);
    released_ = true;
  }

  Datasets& owner_;
  std::string id_, path_, lock_key_;
  int64_t accepted_ = 0;  // body bytes handed to the pipeline (written or queued)
  bool hash_from_start_ = false;  // the pipeline's hasher sees every byte of the file
  int64_t received_ = 0;
  std::unique_ptr<UploadPipeline> pipeline_;
  bool ended_ = false;
  bool released_ = false;
};

absl::StatusOr<std::unique_ptr<BodySink>> Datasets::OpenFileUpload(const std::string& tenant,
                                                                   const std::string& id,
                                                                   const std::string& path,
                                                                   const Request& head) {
  if (absl::Status safe = CheckSafeRelativePath(path); !safe.ok()) {
    return HttpError(400, "invalid-path", std::string(safe.message()), path);
  }
  std::optional<ContentRange> range;
  if (head.HasHeader("content-range")) {
    auto parsed = ParseContentRange(head.Header("content-range"));
    if (!parsed.ok()) return parsed.status();
    range = *parsed;
    int64_t length = range->end - range->start + 1;
    if (head.content_length && static_cast<int64_t>(*head.content_length) != length) {
      return HttpError(400, "invalid-content-range",
                       Cat("Content-Range covers ", length, " bytes but Content-Length is ",
                           *head.content_length),
                       "Content-Range");
    }
  }
  std::optional<std::string> header_sha;
  if (head.HasHeader("x-content-sha256")) {
    std::string sha = head.Header("x-content-sha256");
    std::transform(sha.begin(), sha.end(), sha.begin(), ::tolower);
    if (!IsSha256Hex(sha)) {
      return HttpError(400, "invalid-sha256", "X-Content-SHA256 must be 64 hex digits",
                       "X-Content-SHA256");
    }
    header_sha = sha;
  }

  std::string key = id + "\n" + path;
  if (!LockFile(key, std::chrono::seconds(30))) {
    return HttpError(409, "upload-in-progress",
                     Cat("another upload of '", path, "' is in progress"), path);
  }
  auto sink = std::make_unique<FileUploadSink>(*this, id, path, key);
  std::string dataset_status;
  bool complete = false;
  bool manifest_has_sha = false;
  std::optional<std::string> expected;
  std::optional<int64_t> size;
  absl::Status checked = store_.Read([&](Conn& c) -> absl::Status {
    if (absl::Status owned = CheckOwned(c, tenant, id, &dataset_status); !owned.ok()) return owned;
    auto s = c.Prepare(
                  "SELECT expected_sha256, size, stored_bytes, complete, sha256, header_sha256 "
                  "FROM files WHERE dataset_id = ? AND path = ?")
                 .BindAll(id, path);
    if (!s.Step()) {
      return HttpError(404, "unknown-file",
                       Cat("'", path, "' is not a file of this dataset's manifest"), path);
    }
    expected = s.OptText(0);
    manifest_has_sha = expected.has_value();
    if (!header_sha) header_sha = s.OptText(5);  // announced by an earlier chunk
    size = s.OptInt(1);
    sink->stored = s.Int(2);
    complete = s.Int(3) == 1;
    if (complete) expected = s.OptText(4);
    if (limits_.tenant_max_bytes > 0 && !complete) {
      // This file may grow to the offset where the tenant's quota runs out.
      sink->quota_end =
          sink->stored + std::max<int64_t>(0, limits_.tenant_max_bytes - TenantBytes(c, tenant));
    }
    return absl::OkStatus();
  });
  if (!checked.ok()) return checked;  // the sink's destructor releases the lock

  if (header_sha && expected && *header_sha != *expected) {
    return HttpError(422, "sha256-mismatch",
                     Cat("X-Content-SHA256 ", *header_sha, " disagrees with the manifest's sha256 ",
                         *expected, " for '", path, "'"),
                     path);
  }
  if (complete) {
    sink->discard = true;  // re-sending a finished file is a no-op
    return std::unique_ptr<BodySink>(std::move(sink));
  }
  if (dataset_status != "uploading") {
    return HttpError(409, "dataset-committed", "the dataset is committed; it takes no more data",
                     path);
  }
  std::optional<int64_t> total =
      range
          ? range->total
          : std::optional<int64_t>(
                head.content_length ? std::optional<int64_t>(*head.content_length) : std::nullopt);
  if (size && total && *size != *total) {
    return HttpError(
        400, "size-mismatch",
        Cat("the upload says the file has ", *total, " bytes but the manifest says ", *size), path);
  }
  if (total && *total > sink->quota_end) {
    return HttpError(413, "quota-exceeded",
                     Cat("the file (", *total,
                         " bytes) does not fit into what is left of the "
                         "tenant's storage quota of ",
                         limits_.tenant_max_bytes, " bytes"),
                     path);
  }
  if (total && *total > limits_.max_file_bytes) {
    return HttpError(413, "file-too-large",
                     Cat("the file (", *total, " bytes) exceeds the per-file limit of ",
                         limits_.max_file_bytes, " bytes"),
                     path);
  }
  int64_t start = range ? range->start : 0;
  if (start > sink->stored) {
    absl::Status status =
        HttpError(409, "offset-mismatch",
                  Cat("the chunk starts at byte ", start, " but only ", sink->stored,
                      " bytes are stored; resume from Upload-Offset ", sink->stored),
                  path);
    return api::WithExtra(status, {{"stored_bytes", sink->stored}});
  }
  sink->skip = sink->stored - start;
  sink->total = total ? total : size;
  sink->whole_file = !range;
  if (range) sink->body_length = range->end - range->start + 1;
  sink->expected_sha256 = expected ? expected : header_sha;
  sink->expected_from_header = !manifest_has_sha && header_sha.has_value();
  if (range && sink->stored > range->end + 1) sink->skip = range->end - range->start + 1;

  fs::path part = layout_.DatasetPart(id, path);
  if (absl::Status made = MakeDirs(part.parent_path()); !made.ok()) return made;
  sink->fd = ::open(part.c_str(), O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
  if (sink->fd < 0) return absl::InternalError(Cat("opening ", part.string()));
  // Bytes past the recorded length were never acknowledged; overwrite them.
  if (::ftruncate(sink->fd, sink->stored) != 0) {
    return absl::InternalError(Cat("truncating ", part.string()));
  }
  sink->StartWriting(sink->stored == 0 ? std::make_unique<api::Sha256>()
                                       : TakePartialHash(key, sink->stored));
  if (header_sha && !manifest_has_sha) {
    absl::Status noted = store_.Write([&](Conn& c) {
      c.Prepare("UPDATE files SET header_sha256 = ? WHERE dataset_id = ? AND path = ?")
          .BindAll(*header_sha, id, path)
          .Run();
      return absl::OkStatus();
    });
    if (!noted.ok()) return noted;
  }
  return std::unique_ptr<BodySink>(std::move(sink));
}

// ---- archive upload
// -------------------------------------------------------------------------------

class ArchiveUploadSink : public BodySink {
 public:
  ArchiveUploadSink(Datasets& owner, std::string id, fs::path tmp, int fd)
      : owner_(owner), id_(std::move(id)), tmp_(std::move(tmp)), fd_(fd) {}
  ~ArchiveUploadSink() override { Cleanup(); }

  absl::Status Write(const char* data, size_t size) override {
    total_ += static_cast<int64_t>(size);
    if (total_ > owner_.limits_.max_archive_bytes) {
      return HttpError(
          413, "archive-too-large",
          Cat("the archive exceeds the limit of ", owner_.limits_.max_archive_bytes, " bytes"), "");
    }
    size_t done = 0;
    while (done < size) {
      ssize_t n = ::write(fd_, data + done, size - done);
      if (n < 0) {
        if (errno == EINTR) continue;
        return FileError("writing", tmp_, errno);
      }
      done += n;
    }
    return absl::OkStatus();
  }
  Response Finish() override {
    ::close(fd_);
    fd_ = -1;
    Response response = owner_.ArchiveFinish(id_, tmp_);
    Cleanup();
    return response;
  }
  void Abort() override { Cleanup(); }

 private:
  void Cleanup() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
    std::error_code ec;
    fs::remove(tmp_, ec);
  }
  Datasets& owner_;
  std::string id_;
  fs::path tmp_;
  int fd_;
  int64_t total_ = 0;
};

absl::StatusOr<std::unique_ptr<BodySink>> Datasets::OpenArchiveUpload(const std::string& tenant,
                                                                      const std::string& id,
                                                                      const Request& head) {
  std::string status;
  absl::Status checked =
      store_.Read([&](Conn& c) -> absl::Status { return CheckOwned(c, tenant, id, &status); });
  if (!checked.ok()) return checked;
  if (status != "uploading") {
    return HttpError(409, "dataset-committed", "the dataset is committed; it takes no more data",
                     "id");
  }
  if (head.content_length &&
      static_cast<int64_t>(*head.content_length) > limits_.max_archive_bytes) {
    return HttpError(413, "archive-too-large",
                     Cat("the archive exceeds the limit of ", limits_.max_archive_bytes, " bytes"),
                     "");
  }
  if (absl::Status made = MakeDirs(layout_.TmpDir()); !made.ok()) return made;
  fs::path tmp = layout_.TmpDir() / Cat("archive-", RandomHex(8), ".upload");
  int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
  if (fd < 0) return absl::InternalError(Cat("creating ", tmp.string()));
  return std::unique_ptr<BodySink>(std::make_unique<ArchiveUploadSink>(*this, id, tmp, fd));
}

Response Datasets::ArchiveFinish(const std::string& id, const fs::path& archive) {
  std::map<std::string, ExpectedFile> expected;
  absl::Status read = store_.Read([&](Conn& c) {
    auto s =
        c.Prepare("SELECT path, expected_sha256, size, complete FROM files WHERE dataset_id = ?")
            .BindAll(id);
    while (s.Step()) {
      expected[s.Text(0)] = ExpectedFile{s.OptText(1), s.OptInt(2), s.Int(3) == 1};
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return ProblemResponse(read);
  fs::path staging = layout_.TmpDir() / Cat("extract-", RandomHex(8));
  ArchiveLimits limits;
  limits.max_file_bytes = limits_.max_file_bytes;
  limits.max_total_bytes = limits_.max_archive_bytes * 4;
  if (limits_.tenant_max_bytes > 0) {
    int64_t used = 0;
    absl::Status counted = store_.Read([&](Conn& c) {
      auto t = c.Prepare("SELECT tenant_id FROM datasets WHERE id = ?").BindAll(id);
      if (t.Step()) used = TenantBytes(c, t.Text(0));
      return absl::OkStatus();
    });
    if (!counted.ok()) return ProblemResponse(counted);
    limits.max_total_bytes =
        std::min(limits.max_total_bytes, std::max<int64_t>(0, limits_.tenant_max_bytes - used));
  }
  auto extracted = ExtractArchive(archive, expected, staging, limits);
  auto cleanup = [&] {
    std::error_code ec;
    fs::remove_all(staging, ec);
  };
  if (!extracted.ok()) {
    cleanup();
    return ProblemResponse(extracted.status());
  }
  // Every entry passed: now the files move to their final names, then the rows are committed.
  nlohmann::json stored = nlohmann::json::array();
  for (const auto& file : extracted->files) {
    std::string key = id + "\n" + file.path;
    if (!LockFile(key, std::chrono::seconds(30))) {
      cleanup();
      return ProblemResponse(HttpError(409, "upload-in-progress",
                                       Cat("an upload of '", file.path, "' is in progress"),
                                       file.path));
    }
    absl::Status moved = DurableRename(file.staged, layout_.DatasetFile(id, file.path));
    absl::Status recorded = moved.ok() ? store_.Write([&](Conn& c) {
      c.Prepare(
           "UPDATE files SET stored_bytes = ?, size = ?, sha256 = ?, complete = 1 WHERE "
           "dataset_id = ? AND path = ? AND complete = 0")
          .BindAll(file.size, file.size, file.sha256, id, file.path)
          .Run();
      return absl::OkStatus();
    })
                                       : moved;
    std::error_code ec;
    fs::remove(layout_.DatasetPart(id, file.path), ec);
    UnlockFile(key);
    if (!recorded.ok()) {
      cleanup();
      return ProblemResponse(recorded);
    }
    stored.push_back(file.path);
  }
  cleanup();
  store_
      .Write([&](Conn& c) {
        c.Prepare("UPDATE datasets SET updated_ms = ? WHERE id = ?").BindAll(NowMs(), id).Run();
        return absl::OkStatus();
      })
      .IgnoreError();
  nlohmann::json out;
  store_
      .Read([&](Conn& c) -> absl::Status {
        auto rendered = Render(c, id, true);
        if (rendered.ok()) out = std::move(*rendered);
        return absl::OkStatus();
      })
      .IgnoreError();
  out["stored"] = stored;
  out["ignored_entries"] = extracted->ignored_entries;
  return JsonResponse(200, out);
}

int64_t Datasets::TenantBytes(Conn& c, const std::string& tenant) {
  auto s = c.Prepare(
                "SELECT coalesce(sum(CASE WHEN f.complete = 1 THEN coalesce(f.size, "
                "f.stored_bytes) ELSE f.stored_bytes END), 0) FROM files f JOIN datasets d ON "
                "d.id = f.dataset_id WHERE d.tenant_id = ?")
               .BindAll(tenant);
  return s.Step() ? s.Int(0) : 0;
}

absl::Status Datasets::Reconcile() {
  std::vector<std::pair<std::string, std::string>> partial;
  absl::Status read = store_.Read([&](Conn& c) {
    auto s = c.Prepare("SELECT dataset_id, path FROM files WHERE complete = 0");
    while (s.Step()) partial.emplace_back(s.Text(0), s.Text(1));
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  absl::Status written = store_.Write([&](Conn& c) {
    for (const auto& [id, path] : partial) {
      fs::path part = layout_.DatasetPart(id, path);
      // A crash between finishing a file (part renamed to its final name) and recording it
      // leaves the whole file under its final name: it goes back to being the part, so no
      // acknowledged byte is forgotten and the next request finishes it again.
      fs::path final_path = layout_.DatasetFile(id, path);
      std::error_code ec;
      if (!fs::exists(part, ec) && fs::is_regular_file(final_path, ec)) {
        DurableRename(final_path, part).IgnoreError();
      }
      int64_t length = FileSizeOrZero(part);
      if (length > 0) FsyncPath(part).IgnoreError();
      c.Prepare("UPDATE files SET stored_bytes = ? WHERE dataset_id = ? AND path = ?")
          .BindAll(length, id, path)
          .Run();
    }
    return absl::OkStatus();
  });
  std::error_code ec;
  fs::remove_all(layout_.TmpDir(), ec);
  return written;
}

}  // namespace citymesh::server
