// Small helpers shared by the application code: times, ids, paging, JSON bodies.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"

namespace citymesh::server {

// RFC 3339 UTC with milliseconds, e.g. "2026-12-13T03:40:00.123Z"; null for nullopt.
std::string Rfc3339(int64_t unix_ms);
nlohmann::json Rfc3339OrNull(const std::optional<int64_t>& unix_ms);

// An opaque id: prefix + 20 random hex digits.
std::string NewId(const std::string& prefix);

struct Paging {
  int64_t limit = 50;
  int64_t offset = 0;
};
// ?limit=N&offset=M; limit defaults to 50 and must be 1..500, offset >= 0.
absl::StatusOr<Paging> ParsePaging(const std::map<std::string, std::string>& query);
// {"items", "total", "limit", "offset", "links": [self, next?, prev?]}.
nlohmann::json PagedList(nlohmann::json items, int64_t total, const Paging& paging,
                         const std::string& base_href, const std::string& extra_query = "");

// Parses a JSON request body; malformed → 400 naming the offset.
absl::StatusOr<nlohmann::json> ParseJsonBody(const std::string& body);

// Media type of an artifact by its extension: the Content-Type it is served with and the `type`
// that /jobs/{id}/results lists for it (one function, so the two cannot disagree).
std::string ArtifactMediaType(std::string_view name);

// Percent-encodes everything but unreserved characters and '/'.

}  // namespace citymesh::server
