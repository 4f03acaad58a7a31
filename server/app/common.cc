#include "server/app/common.h"

#include <ctime>

#include "absl/strings/numbers.h"
#include "api/schemas.h"
#include "server/http/message.h"
#include "server/store/blob.h"
#include "server/store/strings.h"

namespace citymesh::server {

std::string Rfc3339(int64_t unix_ms) {
  std::time_t seconds = static_cast<std::time_t>(unix_ms / 1000);
  std::tm tm{};
  gmtime_r(&seconds, &tm);
  char buffer[96];
  std::snprintf(buffer, sizeof buffer, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec,
                static_cast<int>(unix_ms % 1000));
  return buffer;
}

nlohmann::json Rfc3339OrNull(const std::optional<int64_t>& unix_ms) {
  return unix_ms ? nlohmann::json(Rfc3339(*unix_ms)) : nlohmann::json(nullptr);
}

std::string NewId(const std::string& prefix) { return prefix + RandomHex(10); }

absl::StatusOr<Paging> ParsePaging(const std::map<std::string, std::string>& query) {
  Paging paging;
  if (auto it = query.find("limit"); it != query.end()) {
    if (!absl::SimpleAtoi(it->second, &paging.limit) || paging.limit < 1 || paging.limit > 500) {
      return HttpError(400, "invalid-paging", "limit must be an integer from 1 to 500", "limit");
    }
  }
  if (auto it = query.find("offset"); it != query.end()) {
    if (!absl::SimpleAtoi(it->second, &paging.offset) || paging.offset < 0) {
      return HttpError(400, "invalid-paging", "offset must be a non-negative integer", "offset");
    }
  }
  return paging;
}

nlohmann::json PagedList(nlohmann::json items, int64_t total, const Paging& paging,
                         const std::string& base_href, const std::string& extra_query) {
  auto href = [&](int64_t offset) {
    return Cat(base_href, "?limit=", paging.limit, "&offset=", offset, extra_query);
  };
  nlohmann::json links = nlohmann::json::array();
  links.push_back({{"href", href(paging.offset)}, {"rel", "self"}, {"type", "application/json"}});
  if (paging.offset + paging.limit < total) {
    links.push_back({{"href", href(paging.offset + paging.limit)},
                     {"rel", "next"},
                     {"type", "application/json"}});
  }
  if (paging.offset > 0) {
    links.push_back({{"href", href(std::max<int64_t>(0, paging.offset - paging.limit))},
                     {"rel", "prev"},
                     {"type", "application/json"}});
  }
  return {{"items", std::move(items)},
          {"total", total},
          {"limit", paging.limit},
          {"offset", paging.offset},
          {"links", links}};
}

std::string ArtifactMediaType(std::string_view name) {
  auto ends = [&](std::string_view ext) { return name.ends_with(ext); };
  if (ends(".glb")) return "model/gltf-binary";
  if (ends(".gltf")) return "model/gltf+json";
  if (ends(".json")) return "application/json";
  if (ends(".html")) return "text/html; charset=utf-8";
  if (ends(".txt") || ends(".log") || ends(".obj") || ends(".mtl")) return "text/plain";
  if (ends(".png")) return "image/png";
  if (ends(".jpg") || ends(".jpeg")) return "image/jpeg";
  return "application/octet-stream";  // .ply, .b3dm, .pnts, ... and anything unknown
}

absl::StatusOr<nlohmann::json> ParseJsonBody(const std::string& body) {
  // api::ParseJsonText also bounds the nesting depth, so "[[[[..." cannot overflow the stack of
  // the recursive code (validators, dump) that reads the document afterwards.
  auto parsed = api::ParseJsonText(body);
  if (!parsed.ok()) {
    return HttpError(400, "malformed-json",
                     Cat("the request body is not valid JSON: ", parsed.status().message()), "");
  }
  return std::move(*parsed);
}

}  // namespace citymesh::server
