#include "server/app/maintenance.h"

#include <fcntl.h>
#include <sqlite3.h>
#include <sys/file.h>
#include <unistd.h>

#include <chrono>
#include <cstring>
#include <fstream>
#include <map>
#include <set>
#include <thread>

#include "server/app/common.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace fs = std::filesystem;

// ---- lock -------------------------------------------------------------------------------------

absl::StatusOr<DataDirLock> DataDirLock::Acquire(const BlobLayout& layout) {
  if (absl::Status made = MakeDirs(layout.root()); !made.ok()) return made;
  fs::path path = layout.root() / "lock";
  int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) {
    return absl::InternalError(Cat("cannot open ", path.string(), ": ", std::strerror(errno)));
  }
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    int error = errno;
    char holder[32] = {};
    ssize_t n = ::pread(fd, holder, sizeof holder - 1, 0);
    ::close(fd);
    std::string pid = n > 0 ? std::string(holder, static_cast<size_t>(n)) : "";
    while (!pid.empty() && (pid.back() == '\n' || pid.back() == ' ')) pid.pop_back();
    if (error == EWOULDBLOCK) {
      return absl::FailedPreconditionError(Cat("data directory ", layout.root().string(),
                                               " is in use by another process",
                                               pid.empty() ? "" : Cat(" (pid ", pid, ")"),
                                               "; stop the server before repairing or restoring"));
    }
    return absl::InternalError(Cat("cannot lock ", path.string(), ": ", std::strerror(error)));
  }
  std::string pid = Cat(::getpid(), "\n");
  if (::ftruncate(fd, 0) != 0 || ::pwrite(fd, pid.data(), pid.size(), 0) < 0) {
    // The pid is only a courtesy for the refusal message; the lock itself holds.
  }
  return DataDirLock(fd);
}

DataDirLock::~DataDirLock() {
  if (fd_ >= 0) ::close(fd_);  // closing the descriptor releases the flock
}

// ---- blob paths -------------------------------------------------------------------------------

absl::StatusOr<int64_t> NormaliseBlobPaths(Store& store, const BlobLayout& layout) {
  int64_t changed = 0;
  std::string prefix = layout.root().string() + "/";
  absl::Status written = store.Write([&](Conn& c) {
    for (const char* table : {"artifacts", "task_outputs"}) {
      auto s = c.Prepare(Cat("UPDATE ", table,
                             " SET blob_path = substr(blob_path, ?) WHERE substr(blob_path, 1, ?) "
                             "= ?"))
                   .BindAll(static_cast<int64_t>(prefix.size() + 1),
                            static_cast<int64_t>(prefix.size()), prefix);
      s.Run();
      changed += c.Changes();
    }
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  return changed;
}

absl::StatusOr<int64_t> RemoveUnrecordedStaging(Store& store, const BlobLayout& layout) {
  std::set<std::string> recorded;
  absl::Status read = store.Read([&](Conn& c) {
    for (auto s = c.Prepare("SELECT blob_path FROM task_outputs"); s.Step();) {
      recorded.insert(layout.Resolve(s.Text(0)).lexically_normal().string());
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  int64_t removed = 0;
  std::error_code ec;
  fs::path jobs = layout.root() / "jobs";
  if (!fs::is_directory(jobs, ec)) return removed;
  for (const auto& job : fs::directory_iterator(jobs, ec)) {
    fs::path staging = job.path() / "staging";
    if (!fs::is_directory(staging, ec)) continue;
    std::vector<fs::path> stale;
    for (auto it = fs::recursive_directory_iterator(staging, ec);
         !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
      if (it->is_directory(ec)) continue;
      if (!recorded.count(it->path().lexically_normal().string())) stale.push_back(it->path());
    }
    for (const fs::path& p : stale) removed += fs::remove(p, ec) ? 1 : 0;
  }
  return removed;
}

// ---- fsck -------------------------------------------------------------------------------------

bool FsckReport::clean() const {
  for (const FsckProblem& p : problems) {
    if (p.repair.empty()) return false;
  }
  return integrity_check == "ok";
}

nlohmann::json FsckReport::ToJson() const {
  nlohmann::json list = nlohmann::json::array();
  std::map<std::string, int> by_kind;
  for (const FsckProblem& p : problems) {
    nlohmann::json entry = {{"kind", p.kind}, {"path", p.path}, {"detail", p.detail}};
    if (!p.repair.empty()) entry["repair"] = p.repair;
    list.push_back(std::move(entry));
    ++by_kind[p.kind];
  }
  return {{"clean", clean()},
          {"integrity_check", integrity_check},
          {"files_checked", files_checked},
          {"parts_checked", parts_checked},
          {"artifacts_checked", artifacts_checked},
          {"entries_scanned", entries_scanned},
          {"bytes_hashed", bytes_hashed},
          {"problems_by_kind", by_kind},
          {"problems", std::move(list)}};
}

namespace {

struct FileRow {
  std::string dataset, path;
  bool complete = false;
  int64_t size = -1, stored = 0;
  std::string sha256;
};

struct ArtifactRow {
  std::string job, name, stage, sha256, blob;
  int64_t size = 0;
};

// Every path under `dir` that is a regular file or a symlink (neither belongs there unless the
// database names it), as paths relative to the data directory.
void ScanFiles(const fs::path& dir, FsckReport& report,
               const std::function<void(const fs::path&)>& visit) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return;
  for (auto it = fs::recursive_directory_iterator(dir, ec);
       !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
    fs::file_status st = it->symlink_status(ec);
    if (ec) break;
    if (fs::is_directory(st)) continue;
    ++report.entries_scanned;
    visit(it->path());
  }
}

// Hash check of one file; counts the bytes read.
bool HashMatches(const fs::path& path, const std::string& sha256, FsckReport& report,
                 std::string* actual) {
  auto hashed = Sha256OfFile(path);
  if (!hashed.ok()) {
    *actual = std::string(hashed.status().message());
    return false;
  }
  report.bytes_hashed += FileSizeOrZero(path);
  *actual = *hashed;
  return *hashed == sha256;
}

void RemovePath(const fs::path& path) {
  std::error_code ec;
  fs::remove_all(path, ec);
}

}  // namespace

absl::StatusOr<FsckReport> Fsck(Store& store, const BlobLayout& layout,
                                const FsckOptions& options) {
  FsckReport report;
  std::vector<FileRow> files;
  std::vector<ArtifactRow> artifacts;
  std::set<std::string> datasets, jobs, task_output_blobs;
  std::vector<std::pair<std::string, std::string>> foreign_keys;
  absl::Status read = store.Read([&](Conn& c) {
    std::string integrity;
    for (auto s = c.Prepare("PRAGMA integrity_check"); s.Step();) {
      integrity += (integrity.empty() ? "" : "; ") + s.Text(0);
    }
    report.integrity_check = integrity;
    for (auto s = c.Prepare("PRAGMA foreign_key_check"); s.Step();) {
      foreign_keys.emplace_back(s.Text(0),
                                Cat("row ", s.Int(1), " refers to a missing ", s.Text(2), " row"));
    }
    for (auto s = c.Prepare("SELECT id FROM datasets"); s.Step();) datasets.insert(s.Text(0));
    for (auto s = c.Prepare("SELECT id FROM jobs"); s.Step();) jobs.insert(s.Text(0));
    for (auto s = c.Prepare(
             "SELECT dataset_id, path, complete, size, stored_bytes, coalesce(sha256, '') FROM "
             "files");
         s.Step();) {
      files.push_back(
          {s.Text(0), s.Text(1), s.Int(2) == 1, s.IsNull(3) ? -1 : s.Int(3), s.Int(4), s.Text(5)});
    }
    for (auto s = c.Prepare("SELECT job_id, name, stage, sha256, blob_path, size FROM artifacts");
         s.Step();) {
      artifacts.push_back({s.Text(0), s.Text(1), s.Text(2), s.Text(3), s.Text(4), s.Int(5)});
    }
    for (auto s = c.Prepare("SELECT blob_path FROM task_outputs"); s.Step();) {
      task_output_blobs.insert(layout.Resolve(s.Text(0)).lexically_normal().string());
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  if (report.integrity_check != "ok") {
    report.problems.push_back({"integrity", "citymesh.db", report.integrity_check, ""});
  }
  for (const auto& [table, detail] : foreign_keys) {
    report.problems.push_back({"foreign-key", table, detail, ""});
  }

  // Dataset files: complete ones at their manifest path, partial ones as parts.
  struct FileFix {
    std::string dataset, path;
    bool forget_file;      // complete → incomplete, stored_bytes 0
    int64_t stored_bytes;  // for parts: the length that really is on disk
  };
  std::vector<FileFix> file_fixes;
  std::set<std::string> expected_paths;  // absolute, normal
  for (const FileRow& f : files) {
    fs::path final_path = layout.DatasetFile(f.dataset, f.path);
    fs::path part_path = layout.DatasetPart(f.dataset, f.path);
    std::error_code ec;
    if (f.complete) {
      ++report.files_checked;
      expected_paths.insert(final_path.lexically_normal().string());
      std::string where = layout.StoredPath(final_path);
      if (!fs::is_regular_file(fs::symlink_status(final_path, ec))) {
        report.problems.push_back({"file-missing", where,
                                   Cat("dataset ", f.dataset, " lists '", f.path,
                                       "' as complete but the file is not there"),
                                   ""});
        file_fixes.push_back({f.dataset, f.path, true, 0});
        continue;
      }
      int64_t on_disk = FileSizeOrZero(final_path);
      if (f.size >= 0 && on_disk != f.size) {
        report.problems.push_back(
            {"file-size", where, Cat(on_disk, " bytes on disk, ", f.size, " recorded"), ""});
        file_fixes.push_back({f.dataset, f.path, true, 0});
        continue;
      }
      std::string actual;
      if (options.deep && !f.sha256.empty() &&
          !HashMatches(final_path, f.sha256, report, &actual)) {
        report.problems.push_back(
            {"file-sha256", where, Cat("sha256 ", actual, ", recorded ", f.sha256), ""});
        file_fixes.push_back({f.dataset, f.path, true, 0});
      }
      continue;
    }
    if (f.stored == 0) continue;
    ++report.parts_checked;
    expected_paths.insert(part_path.lexically_normal().string());
    int64_t on_disk = FileSizeOrZero(part_path);
    std::string where = layout.StoredPath(part_path);
    if (!fs::exists(part_path, ec)) {
      report.problems.push_back({"part-missing", where,
                                 Cat("the partial upload of '", f.path, "' (dataset ", f.dataset,
                                     ", ", f.stored, " bytes acknowledged) is gone"),
                                 ""});
      file_fixes.push_back({f.dataset, f.path, false, 0});
    } else if (on_disk < f.stored) {
      // Longer than recorded is normal after a crash (the server adopts the bytes at start);
      // shorter means acknowledged bytes were lost.
      report.problems.push_back(
          {"part-short", where, Cat(on_disk, " bytes on disk, ", f.stored, " acknowledged"), ""});
      file_fixes.push_back({f.dataset, f.path, false, on_disk});
    }
  }

  // Artifacts.
  struct ArtifactFix {
    std::string job, name, stage;
    fs::path file;
  };
  std::vector<ArtifactFix> artifact_fixes;
  for (const ArtifactRow& a : artifacts) {
    ++report.artifacts_checked;
    fs::path path = layout.Resolve(a.blob);
    expected_paths.insert(path.lexically_normal().string());
    std::string where = Cat("jobs/", a.job, " artifact ", a.name);
    std::error_code ec;
    std::string problem, detail;
    if (!fs::is_regular_file(fs::symlink_status(path, ec))) {
      problem = "artifact-missing";
      detail = Cat("its file ", a.blob, " is not there");
    } else if (FileSizeOrZero(path) != a.size) {
      problem = "artifact-size";
      detail = Cat(FileSizeOrZero(path), " bytes on disk, ", a.size, " recorded");
    } else if (std::string actual; options.deep && !HashMatches(path, a.sha256, report, &actual)) {
      problem = "artifact-sha256";
      detail = Cat("sha256 ", actual, ", recorded ", a.sha256);
    }
    if (problem.empty()) continue;
    report.problems.push_back({problem, where, detail, ""});
    artifact_fixes.push_back({a.job, a.name, a.stage, path});
  }

  // What lies on disk but is in no row. Staging files belong to task_outputs; while the server
  // runs, an upload in flight also shows here (run with the server stopped for a clean answer).
  std::vector<std::pair<size_t, fs::path>> orphans;  // problem index, path to remove
  auto orphan = [&](const std::string& kind, const fs::path& path, const std::string& detail) {
    report.problems.push_back({kind, layout.StoredPath(path), detail, ""});
    orphans.emplace_back(report.problems.size() - 1, path);
  };
  std::error_code ec;
  for (const fs::path& top : {layout.root() / "datasets", layout.root() / "jobs"}) {
    if (!fs::is_directory(top, ec)) continue;
    bool is_jobs = top.filename() == "jobs";
    for (const auto& entry : fs::directory_iterator(top, ec)) {
      std::string id = entry.path().filename().string();
      const std::set<std::string>& known = is_jobs ? jobs : datasets;
      auto visit = [&](const fs::path& p) {
        std::string normal = p.lexically_normal().string();
        if (expected_paths.count(normal) || task_output_blobs.count(normal)) return;
        fs::path rel = p.lexically_relative(entry.path());
        std::string area = rel.empty() ? "" : rel.begin()->string();
        std::string kind = !is_jobs ? (area == "parts" ? "orphan-part" : "orphan-file")
                                    : (area == "staging" ? "orphan-staging" : "orphan-artifact");
        orphan(kind, p,
               known.count(id) ? "no database row refers to it"
                               : Cat(is_jobs ? "job " : "dataset ", id, " does not exist"));
      };
      if (!entry.is_directory(ec)) {
        ++report.entries_scanned;
        orphan("orphan-file", entry.path(), "not part of the data directory layout");
        continue;
      }
      if (!known.count(id)) {
        // A job's directory may still hold artifacts that another job reuses (reusable stages
        // point at the first job's files), so only a directory nothing refers to is an orphan.
        bool referenced = false;
        std::string prefix = entry.path().lexically_normal().string() + "/";
        for (const std::string& p : expected_paths) referenced |= p.rfind(prefix, 0) == 0;
        if (!referenced) {
          ++report.entries_scanned;
          orphan("orphan-dir", entry.path(),
                 Cat(is_jobs ? "job " : "dataset ", id, " does not exist"));
          continue;
        }
      }
      ScanFiles(entry.path(), report, visit);
    }
  }

  if (!options.repair) return report;

  // Repairs. Nothing acknowledged is dropped silently: a lost complete file becomes a file to
  // upload again (the dataset goes back to 'uploading'), a lost artifact fails its stage so the
  // job can be restarted from it.
  absl::Status fixed = store.Write([&](Conn& c) {
    for (const FileFix& f : file_fixes) {
      if (f.forget_file) {
        c.Prepare(
             "UPDATE files SET complete = 0, stored_bytes = 0, sha256 = NULL WHERE dataset_id = ? "
             "AND path = ?")
            .BindAll(f.dataset, f.path)
            .Run();
        c.Prepare("UPDATE datasets SET status = 'uploading' WHERE id = ?").BindAll(f.dataset).Run();
      } else {
        c.Prepare("UPDATE files SET stored_bytes = ? WHERE dataset_id = ? AND path = ?")
            .BindAll(f.stored_bytes, f.dataset, f.path)
            .Run();
      }
    }
    for (const ArtifactFix& a : artifact_fixes) {
      c.Prepare("DELETE FROM artifacts WHERE job_id = ? AND name = ?").BindAll(a.job, a.name).Run();
      std::string message =
          Cat("artifact '", a.name, "' was lost (found by fsck); restart the job from stage '",
              a.stage, "'");
      c.Prepare("UPDATE stages SET status = 'failed', message = ? WHERE job_id = ? AND name = ?")
          .BindAll(message, a.job, a.stage)
          .Run();
      c.Prepare(
           "UPDATE jobs SET status = 'failed', message = ? WHERE id = ? AND status IN "
           "('successful', 'running', 'accepted')")
          .BindAll(message, a.job)
          .Run();
    }
    return absl::OkStatus();
  });
  if (!fixed.ok()) return fixed;
  size_t next_file_fix = 0, next_artifact_fix = 0;
  for (FsckProblem& p : report.problems) {
    if (p.kind == "file-missing" || p.kind == "file-size" || p.kind == "file-sha256") {
      const FileFix& f = file_fixes[next_file_fix++];
      RemovePath(layout.DatasetFile(f.dataset, f.path));
      RemovePath(layout.DatasetPart(f.dataset, f.path));
      p.repair = "file marked for upload again; its dataset is 'uploading'";
    } else if (p.kind == "part-missing" || p.kind == "part-short") {
      const FileFix& f = file_fixes[next_file_fix++];
      p.repair = Cat("upload resumes at byte ", f.stored_bytes);
    } else if (p.kind.rfind("artifact-", 0) == 0) {
      const ArtifactFix& a = artifact_fixes[next_artifact_fix++];
      RemovePath(a.file);
      p.repair = Cat("artifact row removed; stage '", a.stage, "' and the job marked failed");
    }
  }
  for (const auto& [index, path] : orphans) {
    RemovePath(path);
    report.problems[index].repair = "removed";
  }
  return report;
}

// ---- backup and restore -----------------------------------------------------------------------

nlohmann::json BackupSummary::ToJson() const {
  return {{"files", files},
          {"parts", parts},
          {"artifacts", artifacts},
          {"bytes", bytes},
          {"hard_linked", hard_linked},
          {"copied", copied},
          {"seconds", seconds}};
}

namespace {

// SQLite's online backup: copies the database page by page while other connections go on
// writing (WAL), restarting from scratch if the source changes mid-way, so the copy is one
// committed state.
absl::Status BackupDatabase(const fs::path& from, const fs::path& to) {
  sqlite3* source = nullptr;
  sqlite3* target = nullptr;
  auto close_both = [&] {
    if (source) sqlite3_close(source);
    if (target) sqlite3_close(target);
  };
  if (sqlite3_open_v2(from.c_str(), &source, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) {
    std::string message = source ? sqlite3_errmsg(source) : "out of memory";
    close_both();
    return absl::InternalError(Cat("cannot open ", from.string(), ": ", message));
  }
  sqlite3_busy_timeout(source, 5000);
  if (sqlite3_open_v2(to.c_str(), &target, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE, nullptr) !=
      SQLITE_OK) {
    std::string message = target ? sqlite3_errmsg(target) : "out of memory";
    close_both();
    return absl::InternalError(Cat("cannot create ", to.string(), ": ", message));
  }
  sqlite3_backup* backup = sqlite3_backup_init(target, "main", source, "main");
  if (backup == nullptr) {
    std::string message = sqlite3_errmsg(target);
    close_both();
    return absl::InternalError(Cat("backup of ", from.string(), ": ", message));
  }
  int rc;
  do {
    rc = sqlite3_backup_step(backup, 256);
    if (rc == SQLITE_BUSY || rc == SQLITE_LOCKED) {
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  } while (rc == SQLITE_OK || rc == SQLITE_BUSY || rc == SQLITE_LOCKED);
  sqlite3_backup_finish(backup);
  std::string message = sqlite3_errmsg(target);
  close_both();
  if (rc != SQLITE_DONE) {
    return absl::InternalError(Cat("backup of ", from.string(), " failed: ", message));
  }
  return FsyncPath(to);
}

// Copies the first `length` bytes (all when < 0) of `from` to `to`, durably.
absl::Status CopyPrefix(const fs::path& from, const fs::path& to, int64_t length) {
  if (absl::Status made = MakeDirs(to.parent_path()); !made.ok()) return made;
  std::ifstream in(from, std::ios::binary);
  std::ofstream out(to, std::ios::binary | std::ios::trunc);
  if (!in || !out) return absl::InternalError(Cat("cannot copy ", from.string()));
  std::vector<char> buffer(1 << 20);
  int64_t left = length < 0 ? INT64_MAX : length;
  while (left > 0 && in) {
    in.read(buffer.data(), static_cast<std::streamsize>(std::min<int64_t>(left, buffer.size())));
    std::streamsize got = in.gcount();
    if (got <= 0) break;
    out.write(buffer.data(), got);
    left -= got;
  }
  out.close();
  if (!out) return absl::InternalError(Cat("writing ", to.string(), " failed"));
  if (length >= 0 && FileSizeOrZero(to) != length) {
    return absl::DataLossError(
        Cat(from.string(), " is shorter than its recorded ", length, " bytes"));
  }
  return FsyncPath(to);
}

// A hard link when possible (same file system), else a durable copy.
absl::Status LinkOrCopy(const fs::path& from, const fs::path& to, bool allow_link,
                        BackupSummary& summary) {
  if (absl::Status made = MakeDirs(to.parent_path()); !made.ok()) return made;
  std::error_code ec;
  if (allow_link) {
    fs::create_hard_link(from, to, ec);
    if (!ec) {
      ++summary.hard_linked;
      return absl::OkStatus();
    }
  }
  if (absl::Status copied = CopyPrefix(from, to, -1); !copied.ok()) return copied;
  ++summary.copied;
  return absl::OkStatus();
}

absl::StatusOr<BackupSummary> CopyDataDir(const BlobLayout& from, const fs::path& to,
                                          bool allow_links) {
  auto started = std::chrono::steady_clock::now();
  std::error_code ec;
  if (fs::exists(to, ec) && !fs::is_empty(to, ec)) {
    return absl::AlreadyExistsError(Cat(to.string(), " exists and is not empty"));
  }
  BlobLayout target(to);
  if (absl::Status made = MakeDirs(target.root()); !made.ok()) return made;
  fs::path db_tmp = target.root() / "citymesh.db.partial";
  if (absl::Status copied = BackupDatabase(from.DatabasePath(), db_tmp); !copied.ok()) {
    return copied;
  }
  // The copied database is the record; its rows say which files to take. Paths become relative
  // to the new root on the way.
  BackupSummary summary;
  {
    auto store = Store::Open(db_tmp.string());
    if (!store.ok()) return store.status();
    if (absl::StatusOr<int64_t> normal = NormaliseBlobPaths(**store, from); !normal.ok()) {
      return normal.status();
    }
    struct Item {
      fs::path from, to;
      int64_t length;  // ≥ 0: copy this prefix (a partial upload)
      int64_t size;
    };
    std::vector<Item> items;
    std::vector<std::pair<std::string, std::string>> moved_artifacts;  // job, name → re-pointed
    absl::Status read = (*store)->Read([&](Conn& c) {
      for (auto s = c.Prepare("SELECT dataset_id, path, complete, stored_bytes, size FROM files");
           s.Step();) {
        std::string id = s.Text(0), path = s.Text(1);
        if (s.Int(2) == 1) {
          items.push_back({from.DatasetFile(id, path), target.DatasetFile(id, path), -1,
                           s.IsNull(4) ? 0 : s.Int(4)});
          ++summary.files;
        } else if (s.Int(3) > 0) {
          items.push_back(
              {from.DatasetPart(id, path), target.DatasetPart(id, path), s.Int(3), s.Int(3)});
          ++summary.parts;
        }
      }
      for (auto s = c.Prepare("SELECT job_id, name, blob_path, size FROM artifacts"); s.Step();) {
        std::string blob = s.Text(2);
        fs::path source = from.Resolve(blob);
        // A path outside the old root cannot keep its place: it goes to the artifact's own name.
        fs::path dest = fs::path(blob).is_absolute() ? target.Artifact(s.Text(0), s.Text(1))
                                                     : target.Resolve(blob);
        if (fs::path(blob).is_absolute()) moved_artifacts.emplace_back(s.Text(0), s.Text(1));
        items.push_back({source, dest, -1, s.Int(3)});
        ++summary.artifacts;
      }
      return absl::OkStatus();
    });
    if (!read.ok()) return read;
    if (!moved_artifacts.empty()) {
      absl::Status repointed = (*store)->Write([&](Conn& c) {
        for (const auto& [job, name] : moved_artifacts) {
          c.Prepare("UPDATE artifacts SET blob_path = ? WHERE job_id = ? AND name = ?")
              .BindAll(target.StoredPath(target.Artifact(job, name)), job, name)
              .Run();
        }
        return absl::OkStatus();
      });
      if (!repointed.ok()) return repointed;
    }
    // Leases and staged outputs do not survive a restore: their workers belong to the old
    // server. Running tasks become queued again, as after an expired lease.
    absl::Status reset = (*store)->Write([&](Conn& c) {
      c.Exec("DELETE FROM task_outputs");
      c.Exec(
          "UPDATE tasks SET status = 'queued', lease_id = NULL, lease_expires_ms = NULL, worker "
          "= NULL WHERE status = 'running'");
      return absl::OkStatus();
    });
    if (!reset.ok()) return reset;
    std::set<std::string> done;  // shared artifacts (reused stages) appear once per job
    for (const Item& item : items) {
      if (!done.insert(item.to.string()).second) continue;
      absl::Status status = item.length >= 0 ? CopyPrefix(item.from, item.to, item.length)
                                             : LinkOrCopy(item.from, item.to, allow_links, summary);
      if (!status.ok()) {
        return absl::DataLossError(
            Cat("cannot copy ", from.StoredPath(item.from), ": ", status.message()));
      }
      if (item.length >= 0) ++summary.copied;
      summary.bytes += item.size;
    }
  }
  // Only now does the copy become a data directory a server would open.
  fs::rename(db_tmp, target.DatabasePath(), ec);
  if (ec) return absl::InternalError(Cat("cannot rename ", db_tmp.string(), ": ", ec.message()));
  for (const char* suffix : {"-wal", "-shm"}) fs::remove(db_tmp.string() + suffix, ec);
  if (absl::Status synced = FsyncPath(target.root()); !synced.ok()) return synced;
  summary.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  return summary;
}

}  // namespace

absl::StatusOr<BackupSummary> Backup(const BlobLayout& from, const fs::path& to) {
  std::error_code ec;
  if (!fs::exists(from.DatabasePath(), ec)) {
    return absl::NotFoundError(Cat("no citymesh database in ", from.root().string()));
  }
  return CopyDataDir(from, to, /*allow_links=*/true);
}

absl::StatusOr<FsckReport> Restore(const fs::path& backup, const fs::path& data_dir) {
  BlobLayout source(backup);
  BlobLayout target(data_dir);
  std::error_code ec;
  if (!fs::exists(source.DatabasePath(), ec)) {
    return absl::NotFoundError(Cat("no citymesh database in ", backup.string()));
  }
  if (fs::exists(target.DatabasePath(), ec)) {
    return absl::AlreadyExistsError(
        Cat(data_dir.string(), " already holds a database; restore into an empty directory"));
  }
  {
    auto backup_store = Store::Open(source.DatabasePath().string());
    if (!backup_store.ok()) return backup_store.status();
    auto checked = Fsck(**backup_store, source, FsckOptions{.repair = false, .deep = true});
    if (!checked.ok()) return checked.status();
    if (!checked->clean()) {
      return absl::DataLossError(Cat("the backup in ", backup.string(), " does not check clean: ",
                                     checked->ToJson()["problems"].dump()));
    }
  }
  // The lock file sits in the target; take it before anything else lands there.
  if (fs::exists(data_dir, ec)) {
    for (const auto& entry : fs::directory_iterator(data_dir, ec)) {
      if (entry.path().filename() != "lock") {
        return absl::AlreadyExistsError(Cat(data_dir.string(), " is not empty"));
      }
    }
  }
  auto lock = DataDirLock::Acquire(target);
  if (!lock.ok()) return lock.status();
  // CopyDataDir wants an empty directory; the lock file is the only entry, so copy beside it.
  fs::path inner = target.root() / ".restore";
  auto copied = CopyDataDir(source, inner, /*allow_links=*/false);
  if (!copied.ok()) {
    fs::remove_all(inner, ec);
    return copied.status();
  }
  for (const auto& entry : fs::directory_iterator(inner, ec)) {
    fs::rename(entry.path(), target.root() / entry.path().filename(), ec);
    if (ec)
      return absl::InternalError(Cat("cannot move ", entry.path().string(), ": ", ec.message()));
  }
  fs::remove_all(inner, ec);
  if (absl::Status synced = FsyncPath(target.root()); !synced.ok()) return synced;
  auto store = Store::Open(target.DatabasePath().string());
  if (!store.ok()) return store.status();
  return Fsck(**store, target, FsckOptions{.repair = false, .deep = false});
}

}  // namespace citymesh::server
