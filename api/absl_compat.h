// Debian 12 builds Abseil with ABSL_OPTION_USE_STD_STRING_VIEW 0, so absl::string_view is its
// own type: absl::StrCat / StrSplit / StrReplaceAll do not take a std::string_view, and
// Status::message() is not one. These two conversions bridge the types without copying.
#pragma once

#include <string_view>

#include "absl/strings/string_view.h"

namespace citymesh::api {

inline absl::string_view ToAbsl(std::string_view s) {
  return absl::string_view(s.data(), s.size());
}
inline std::string_view ToStd(absl::string_view s) { return std::string_view(s.data(), s.size()); }

}  // namespace citymesh::api
