// Fuzz target: the dataset archive extractor (server/app/archive.*), which reads an uploaded
// .tar / .tar.gz / .zip (any libarchive filter) before anything of it is stored.
// Input: the archive bytes. The expected files are those of a small block: one with a sha256,
// one with a size, one with neither, one already complete. Findings besides crashes and
// sanitizer reports:
//   - an error that is not a 400 / 413 / 422 problem, or a 400 refusal of an entry;
//   - a success that returns a file not expected, not complete-skipped, twice, outside the
//     staging directory, or whose staged bytes disagree with the reported size and sha256;
//   - anything written outside the staging directory (the scratch directory holds only it).
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <set>
#include <string>
#include <string_view>

#include "api/sha256.h"
#include "server/app/archive.h"
#include "server/http/message.h"
#include "tests/fuzz/fuzz_util.h"

namespace {

namespace fs = std::filesystem;
using citymesh::server::ExpectedFile;

const std::map<std::string, ExpectedFile>& Expected() {
  static const auto* expected = new std::map<std::string, ExpectedFile>{
      // sha256 of "hello\n"
      {"images/a.jpg",
       {"5891b5b522d5df086d0ff0b110fbd9d21bb4fc7163af34d08286a2e846f6be03", std::nullopt, false}},
      {"images/b.jpg", {std::nullopt, 5, false}},
      {"masks/aerial.png", {std::nullopt, std::nullopt, false}},
      {"reference.ply", {std::nullopt, std::nullopt, true}},
  };
  return *expected;
}

std::string ReadAll(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const fs::path root = citymesh::fuzz::ScratchDir() / "archive";
  const fs::path archive = root / "upload.bin";
  const fs::path staging = root / "staging";
  std::error_code ec;
  fs::remove_all(root, ec);
  fs::create_directories(root);
  citymesh::fuzz::WriteFileOrDie(
      archive, std::string_view(reinterpret_cast<const char*>(data), size));

  citymesh::server::ArchiveLimits limits;
  limits.max_file_bytes = 1 << 20;  // small, so bombs hit the limit fast
  limits.max_total_bytes = 4 << 20;
  limits.max_entries = 10000;
  absl::StatusOr<citymesh::server::ArchiveResult> result =
      citymesh::server::ExtractArchive(archive, Expected(), staging, limits);

  // Nothing but the upload and the staging directory may exist next to each other.
  for (const auto& entry : fs::directory_iterator(root)) {
    CITYMESH_FUZZ_CHECK(entry.path() == archive || entry.path() == staging,
                        "the extractor wrote %s outside the staging directory",
                        entry.path().c_str());
  }
  if (!result.ok()) {
    const int http = citymesh::server::HttpStatusOf(result.status());
    CITYMESH_FUZZ_CHECK(http == 400 || http == 413 || http == 422, "error with HTTP status %d: %s",
                        http, result.status().ToString().c_str());
    return 0;
  }
  std::set<std::string> seen;
  for (const citymesh::server::ExtractedFile& file : result->files) {
    auto it = Expected().find(file.path);
    CITYMESH_FUZZ_CHECK(it != Expected().end() && !it->second.complete,
                        "returned '%s', which is not an expected, incomplete file",
                        file.path.c_str());
    CITYMESH_FUZZ_CHECK(seen.insert(file.path).second, "returned '%s' twice", file.path.c_str());
    CITYMESH_FUZZ_CHECK(file.staged.parent_path() == staging, "staged at %s",
                        file.staged.c_str());
    const std::string bytes = ReadAll(file.staged);
    CITYMESH_FUZZ_CHECK(static_cast<int64_t>(bytes.size()) == file.size &&
                            citymesh::api::Sha256Hex(bytes) == file.sha256,
                        "staged %s disagrees with its reported size / sha256", file.path.c_str());
    if (it->second.sha256) {
      CITYMESH_FUZZ_CHECK(*it->second.sha256 == file.sha256, "sha256 not verified for %s",
                          file.path.c_str());
    }
    if (it->second.size) {
      CITYMESH_FUZZ_CHECK(*it->second.size == file.size, "size not verified for %s",
                          file.path.c_str());
    }
  }
  return 0;
}
