#include "server/app/archive.h"

#include <archive.h>
#include <archive_entry.h>
#include <fcntl.h>
#include <unistd.h>

#include <memory>

#include "server/http/message.h"
#include "server/store/blob.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace {

struct ArchiveCloser {
  void operator()(struct archive* a) const { archive_read_free(a); }
};

absl::Status Refuse(const std::string& entry, const std::string& why) {
  return HttpError(400, "unsafe-archive-entry",
                   Cat("archive entry '", entry, "' is refused: ", why,
                       "; nothing from this archive was stored"),
                   entry);
}

}  // namespace

absl::StatusOr<ArchiveResult> ExtractArchive(const std::filesystem::path& archive_path,
                                             const std::map<std::string, ExpectedFile>& expected,
                                             const std::filesystem::path& staging_dir,
                                             const ArchiveLimits& limits) {
  std::unique_ptr<struct archive, ArchiveCloser> a(archive_read_new());
  archive_read_support_filter_all(a.get());
  archive_read_support_format_tar(a.get());
  archive_read_support_format_gnutar(a.get());
  archive_read_support_format_zip(a.get());
  if (archive_read_open_filename(a.get(), archive_path.c_str(), 1 << 20) != ARCHIVE_OK) {
    return HttpError(400, "unreadable-archive",
                     Cat("the body is not a readable .tar, .tar.gz or .zip archive: ",
                         archive_error_string(a.get()) ? archive_error_string(a.get()) : "?"),
                     "");
  }
  if (absl::Status made = MakeDirs(staging_dir); !made.ok()) return made;

  ArchiveResult result;
  std::map<std::string, size_t> index_of;  // dataset path → position in result.files
  int64_t entries = 0, total_bytes = 0;
  std::vector<char> buffer(1 << 20);
  for (;;) {
    struct archive_entry* entry = nullptr;
    int rc = archive_read_next_header(a.get(), &entry);
    if (rc == ARCHIVE_EOF) break;
    if (rc != ARCHIVE_OK && rc != ARCHIVE_WARN) {
      return HttpError(400, "unreadable-archive",
                       Cat("the archive is damaged after ", entries, " entries: ",
                           archive_error_string(a.get()) ? archive_error_string(a.get()) : "?"),
                       "");
    }
    if (++entries > limits.max_entries) {
      return HttpError(413, "archive-too-large",
                       Cat("the archive has more than ", limits.max_entries, " entries"), "");
    }
    const char* raw_name = archive_entry_pathname(entry);
    if (raw_name == nullptr) raw_name = archive_entry_pathname_utf8(entry);
    std::string name = raw_name != nullptr ? raw_name : "";
    const std::string original = name;
    mode_t type = archive_entry_filetype(entry);

    if (name.empty()) return Refuse(original, "it has no name");
    if (name.front() == '/') return Refuse(original, "it has an absolute path");
    if (name.size() >= 2 && name[1] == ':') return Refuse(original, "it has a drive-letter path");
    while (name.rfind("./", 0) == 0) name = name.substr(2);
    if (archive_entry_hardlink(entry) != nullptr) return Refuse(original, "it is a hard link");
    if (type == AE_IFLNK || archive_entry_symlink(entry) != nullptr) {
      return Refuse(original, "it is a symbolic link");
    }
    if (type == AE_IFCHR || type == AE_IFBLK) return Refuse(original, "it is a device file");
    if (type == AE_IFIFO) return Refuse(original, "it is a FIFO");
    if (type == AE_IFSOCK) return Refuse(original, "it is a socket");
    std::string checked = name;
    if (type == AE_IFDIR) {
      while (!checked.empty() && checked.back() == '/') checked.pop_back();
      if (checked.empty() || checked == ".") {
        archive_read_data_skip(a.get());
        continue;
      }
    }
    if (absl::Status safe = CheckSafeRelativePath(checked); !safe.ok()) {
      return Refuse(original, std::string(safe.message()));
    }
    if (type == AE_IFDIR) {
      archive_read_data_skip(a.get());
      continue;
    }
    if (type != AE_IFREG && type != 0) return Refuse(original, "it is not a regular file");

    // Match the entry to a dataset path: as is, or without a leading block-folder name.
    const ExpectedFile* match = nullptr;
    std::string path = name;
    if (auto it = expected.find(name); it != expected.end()) {
      match = &it->second;
    } else if (size_t slash = name.find('/'); slash != std::string::npos) {
      if (auto it2 = expected.find(name.substr(slash + 1)); it2 != expected.end()) {
        match = &it2->second;
        path = it2->first;
      }
    }
    if (match == nullptr || match->complete) {
      ++result.ignored_entries;
      archive_read_data_skip(a.get());
      continue;
    }

    std::filesystem::path staged = staging_dir / Cat(entries, ".file");
    int fd = ::open(staged.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd < 0) return absl::InternalError(Cat("creating ", staged.string()));
    Sha256 hasher;
    int64_t size = 0;
    for (;;) {
      la_ssize_t n = archive_read_data(a.get(), buffer.data(), buffer.size());
      if (n == 0) break;
      if (n < 0) {
        ::close(fd);
        return HttpError(400, "unreadable-archive",
                         Cat("archive entry '", original, "' is damaged: ",
                             archive_error_string(a.get()) ? archive_error_string(a.get()) : "?"),
                         original);
      }
      size += n;
      total_bytes += n;
      if (size > limits.max_file_bytes || total_bytes > limits.max_total_bytes) {
        ::close(fd);
        return HttpError(
            413, "archive-too-large",
            Cat("archive entry '", original, "' expands beyond the limit of ",
                size > limits.max_file_bytes ? limits.max_file_bytes : limits.max_total_bytes,
                " bytes"),
            original);
      }
      hasher.Update(buffer.data(), n);
      for (la_ssize_t done = 0; done < n;) {
        ssize_t w = ::write(fd, buffer.data() + done, n - done);
        if (w < 0) {
          int error = errno;
          ::close(fd);
          return FileError("writing", staged, error);
        }
        done += w;
      }
    }
    ::close(fd);
    ExtractedFile file{path, staged, hasher.FinalHex(), size};
    if (match->sha256 && *match->sha256 != file.sha256) {
      return HttpError(
          422, "sha256-mismatch",
          Cat("file '", path, "' in the archive has sha256 ", file.sha256,
              " but the manifest says ", *match->sha256, "; nothing from this archive was stored"),
          path);
    }
    if (match->size && *match->size != file.size) {
      return HttpError(
          422, "size-mismatch",
          Cat("file '", path, "' in the archive has ", file.size, " bytes but the manifest says ",
              *match->size, "; nothing from this archive was stored"),
          path);
    }
    if (auto it = index_of.find(path); it != index_of.end()) {
      result.files[it->second] = file;  // a later entry of the same path replaces the earlier
    } else {
      index_of[path] = result.files.size();
      result.files.push_back(file);
    }
  }
  return result;
}

}  // namespace citymesh::server
