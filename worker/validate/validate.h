// The `validate` stage (DESIGN.md §3): the first stage of every job. It reads the manifest
// (inputs/dataset/block.json) through api::ParseBlock (schema, then cross-field checks) and then
// checks what only the files can tell: every referenced file present, every image decodable with
// exactly its sensor's size, masks single-channel with the sensor's size, sha256 as declared,
// GCP observations inside their image (unobserved or weak GCPs are warnings), the reference cloud's
// header readable. Every problem is listed (the stage does not stop at the first), as an error or a
// warning.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"

namespace citymesh::validate {

struct ValidateOptions {
  bool verify_sha256 = true;  // hash every image whose manifest entry gives a sha256
  // Fewer observations of a control GCP than this is a warning (SfM later needs them), as is a
  // GCP observed in no image at all.
  int min_control_observations = 2;
  // The summary lists at most this many errors and warnings each (the counts stay exact), so a
  // block with 100 000 broken images still has a readable summary.
  int max_listed_issues = 200;

  absl::Status Check() const;  // names the field and the rule it breaks
};

struct ValidateInputs {
  // The dataset folder: block.json and every file it references, at their manifest paths.
  std::filesystem::path dataset_dir;
};

struct ValidateIssue {
  std::string field;    // the file ("images/uav/0001.jpg") or JSON pointer ("/gcps/2") at fault
  std::string message;  // a sentence that starts with the field
  bool operator==(const ValidateIssue&) const = default;
};

struct ReferenceSummary {
  std::string file;
  std::string format;  // "ply ascii", "ply binary_little_endian", "las 1.2", ...
  int64_t points = 0;
};

struct ValidateSummary {
  std::string block_name;
  std::string crs;
  int sensors = 0;
  int images = 0;
  int masks = 0;  // distinct mask files checked
  int gcps = 0;
  int control_gcps = 0;
  int check_gcps = 0;
  int gcp_observations = 0;
  std::map<std::string, int> images_per_platform;  // "aerial" / "mms" / "backpack"
  std::map<std::string, int> images_per_sensor;    // sensor id → images
  int64_t bytes_read = 0;
  std::optional<ReferenceSummary> reference;
  int error_count = 0;
  int warning_count = 0;
  std::vector<ValidateIssue> errors;    // the first max_listed_issues
  std::vector<ValidateIssue> warnings;  // the first max_listed_issues
  double seconds = 0;

  bool ok() const { return error_count == 0; }
  nlohmann::json ToJson() const;  // the content of validate.json
};

// Checks everything and lists every problem found. Reports progress once per image.
// Only a broken invariant of the worker itself (e.g. no memory) escapes as an exception.
ValidateSummary InspectBlock(const ValidateOptions& options, const ValidateInputs& inputs,
                             Progress& progress);

// OK for a summary without errors; otherwise InvalidArgument whose message starts with the first
// error (naming its file or field, which is also the status' field payload) and counts the rest.
absl::Status StatusOfSummary(const ValidateSummary& summary);

// InspectBlock, then a block with errors is the InvalidArgument of StatusOfSummary.
absl::StatusOr<ValidateSummary> RunValidate(const ValidateOptions& options,
                                            const ValidateInputs& inputs, Progress& progress);

// Parses the header of a PLY file (element vertex count, format) and checks that a binary body
// is long enough for it. The message names `display_name`.
absl::StatusOr<ReferenceSummary> ReadPlyHeader(const std::filesystem::path& path,
                                               const std::string& display_name);
// Reads the public header block of a LAS file (signature, version, point count).
absl::StatusOr<ReferenceSummary> ReadLasHeader(const std::filesystem::path& path,
                                               const std::string& display_name);

}  // namespace citymesh::validate
