// Reading a dataset archive (.tar, .tar.gz and other libarchive filters, .zip) safely: every
// entry is checked before anything is stored; an absolute path, a ".." segment, a symbolic or
// hard link, a device, FIFO or socket refuses the whole archive, naming the entry.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace citymesh::server {

struct ExpectedFile {
  std::optional<std::string> sha256;
  std::optional<int64_t> size;
  bool complete = false;  // already stored: the archive's copy is skipped
};

struct ExtractedFile {
  std::string path;                    // the dataset path it matched
  std::filesystem::path staged;        // where it was written (under the staging directory)
  std::string sha256;
  int64_t size = 0;
};

struct ArchiveLimits {
  int64_t max_file_bytes = int64_t{64} << 30;
  int64_t max_total_bytes = int64_t{256} << 30;
  int64_t max_entries = 1'000'000;
};

struct ArchiveResult {
  std::vector<ExtractedFile> files;
  int64_t ignored_entries = 0;  // regular files that are not (or no longer) expected
};

// Extracts the regular-file entries of `archive` that match `expected` (exactly, or after
// dropping one leading folder, so an archive of the block folder itself works) into
// `staging_dir`, verifying sizes and sha256. Errors: 400 problem naming the refused entry or the
// unreadable archive; 422 naming a file whose sha256 or size disagrees. On error the caller
// removes `staging_dir`; nothing outside it is written.
absl::StatusOr<ArchiveResult> ExtractArchive(const std::filesystem::path& archive,
                                             const std::map<std::string, ExpectedFile>& expected,
                                             const std::filesystem::path& staging_dir,
                                             const ArchiveLimits& limits);

}  // namespace citymesh::server
