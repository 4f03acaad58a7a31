#include "cli/compare_command.h"

#include <cstdio>
#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "api/comparison.h"
#include "api/http_client.h"

namespace citymesh::cli {
namespace {

namespace fs = std::filesystem;

int Fail(int code, const std::string& message) {
  std::fprintf(stderr, "citymesh: error: %s\n", message.c_str());
  return code;
}

absl::Status WriteText(const fs::path& path, const std::string& text) {
  std::error_code ec;
  fs::create_directories(path.parent_path(), ec);
  const fs::path part = path.string() + ".part";
  {
    std::ofstream out(part, std::ios::binary | std::ios::trunc);
    out << text;
    if (!out.good()) return absl::UnavailableError(absl::StrCat("cannot write ", part.string()));
  }
  fs::rename(part, path, ec);
  if (ec) return absl::UnavailableError(absl::StrCat("cannot rename to ", path.string()));
  return absl::OkStatus();
}

// The comparison from the server: POST /v1/comparisons, then the page.
absl::StatusOr<std::pair<nlohmann::json, std::string>> CompareOnServer(
    const Connection& connection, const std::vector<std::string>& jobs) {
  api::HttpClient client(connection.server, connection.token);
  const nlohmann::json body = {{"jobs", jobs}};
  absl::StatusOr<api::HttpResponse> created =
      client.Request("POST", "/v1/comparisons", body.dump());
  if (!created.ok()) return created.status();
  if (created->status != 201) return StatusOfAnswer("compare", *created);
  nlohmann::json comparison = nlohmann::json::parse(created->body, nullptr, false);
  if (!comparison.is_object() || !comparison.contains("id")) {
    return absl::InternalError("compare: the server answered something that is not a comparison");
  }
  absl::StatusOr<api::HttpResponse> page = client.Request(
      "GET", absl::StrCat("/v1/comparisons/", comparison["id"].get<std::string>(), "/report.html"));
  if (!page.ok()) return page.status();
  if (page->status != 200) return StatusOfAnswer("comparison page", *page);
  return std::make_pair(std::move(comparison), page->body);
}

// The comparison of local result folders, each with its report.json.
absl::StatusOr<nlohmann::json> CompareFolders(const std::vector<fs::path>& dirs) {
  std::vector<api::ComparedReport> reports;
  for (const fs::path& dir : dirs) {
    const fs::path file = dir / "report.json";
    std::ifstream in(file, std::ios::binary);
    if (!in) {
      return absl::NotFoundError(
          absl::StrCat(file.string(), ": no report.json (is this a result folder of citymesh run "
                                      "or citymesh fetch?)"));
    }
    std::stringstream text;
    text << in.rdbuf();
    nlohmann::json report = nlohmann::json::parse(text.str(), nullptr, false);
    if (report.is_discarded()) {
      return absl::InvalidArgumentError(absl::StrCat(file.string(), ": not JSON"));
    }
    reports.push_back({.job = dir.string(), .report = std::move(report)});
  }
  return api::CompareReports(reports);
}

}  // namespace

std::vector<std::string> FormatComparisonTable(const nlohmann::json& comparison) {
  std::vector<std::string> lines;
  const nlohmann::json& columns = comparison["columns"];
  size_t name_width = 7;  // "overall"
  for (const nlohmann::json& row : comparison["regions"]) {
    name_width = std::max(name_width, row["name"].get<std::string>().size());
  }
  std::string header = absl::StrFormat("%-*s", static_cast<int>(name_width), "mean m");
  std::vector<int> widths;
  for (const nlohmann::json& column : columns) {
    const std::string label = column["label"].get<std::string>();
    widths.push_back(std::max<int>(8, static_cast<int>(label.size())));
    absl::StrAppend(&header, "  ", absl::StrFormat("%*s", widths.back(), label));
  }
  absl::StrAppend(&header, "  trend");
  lines.push_back(header);
  auto row_line = [&](const nlohmann::json& row) {
    std::string line =
        absl::StrFormat("%-*s", static_cast<int>(name_width), row["name"].get<std::string>());
    for (size_t c = 0; c < widths.size(); ++c) {
      const nlohmann::json& cell = row["cells"][c];
      const std::string value =
          cell.is_object() ? absl::StrFormat("%.3f", cell["mean_m"].get<double>()) : "-";
      absl::StrAppend(&line, "  ", absl::StrFormat("%*s", widths[c], value));
    }
    absl::StrAppend(&line, "  ", row["trend"].get<std::string>());
    lines.push_back(line);
  };
  for (const nlohmann::json& row : comparison["regions"]) row_line(row);
  row_line(comparison["overall"]);
  return lines;
}

int CompareCommand(const Connection& connection, const CompareOptions& options) {
  if (options.jobs.empty() == options.result_dirs.empty()) {
    return Fail(kExitUsage, "compare: give job ids (on the server) or --results folders, not both");
  }
  nlohmann::json comparison;
  std::string html;
  if (!options.jobs.empty()) {
    if (connection.server.empty() || connection.token.empty()) {
      return Fail(kExitUsage,
                  "compare: give the server and token with --server/--token or "
                  "CITYMESH_SERVER/CITYMESH_TOKEN (or compare local --results folders)");
    }
    auto answer = CompareOnServer(connection, options.jobs);
    if (!answer.ok()) return Fail(kExitFailed, std::string(answer.status().message()));
    comparison = std::move(answer->first);
    html = std::move(answer->second);
  } else {
    auto local = CompareFolders(options.result_dirs);
    if (!local.ok()) {
      return Fail(local.status().code() == absl::StatusCode::kInvalidArgument ||
                          local.status().code() == absl::StatusCode::kNotFound
                      ? kExitUsage
                      : kExitFailed,
                  std::string(local.status().message()));
    }
    comparison = std::move(*local);
    html = api::ComparisonHtml(comparison);
  }
  for (const std::string& line : FormatComparisonTable(comparison)) {
    std::printf("%s\n", line.c_str());
  }
  std::fflush(stdout);
  if (!options.out_dir.empty()) {
    for (const auto& [name, text] :
         {std::pair<std::string, std::string>{"comparison.json", comparison.dump(2) + "\n"},
          {"comparison.html", html}}) {
      if (absl::Status s = WriteText(options.out_dir / name, text); !s.ok()) {
        return Fail(kExitFailed, std::string(s.message()));
      }
    }
    std::fprintf(stderr, "comparison written to %s\n", options.out_dir.string().c_str());
  }
  return kExitOk;
}

}  // namespace citymesh::cli
