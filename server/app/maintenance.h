// Operator tools for a server data directory (README "Operations"; issue [I] item 1):
//   - DataDirLock: one process at a time owns a data directory (the server, a repair, a restore);
//   - Fsck: compares the database with the files under the data directory, and repairs what it
//     can without losing anything that was acknowledged;
//   - Backup / Restore: a consistent copy of a running server's data directory, made with
//     SQLite's online backup API and then the files the copied database refers to.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "server/store/blob.h"
#include "server/store/db.h"

namespace citymesh::server {

// An exclusive flock(2) on DATA_DIR/lock, released when the object dies (or the process does:
// after kill -9 the next start takes it at once). The holder's pid is written into the file so
// the refusal can name it.
class DataDirLock {
 public:
  // Fails with FailedPrecondition, naming the directory and the holder, when another process
  // holds the lock.
  static absl::StatusOr<DataDirLock> Acquire(const BlobLayout& layout);
  DataDirLock(DataDirLock&& other) noexcept : fd_(std::exchange(other.fd_, -1)) {}
  DataDirLock& operator=(DataDirLock&&) = delete;
  DataDirLock(const DataDirLock&) = delete;
  ~DataDirLock();

 private:
  explicit DataDirLock(int fd) : fd_(fd) {}
  int fd_ = -1;
};

// Rewrites absolute blob paths under the root (databases written before paths were stored
// relative to the data directory) as relative ones. Returns how many rows changed.
absl::StatusOr<int64_t> NormaliseBlobPaths(Store& store, const BlobLayout& layout);

// At start-up: removes files under jobs/*/staging that no task_outputs row records (an output
// upload cut off by a crash, before its row was committed); a worker re-uploads them under its
// lease. Returns how many were removed.
absl::StatusOr<int64_t> RemoveUnrecordedStaging(Store& store, const BlobLayout& layout);

struct FsckOptions {
  bool repair = false;  // fix what can be fixed; needs the DataDirLock (server stopped)
  bool deep = false;    // also re-hash every complete file and artifact (reads every byte)
};

struct FsckProblem {
  // Stable names: integrity, foreign-key, file-missing, file-size, file-sha256, part-missing,
  // part-short, artifact-missing, artifact-size, artifact-sha256, orphan-file, orphan-part,
  // orphan-artifact, orphan-staging, orphan-dir.
  std::string kind;
  std::string path;  // relative to the data directory, or the table row at fault
  std::string detail;
  std::string repair;  // what --repair did (empty: nothing, or not asked)
};

struct FsckReport {
  std::string integrity_check;  // "ok" or SQLite's messages
  int64_t files_checked = 0, parts_checked = 0, artifacts_checked = 0, entries_scanned = 0;
  int64_t bytes_hashed = 0;
  std::vector<FsckProblem> problems;
  // True when nothing is wrong any more (every problem repaired, or none found).
  bool clean() const;
  nlohmann::json ToJson() const;
};

absl::StatusOr<FsckReport> Fsck(Store& store, const BlobLayout& layout, const FsckOptions& options);

struct BackupSummary {
  int64_t files = 0, parts = 0, artifacts = 0;
  int64_t bytes = 0;
  int64_t hard_linked = 0, copied = 0;
  double seconds = 0;
  nlohmann::json ToJson() const;
};

// Writes a consistent copy of the data directory `from` (the server may be running) to the new
// directory `to`: the database through SQLite's online backup API, then every file the copied
// database refers to. Complete files and artifacts are never changed in place (they are
// replaced by rename), so they are hard-linked when both directories are on one file system;
// partial uploads grow in place and are copied up to their recorded length. `to` is itself a
// data directory: Restore copies it back, or a server can be started on it.
absl::StatusOr<BackupSummary> Backup(const BlobLayout& from, const std::filesystem::path& to);

// Restores a backup into `data_dir`, which must not hold a database yet; takes its lock, copies
// the backup (files copied, not linked, so the backup stays independent), and checks the result
// with Fsck. Fails, naming the problem, if the backup does not check clean.
absl::StatusOr<FsckReport> Restore(const std::filesystem::path& backup,
                                   const std::filesystem::path& data_dir);

}  // namespace citymesh::server
