// Little helpers for the small binary files of this folder (features, matches): append plain
// values to a string, read them back with bounds checks. Host byte order is little-endian on every
// machine citymesh supports (x86-64, aarch64); the files say so in their layout comments.
#pragma once

#include <cstring>
#include <string>
#include <string_view>
#include <type_traits>

namespace citymesh::sfm::internal {

template <typename T>
void Append(std::string& out, const T& value) {
  static_assert(std::is_trivially_copyable_v<T>);
  out.append(reinterpret_cast<const char*>(&value), sizeof(T));
}

class Reader {
 public:
  explicit Reader(std::string_view data) : data_(data) {}
  template <typename T>
  bool Read(T* value) {
    static_assert(std::is_trivially_copyable_v<T>);
    if (data_.size() - pos_ < sizeof(T)) return false;
    std::memcpy(value, data_.data() + pos_, sizeof(T));
    pos_ += sizeof(T);
    return true;
  }
  bool ReadBytes(void* out, size_t n) {
    if (data_.size() - pos_ < n) return false;
    if (n == 0) return true;  // `out` may be the null data() of an empty vector: no memcpy
    std::memcpy(out, data_.data() + pos_, n);
    pos_ += n;
    return true;
  }
  size_t remaining() const { return data_.size() - pos_; }

 private:
  std::string_view data_;
  size_t pos_ = 0;
};

}  // namespace citymesh::sfm::internal
