// String concatenation that takes std::string_view, absl::string_view (a distinct type in
// Debian's Abseil build) and numbers alike.
#pragma once

#include <string>
#include <string_view>
#include <type_traits>

#include "absl/strings/string_view.h"

namespace citymesh::server {
namespace internal {
inline void AppendPiece(std::string& out, std::string_view piece) { out.append(piece); }
inline void AppendPiece(std::string& out, absl::string_view piece) {
  out.append(piece.data(), piece.size());
}
inline void AppendPiece(std::string& out, const std::string& piece) { out.append(piece); }
inline void AppendPiece(std::string& out, const char* piece) { out.append(piece); }
inline void AppendPiece(std::string& out, char piece) { out.push_back(piece); }
template <typename T>
  requires std::is_arithmetic_v<T> && (!std::is_same_v<T, char>)
void AppendPiece(std::string& out, T value) {
  if constexpr (std::is_floating_point_v<T>) {
    char buffer[64];
    int n = std::snprintf(buffer, sizeof buffer, "%g", static_cast<double>(value));
    out.append(buffer, n);
  } else {
    out.append(std::to_string(value));
  }
}
}  // namespace internal

template <typename... Args>
std::string Cat(const Args&... args) {
  std::string out;
  (internal::AppendPiece(out, args), ...);
  return out;
}

}  // namespace citymesh::server
