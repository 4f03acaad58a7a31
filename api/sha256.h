// SHA-256 (OpenSSL EVP), lower-case hex: file identity in manifests, uploads and artifacts.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"

namespace citymesh::api {

// Incremental hash: Update() any number of times, then FinalHex() once.
class Sha256 {
 public:
  Sha256();
  ~Sha256();
  Sha256(Sha256&&) noexcept;
  Sha256& operator=(Sha256&&) noexcept;
  Sha256(const Sha256&) = delete;
  Sha256& operator=(const Sha256&) = delete;

  void Update(std::string_view data);
  void Update(const void* data, std::size_t size);
  // 64 lower-case hex digits. The object is reset afterwards and can hash anew.
  std::string FinalHex();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

std::string Sha256Hex(std::string_view data);

// Hash of a whole file, read in chunks (never whole into memory). NotFound / Internal on I/O
// errors, naming the path.
absl::StatusOr<std::string> Sha256File(const std::filesystem::path& path);

// True for 64 hex digits (either case).
bool IsSha256Hex(std::string_view text);

}  // namespace citymesh::api
