// `citymesh compare` (issue [G] item 3): the paper's platform comparison from the command line.
//   citymesh compare JOB JOB [JOB...] --out DIR          (POST /v1/comparisons on the server)
//   citymesh compare --results DIR DIR [DIR...] --out DIR (result folders of citymesh run/fetch)
// Both write DIR/comparison.json and DIR/comparison.html and print the table region × platform
// combination of the mean cloud-to-mesh distance.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "cli/commands.h"
#include "nlohmann/json.hpp"

namespace citymesh::cli {

struct CompareOptions {
  std::vector<std::string> jobs;                    // job ids, compared on the server
  std::vector<std::filesystem::path> result_dirs;  // or local result folders
  std::filesystem::path out_dir;                    // empty: print only
};

// Exit code: 0 written, 1 the server or the comparison failed, 2 bad usage or unreadable input.
int CompareCommand(const Connection& connection, const CompareOptions& options);

// The table as text lines: one row per region and "overall", one column per job, mean metres.
std::vector<std::string> FormatComparisonTable(const nlohmann::json& comparison);

}  // namespace citymesh::cli
