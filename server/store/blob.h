// The blob store: files under the data directory. Everything is written to a temporary name,
// fsynced and renamed (and the directory fsynced), so a file either exists whole under its final
// name or not at all; the database row that points at a file is committed only afterwards.
//
// Layout under DATA_DIR:
//   citymesh.db                         the SQLite store
//   datasets/<id>/files/<path>          complete dataset files, at their manifest path
//   datasets/<id>/parts/<hash>.part     partial uploads (hash = sha256 of the path)
//   jobs/<id>/artifacts/<name>          artifacts, at their result-layout name
//   jobs/<id>/staging/<task>/<hash>     outputs uploaded under a lease, before complete
//   tmp/                                archives being received, scratch
#pragma once

#include <openssl/evp.h>

#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/sha256.h"

namespace citymesh::server {

// SHA-256 is citymesh_api's (api/sha256.h); these keep the server's call sites short.
using api::IsSha256Hex;
using api::Sha256;
using api::Sha256Hex;
// Hashes the first `length` bytes of a file (all of it when length < 0).
absl::StatusOr<std::string> Sha256OfFile(const std::filesystem::path& path, int64_t length = -1);

// The Status for a failed file operation: on a full disk (ENOSPC, EDQUOT) HTTP 507
// "insufficient-storage", which tells the client that what was acknowledged is kept and the
// request can be resumed once space is freed; otherwise an internal error naming `path`.
absl::Status FileError(std::string_view what, const std::filesystem::path& path, int error_number);
bool IsDiskFull(int error_number);

// Random lower-case hex of 2*bytes characters (OpenSSL RAND_bytes).
std::string RandomHex(size_t bytes);

absl::Status MakeDirs(const std::filesystem::path& dir);
absl::Status FsyncPath(const std::filesystem::path& path);  // file or directory
// Writes `data` to `path` atomically and durably (temp file, fsync, rename, fsync directory).
absl::Status WriteFileAtomically(const std::filesystem::path& path, std::string_view data);
// Renames `from` onto `to` (same file system), creating `to`'s directory, and fsyncs the
// directories, after fsyncing `from`.
absl::Status DurableRename(const std::filesystem::path& from, const std::filesystem::path& to);
absl::StatusOr<std::string> ReadFileToString(const std::filesystem::path& path);
// Size of a file, or 0 when it does not exist.
int64_t FileSizeOrZero(const std::filesystem::path& path);

// `relative` joined under `root`, after checking that it is a plain relative path (no absolute
// path, no "..", ".", empty segment, backslash or NUL): the one gate through which client-chosen
// names reach the file system.
absl::StatusOr<std::filesystem::path> PathUnder(const std::filesystem::path& root,
                                                std::string_view relative);
// The checks of PathUnder alone; names the rule that `relative` breaks.
absl::Status CheckSafeRelativePath(std::string_view relative);

class BlobLayout {
 public:
  // The root is made absolute, so paths stay valid whatever the working directory later is.
  explicit BlobLayout(const std::filesystem::path& data_dir)
      : root_(std::filesystem::absolute(data_dir).lexically_normal()) {}
  const std::filesystem::path& root() const { return root_; }
  // How the database records a file under the root (artifacts.blob_path, task_outputs):
  // relative to the root, so a data directory can be moved, backed up and restored elsewhere.
  std::string StoredPath(const std::filesystem::path& path) const;
  // The file a recorded path names: relative paths are under the root; absolute ones (databases
  // written before paths were stored relative) are taken as they are.
  std::filesystem::path Resolve(const std::string& stored) const;
  std::filesystem::path DatabasePath() const { return root_ / "citymesh.db"; }
  std::filesystem::path DatasetDir(const std::string& dataset) const {
    return root_ / "datasets" / dataset;
  }
  std::filesystem::path DatasetFilesDir(const std::string& dataset) const {
    return DatasetDir(dataset) / "files";
  }
  // Callers pass a path that passed CheckSafeRelativePath.
  std::filesystem::path DatasetFile(const std::string& dataset, const std::string& path) const {
    return DatasetFilesDir(dataset) / path;
  }
  std::filesystem::path DatasetPart(const std::string& dataset, const std::string& path) const {
    return DatasetDir(dataset) / "parts" / (Sha256Hex(path).substr(0, 32) + ".part");
  }
  std::filesystem::path JobDir(const std::string& job) const { return root_ / "jobs" / job; }
  std::filesystem::path Artifact(const std::string& job, const std::string& name) const {
    return JobDir(job) / "artifacts" / name;
  }
  std::filesystem::path Staging(const std::string& job, const std::string& task,
                                const std::string& lease, const std::string& name) const {
    return JobDir(job) / "staging" / task / (lease + "-" + Sha256Hex(name).substr(0, 32));
  }
  // Where a worker that mounts the data directory (citymesh-worker --shared-data) writes the
  // outputs of one lease before POST .../placed moves them to their staging names.
  std::filesystem::path PlacedDir(const std::string& job, const std::string& task,
                                  const std::string& lease) const {
    return JobDir(job) / "staging" / task / (lease + ".placed");
  }
  std::filesystem::path TmpDir() const { return root_ / "tmp"; }

 private:
  std::filesystem::path root_;
};

}  // namespace citymesh::server
