#include "api/problem.h"

#include <utility>

#include "absl/strings/cord.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "api/absl_compat.h"

namespace citymesh::api {
namespace {

constexpr std::string_view kFieldPayload = "citymesh.field";
constexpr std::string_view kHttpStatusPayload = "citymesh.http_status";
constexpr std::string_view kTypePayload = "citymesh.type";
constexpr std::string_view kExtraPayload = "citymesh.extra";

struct CodeInfo {
  int http_status;
  std::string_view slug;
  std::string_view title;
};

CodeInfo InfoForCode(absl::StatusCode code) {
  switch (code) {
    case absl::StatusCode::kInvalidArgument:
      return {400, "invalid-input", "Invalid input"};
    case absl::StatusCode::kUnauthenticated:
      return {401, "unauthorized", "Missing or invalid token"};
    case absl::StatusCode::kPermissionDenied:
      return {403, "forbidden", "Token not allowed here"};
    case absl::StatusCode::kNotFound:
      return {404, "not-found", "Not found"};
    case absl::StatusCode::kAlreadyExists:
      return {409, "already-exists", "Already exists"};
    case absl::StatusCode::kFailedPrecondition:
    case absl::StatusCode::kAborted:
      return {409, "conflict", "Conflict with the current state"};
    case absl::StatusCode::kOutOfRange:
      return {416, "range-not-satisfiable", "Range not satisfiable"};
    case absl::StatusCode::kResourceExhausted:
      return {429, "resource-exhausted", "Resource exhausted"};
    case absl::StatusCode::kUnimplemented:
      return {501, "not-implemented", "Not implemented"};
    case absl::StatusCode::kUnavailable:
      return {503, "unavailable", "Service unavailable"};
    case absl::StatusCode::kDeadlineExceeded:
      return {504, "timeout", "Timed out"};
    default:
      return {500, "internal", "Internal error"};
  }
}

absl::StatusCode CodeForHttp(int http_status) {
  switch (http_status) {
    case 400:
    case 422:
      return absl::StatusCode::kInvalidArgument;
    case 401:
      return absl::StatusCode::kUnauthenticated;
    case 403:
      return absl::StatusCode::kPermissionDenied;
    case 404:
    case 410:
      return absl::StatusCode::kNotFound;
    case 409:
      return absl::StatusCode::kFailedPrecondition;
    case 413:
    case 429:
      return absl::StatusCode::kResourceExhausted;
    case 416:
      return absl::StatusCode::kOutOfRange;
    case 501:
      return absl::StatusCode::kUnimplemented;
    case 502:
    case 503:
      return absl::StatusCode::kUnavailable;
    case 504:
      return absl::StatusCode::kDeadlineExceeded;
    default:
      return http_status >= 500 ? absl::StatusCode::kInternal : absl::StatusCode::kInvalidArgument;
  }
}

std::optional<std::string> Payload(const absl::Status& status, std::string_view key) {
  auto cord = status.GetPayload(ToAbsl(key));
  if (!cord) return std::nullopt;
  return std::string(*cord);
}

absl::Status WithPayload(absl::Status status, std::string_view key, std::string value) {
  if (!status.ok()) status.SetPayload(ToAbsl(key), absl::Cord(std::move(value)));
  return status;
}

}  // namespace

nlohmann::json Problem::ToJson() const {
  nlohmann::json j = nlohmann::json::object();
  if (extra.is_object()) j = extra;
  j["type"] = std::string(kProblemTypePrefix) + type_slug;
  j["title"] = title;
  j["status"] = status;
  j["detail"] = detail;
  j["field"] = field ? nlohmann::json(*field) : nlohmann::json(nullptr);
  return j;
}

Problem FromStatus(const absl::Status& status) {
  Problem p;
  CodeInfo info = InfoForCode(status.code());
  p.status = info.http_status;
  p.type_slug = std::string(info.slug);
  p.title = std::string(info.title);
  p.detail = std::string(status.message());
  if (auto s = Payload(status, kHttpStatusPayload)) {
    int v = 0;
    if (absl::SimpleAtoi(*s, &v) && v >= 400 && v <= 599) p.status = v;
  }
  if (auto s = Payload(status, kTypePayload)) p.type_slug = *s;
  if (auto s = Payload(status, kFieldPayload)) p.field = *s;
  if (auto s = Payload(status, kExtraPayload)) {
    nlohmann::json extra = nlohmann::json::parse(*s, nullptr, /*allow_exceptions=*/false);
    if (extra.is_object()) p.extra = std::move(extra);
  }
  return p;
}

absl::StatusOr<Problem> ProblemFromJson(const nlohmann::json& json) {
  if (!json.is_object()) return absl::InvalidArgumentError("problem: not a JSON object");
  Problem p;
  for (const auto& [key, value] : json.items()) {
    if (key == "type" && value.is_string()) {
      std::string type = value.get<std::string>();
      p.type_slug = absl::StartsWith(type, ToAbsl(kProblemTypePrefix))
                        ? type.substr(kProblemTypePrefix.size())
                        : type;
    } else if (key == "title" && value.is_string()) {
      p.title = value.get<std::string>();
    } else if (key == "status" && value.is_number_integer()) {
      p.status = value.get<int>();
    } else if (key == "detail" && value.is_string()) {
      p.detail = value.get<std::string>();
    } else if (key == "field") {
      if (value.is_string()) p.field = value.get<std::string>();
    } else {
      p.extra[key] = value;
    }
  }
  return p;
}

absl::Status ToStatus(const Problem& problem) {
  absl::Status status(CodeForHttp(problem.status),
                      problem.detail.empty() ? problem.title : problem.detail);
  status = WithHttpStatus(std::move(status), problem.status);
  status = WithProblemType(std::move(status), problem.type_slug);
  if (problem.field) status = WithField(std::move(status), *problem.field);
  if (problem.extra.is_object() && !problem.extra.empty()) {
    status = WithExtra(std::move(status), problem.extra);
  }
  return status;
}

std::string FieldOf(const absl::Status& status) {
  return Payload(status, kFieldPayload).value_or("");
}

absl::Status WithField(absl::Status status, std::string field) {
  return WithPayload(std::move(status), kFieldPayload, std::move(field));
}

absl::Status WithHttpStatus(absl::Status status, int http_status) {
  return WithPayload(std::move(status), kHttpStatusPayload, std::to_string(http_status));
}

absl::Status WithProblemType(absl::Status status, std::string type_slug) {
  return WithPayload(std::move(status), kTypePayload, std::move(type_slug));
}

absl::Status WithExtra(absl::Status status, const nlohmann::json& members) {
  nlohmann::json merged = nlohmann::json::object();
  if (auto s = Payload(status, kExtraPayload)) {
    merged = nlohmann::json::parse(*s, nullptr, false);
    if (!merged.is_object()) merged = nlohmann::json::object();
  }
  if (members.is_object()) merged.update(members);
  return WithPayload(std::move(status), kExtraPayload, merged.dump());
}

}  // namespace citymesh::api
