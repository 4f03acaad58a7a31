#include "server/store/blob.h"

#include <fcntl.h>
#include <openssl/rand.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <vector>

#include "api/problem.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace fs = std::filesystem;

bool IsDiskFull(int error_number) { return error_number == ENOSPC || error_number == EDQUOT; }

absl::Status FileError(std::string_view what, const fs::path& path, int error_number) {
  if (IsDiskFull(error_number)) {
    absl::Status status =
        absl::ResourceExhaustedError(Cat("the server's disk is full (", what,
                                         " a file); what was acknowledged before is "
                                         "kept: retry or resume the upload once space is freed"));
    status = api::WithHttpStatus(std::move(status), 507);
    return api::WithProblemType(std::move(status), "insufficient-storage");
  }
  return absl::InternalError(Cat(what, " ", path.string(), ": ", std::strerror(error_number)));
}

namespace {
absl::Status Errno(std::string_view what, const fs::path& path) {
  return FileError(what, path, errno);
}
}  // namespace

absl::StatusOr<std::string> Sha256OfFile(const fs::path& path, int64_t length) {
  int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return Errno("opening", path);
  Sha256 hasher;
  std::vector<char> buffer(1 << 20);
  int64_t left = length < 0 ? INT64_MAX : length;
  while (left > 0) {
    ssize_t n = ::read(fd, buffer.data(), std::min<int64_t>(left, buffer.size()));
    if (n < 0) {
      if (errno == EINTR) continue;
      absl::Status status = Errno("reading", path);
      ::close(fd);
      return status;
    }
    if (n == 0) break;
    hasher.Update(buffer.data(), n);
    left -= n;
  }
  ::close(fd);
  return hasher.FinalHex();
}

std::string RandomHex(size_t bytes) {
  std::vector<unsigned char> raw(bytes);
  RAND_bytes(raw.data(), static_cast<int>(raw.size()));
  static const char* kHex = "0123456789abcdef";
  std::string out;
  for (unsigned char b : raw) {
    out.push_back(kHex[b >> 4]);
    out.push_back(kHex[b & 15]);
  }
  return out;
}

absl::Status MakeDirs(const fs::path& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return absl::InternalError(Cat("creating ", dir.string(), ": ", ec.message()));
  return absl::OkStatus();
}

absl::Status FsyncPath(const fs::path& path) {
  int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return Errno("opening", path);
  int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0) return Errno("fsync", path);
  return absl::OkStatus();
}

absl::Status WriteFileAtomically(const fs::path& path, std::string_view data) {
  if (absl::Status s = MakeDirs(path.parent_path()); !s.ok()) return s;
  fs::path tmp = path;
  tmp += ".tmp-" + RandomHex(6);
  int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return Errno("creating", tmp);
  size_t done = 0;
  while (done < data.size()) {
    ssize_t n = ::write(fd, data.data() + done, data.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      absl::Status status = Errno("writing", tmp);
      ::close(fd);
      ::unlink(tmp.c_str());
      return status;
    }
    done += n;
  }
  if (::fsync(fd) != 0) {
    absl::Status status = Errno("fsync", tmp);
    ::close(fd);
    ::unlink(tmp.c_str());
    return status;
  }
  ::close(fd);
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    absl::Status status = Errno("renaming onto", path);
    ::unlink(tmp.c_str());
    return status;
  }
  return FsyncPath(path.parent_path());
}

absl::Status DurableRename(const fs::path& from, const fs::path& to) {
  if (absl::Status s = FsyncPath(from); !s.ok()) return s;
  if (absl::Status s = MakeDirs(to.parent_path()); !s.ok()) return s;
  if (::rename(from.c_str(), to.c_str()) != 0) return Errno("renaming onto", to);
  if (absl::Status s = FsyncPath(to.parent_path()); !s.ok()) return s;
  if (from.parent_path() != to.parent_path()) return FsyncPath(from.parent_path());
  return absl::OkStatus();
}

absl::StatusOr<std::string> ReadFileToString(const fs::path& path) {
  int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return Errno("opening", path);
  std::string out;
  char buffer[65536];
  for (;;) {
    ssize_t n = ::read(fd, buffer, sizeof buffer);
    if (n < 0) {
      if (errno == EINTR) continue;
      absl::Status status = Errno("reading", path);
      ::close(fd);
      return status;
    }
    if (n == 0) break;
    out.append(buffer, n);
  }
  ::close(fd);
  return out;
}

int64_t FileSizeOrZero(const fs::path& path) {
  std::error_code ec;
  auto size = fs::file_size(path, ec);
  return ec ? 0 : static_cast<int64_t>(size);
}

absl::Status CheckSafeRelativePath(std::string_view relative) {
  if (relative.empty()) return absl::InvalidArgumentError("the path is empty");
  if (relative.size() > 1024) return absl::InvalidArgumentError("the path is longer than 1024");
  if (relative.front() == '/') {
    return absl::InvalidArgumentError(Cat("'", relative, "' is an absolute path"));
  }
  for (char c : relative) {
    if (c == '\0') return absl::InvalidArgumentError("the path contains a NUL byte");
    if (c == '\\') return absl::InvalidArgumentError("the path contains a backslash");
    if (static_cast<unsigned char>(c) < 0x20) {
      return absl::InvalidArgumentError("the path contains a control character");
    }
  }
  size_t start = 0;
  while (start <= relative.size()) {
    size_t end = relative.find('/', start);
    if (end == std::string_view::npos) end = relative.size();
    std::string_view segment = relative.substr(start, end - start);
    if (segment.empty()) {
      return absl::InvalidArgumentError(Cat("'", relative, "' has an empty segment"));
    }
    if (segment == "..") {
      return absl::InvalidArgumentError(Cat("'", relative, "' climbs out with '..'"));
    }
    if (segment == ".") {
      return absl::InvalidArgumentError(Cat("'", relative, "' has a '.' segment"));
    }
    start = end + 1;
  }
  return absl::OkStatus();
}

absl::StatusOr<fs::path> PathUnder(const fs::path& root, std::string_view relative) {
  if (absl::Status s = CheckSafeRelativePath(relative); !s.ok()) return s;
  return root / fs::path(std::string(relative));
}

std::string BlobLayout::StoredPath(const fs::path& path) const {
  fs::path absolute = fs::absolute(path).lexically_normal();
  fs::path relative = absolute.lexically_relative(root_);
  if (relative.empty() || *relative.begin() == "..") return absolute.string();
  return relative.string();
}

fs::path BlobLayout::Resolve(const std::string& stored) const {
  fs::path path(stored);
  return path.is_absolute() ? path : root_ / path;
}

}  // namespace citymesh::server
