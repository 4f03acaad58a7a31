// RFC 9457 problem details, and the bridge between absl::Status and them: the field at fault
// travels in the status payload "citymesh.field", an explicit HTTP status / problem type / extra
// members in "citymesh.http_status", "citymesh.type", "citymesh.extra".
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace citymesh::api {

inline constexpr std::string_view kProblemTypePrefix = "urn:citymesh:problem:";
inline constexpr std::string_view kProblemContentType = "application/problem+json";

struct Problem {
  int status = 500;
  std::string type_slug;  // "invalid-input" → type "urn:citymesh:problem:invalid-input"
  std::string title;      // short, the same for every problem of this type
  std::string detail;     // the human sentence for this occurrence
  std::optional<std::string> field;  // JSON pointer or file path at fault
  // Extension members (e.g. "stored_bytes", "missing"), merged into the JSON object.
  nlohmann::json extra = nlohmann::json::object();

  // {"type", "title", "status", "detail", "field" (null when absent), extra members...}
  nlohmann::json ToJson() const;
};

// Maps a non-OK status to a problem: HTTP status and type from the payloads when set, otherwise
// from the code (InvalidArgument 400 invalid-input, Unauthenticated 401, PermissionDenied 403,
// NotFound 404, AlreadyExists/FailedPrecondition/Aborted 409, OutOfRange 416,
// ResourceExhausted 429, Unimplemented 501, Unavailable 503, DeadlineExceeded 504, others 500).
// detail is the status message.
Problem FromStatus(const absl::Status& status);

// Parses a problem+json body (as the client sees it). Missing members take neutral defaults.
absl::StatusOr<Problem> ProblemFromJson(const nlohmann::json& json);

// The status a client reports for a problem answer: code from the HTTP status, message detail,
// payloads field / type / http_status / extra set, so FromStatus(ToStatus(p)) reproduces p.
absl::Status ToStatus(const Problem& problem);

// The field at fault ("" when none).
std::string FieldOf(const absl::Status& status);
// A copy of `status` with the field payload set (an OK status stays OK).
absl::Status WithField(absl::Status status, std::string field);
// Overrides the HTTP status FromStatus picks (e.g. 413 for an oversize body, 422 for a hash
// mismatch) and the problem type slug.
absl::Status WithHttpStatus(absl::Status status, int http_status);
absl::Status WithProblemType(absl::Status status, std::string type_slug);
// Adds extension members (an object) to the problem.
absl::Status WithExtra(absl::Status status, const nlohmann::json& members);

}  // namespace citymesh::api
