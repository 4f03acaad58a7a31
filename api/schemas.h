// Validation against the JSON Schemas in api/schemas/ (embedded into the library at build time,
// so the schema files are the single source of truth for server, worker and tests).
#pragma once

#include <nlohmann/json.hpp>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace citymesh::api {

// Names of the embedded schemas: "block", "job_request", "job_status", "problem", "report"
// (file api/schemas/NAME.schema.json).
std::vector<std::string_view> SchemaNames();

// Text of schema NAME, or "" when there is no such schema.
std::string_view SchemaText(std::string_view schema);

// OK when `json` satisfies schema NAME. Otherwise InvalidArgument whose message starts with the
// JSON pointer of the failing value ("/images/3/center: ..."; "" is the document itself) and the
// pointer in the status payload (problem.h FieldOf). Unknown schema name → NotFound.
// Thread-safe; each schema is parsed once.
absl::Status ValidateAgainstSchema(std::string_view schema, const nlohmann::json& json);

// Parses JSON text; malformed text, or nesting deeper than 64 levels (which would let recursive
// code overflow the stack), → InvalidArgument "malformed JSON: ..." with field "".
absl::StatusOr<nlohmann::json> ParseJsonText(std::string_view text);

}  // namespace citymesh::api
