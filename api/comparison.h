// Platform comparison (issue [G] item 3): the paper's experiment (section 3.2, UAV only / UAV +
// MMS / UAV + MMS + backpack) as a feature. Several finished jobs of the same block, each run with
// a different job option "platforms", are put side by side: a table region × platform combination
// of the cloud-to-mesh distance, with the check-point RMSE and the registered images per column,
// and a self-contained HTML page with the same figures as plots.
//
// Used by the server (POST /v1/comparisons) and by `citymesh compare` on local result folders, so
// both produce the same document (api/schemas/comparison.schema.json).
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"

namespace citymesh::api {

inline constexpr std::string_view kComparisonFormat = "citymesh-comparison/1";

// One column: a job (or a result folder) and its report.json.
struct ComparedReport {
  std::string job;       // job id, or the result folder for `citymesh compare --results`
  nlohmann::json report;  // report.json of that job (api/schemas/report.schema.json)
};

// The comparison document. Columns keep the order given (the paper's order is the natural one:
// fewest platforms first); each region of any report is a row, with null cells where a report
// has no such region. Per region, "trend" says how the mean distance moves from the first to
// the last column ("falls", "rises", "mixed" or "flat" within 1 mm; "n/a" with fewer than two
// values), so the paper's pattern can be read off without a plot.
// InvalidArgument naming the column ("/jobs/1: ...") when a report does not satisfy its schema,
// has no cloud-to-mesh part (the block has no reference cloud) or belongs to another block;
// fewer than two or more than 12 reports is InvalidArgument on "/jobs".
absl::StatusOr<nlohmann::json> CompareReports(const std::vector<ComparedReport>& reports);

// "aerial + mms" from ["aerial", "mms"]; "all platforms" is not used so that a reader of the
// table never has to guess which platforms a block had.
std::string PlatformsLabel(const nlohmann::json& platforms);

// Self-contained HTML (inline CSS and SVG plots, no script, no external resource): the table with
// cells colour-ramped blue 0 m → red ≥ 1 m as the paper's figures, grouped bars of the mean
// distance per region, the distance histograms of every column, and the SfM figures per column.
std::string ComparisonHtml(const nlohmann::json& comparison);

}  // namespace citymesh::api
