// Shared by the fuzz targets: a scratch directory per process and a check that aborts (so both
// libFuzzer and the replay main report it as a crash, with the input that caused it).
#pragma once

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>
#include <system_error>

#include <unistd.h>

namespace citymesh::fuzz {

// A violated invariant is a finding like a sanitizer report: print why and abort.
#define CITYMESH_FUZZ_CHECK(condition, ...)                                           \
  do {                                                                                \
    if (!(condition)) {                                                               \
      std::fprintf(stderr, "fuzz check failed at %s:%d: %s\n", __FILE__, __LINE__,   \
                   #condition);                                                       \
      std::fprintf(stderr, __VA_ARGS__);                                              \
      std::fprintf(stderr, "\n");                                                     \
      std::abort();                                                                   \
    }                                                                                 \
  } while (0)

// A fresh directory for this process (readers take paths, so inputs go through real files),
// removed when the process exits normally. Under TMPDIR, else /tmp.
inline const std::filesystem::path& ScratchDir() {
  // Leaked on purpose: the atexit handler runs after static destructors registered later.
  static const std::filesystem::path* const dir = [] {
    const char* tmp = std::getenv("TMPDIR");
    std::string pattern = std::string(tmp && *tmp ? tmp : "/tmp") + "/citymesh-fuzz-XXXXXX";
    if (::mkdtemp(pattern.data()) == nullptr) {
      std::perror("mkdtemp");
      std::abort();
    }
    auto* path = new std::filesystem::path(pattern);
    std::atexit([] {
      std::error_code ec;
      std::filesystem::remove_all(ScratchDir(), ec);
    });
    return path;
  }();
  return *dir;
}

// Writes the bytes to `path` (truncating); aborts when the scratch disk fails, which is not a
// finding about the code under test but would make every later result meaningless.
inline void WriteFileOrDie(const std::filesystem::path& path, std::string_view bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) {
    std::fprintf(stderr, "fuzz: cannot write scratch file %s\n", path.c_str());
    std::abort();
  }
}

}  // namespace citymesh::fuzz
