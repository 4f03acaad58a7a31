// Fuzz target: the block manifest parser and validator (api/block.*, api/schemas.*) — what the
// server runs on every POST /v1/datasets body and the worker on every block.json it reads.
// Input: JSON text. Besides "no crash, no sanitizer report", it checks the documented contracts:
//   - an error is InvalidArgument whose message starts with the JSON pointer in its field payload;
//   - a parsed block round-trips: ParseBlock(ToJson(b)) == b (api/block.h; truth cameras do not:
//     ToJson writes them as a block);
//   - every file BlockFiles lists passes CheckRelativePath (nothing escapes the dataset folder).
// The other schemas (job_request, job_status, problem, report) validate the same document, so
// the validator meets every keyword the repository's schemas use.
#include <cstdint>
#include <string>
#include <string_view>

#include "api/block.h"
#include "api/problem.h"
#include "api/schemas.h"
#include "tests/fuzz/fuzz_util.h"

namespace {

using citymesh::api::FieldOf;

void CheckError(const absl::Status& status, const char* what) {
  CITYMESH_FUZZ_CHECK(absl::IsInvalidArgument(status), "%s: not InvalidArgument: %s", what,
                      status.ToString().c_str());
  const std::string field = FieldOf(status);
  const std::string message(status.message());  // absl::string_view on Debian
  // "(document): ..." stands for the pointer "" in schema errors; block checks write ": ...".
  CITYMESH_FUZZ_CHECK(message.compare(0, field.size(), field) == 0 || field.empty(),
                      "%s: message '%s' does not start with its field '%s'", what,
                      message.c_str(), field.c_str());
}

void CheckBlock(const citymesh::api::Block& block, bool round_trip, const char* what) {
  if (round_trip) {
    const nlohmann::json canonical = citymesh::api::ToJson(block);
    absl::StatusOr<citymesh::api::Block> again = citymesh::api::ParseBlock(canonical);
    CITYMESH_FUZZ_CHECK(again.ok(), "%s: ToJson output does not parse: %s\n%s", what,
                        again.status().ToString().c_str(), canonical.dump().c_str());
    CITYMESH_FUZZ_CHECK(*again == block, "%s: ParseBlock(ToJson(b)) != b for\n%s", what,
                        canonical.dump().c_str());
  }
  for (const std::string& file : citymesh::api::BlockFiles(block)) {
    absl::Status safe = citymesh::api::CheckRelativePath(file);
    CITYMESH_FUZZ_CHECK(safe.ok(), "%s: BlockFiles lists unsafe path '%s': %s", what,
                        file.c_str(), safe.ToString().c_str());
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  absl::StatusOr<nlohmann::json> json = citymesh::api::ParseJsonText(text);
  if (!json.ok()) {
    CheckError(json.status(), "ParseJsonText");
    return 0;
  }
  for (std::string_view schema : citymesh::api::SchemaNames()) {
    absl::Status valid = citymesh::api::ValidateAgainstSchema(schema, *json);
    if (!valid.ok()) CheckError(valid, "ValidateAgainstSchema");
  }
  absl::StatusOr<citymesh::api::Block> block = citymesh::api::ParseBlock(*json);
  if (block.ok()) {
    CheckBlock(*block, true, "block");
  } else {
    CheckError(block.status(), "ParseBlock");
  }
  absl::StatusOr<citymesh::api::Block> truth = citymesh::api::ParseTruthCameras(*json);
  if (truth.ok()) {
    CheckBlock(*truth, false, "truth");  // ToJson writes a block, not a truth file
  } else {
    CheckError(truth.status(), "ParseTruthCameras");
  }
  return 0;
}
