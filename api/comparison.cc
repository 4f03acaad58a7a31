#include "api/comparison.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <optional>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "api/distance_colour.h"
#include "api/problem.h"
#include "api/schemas.h"

namespace citymesh::api {
namespace {

using nlohmann::json;

constexpr size_t kMaxColumns = 12;
// Mean distances closer than this count as equal when the trend of a row is named.
constexpr double kFlatM = 0.001;
// The paper's colour ramp and the x range of the plotted histograms.
constexpr double kRampMaxM = 1.0;

absl::Status ColumnError(size_t column, const std::string& why) {
  const std::string field = absl::StrCat("/jobs/", column);
  return WithField(absl::InvalidArgumentError(absl::StrCat(field, ": ", why)), field);
}

// The distance statistics of a report's cmd object as a table cell.
json Cell(const json& cmd) {
  json cell = {{"count", cmd.at("count")},       {"mean_m", cmd.at("mean_m")},
               {"median_m", cmd.at("median_m")}, {"rmse_m", cmd.at("rmse_m")},
               {"p90_m", cmd.at("p90_m")}};
  if (cmd.contains("histogram") && cmd.contains("histogram_max_m")) {
    cell["histogram"] = cmd["histogram"];
    cell["histogram_max_m"] = cmd["histogram_max_m"];
  }
  return cell;
}

// Best column (smallest mean with points), trend and change from first to last valued column.
void Summarise(json& row) {
  std::vector<std::pair<size_t, double>> means;
  const json& cells = row["cells"];
  for (size_t c = 0; c < cells.size(); ++c) {
    if (cells[c].is_object() && cells[c]["count"].get<int64_t>() > 0) {
      means.emplace_back(c, cells[c]["mean_m"].get<double>());
    }
  }
  row["best_column"] = nullptr;
  row["change_m"] = nullptr;
  if (means.empty()) {
    row["trend"] = "n/a";
    return;
  }
  row["best_column"] = std::min_element(means.begin(), means.end(), [](auto a, auto b) {
                         return a.second < b.second;
                       })->first;
  if (means.size() < 2) {
    row["trend"] = "n/a";
    return;
  }
  row["change_m"] = means.back().second - means.front().second;
  bool falls = false, rises = false;
  for (size_t i = 1; i < means.size(); ++i) {
    const double step = means[i].second - means[i - 1].second;
    if (step < -kFlatM) falls = true;
    if (step > kFlatM) rises = true;
  }
  row["trend"] = falls && rises ? "mixed" : falls ? "falls" : rises ? "rises" : "flat";
}

// Platforms of a report: its "platforms" member, or (reports written before it existed) the
// platforms with images in sfm.images.
json ReportPlatforms(const json& report) {
  if (report.contains("platforms")) return report["platforms"];
  json platforms = json::array();
  for (const char* p : {"aerial", "mms", "backpack"}) {
    const json* counts = nullptr;
    if (report["sfm"]["images"].contains(p)) counts = &report["sfm"]["images"][p];
    if (counts != nullptr && (*counts)["total"].get<int64_t>() > 0) platforms.push_back(p);
  }
  return platforms;
}

std::optional<double> OptNumber(const json& parent, const char* key) {
  if (parent.is_object() && parent.contains(key) && parent[key].is_number()) {
    return parent[key].get<double>();
  }
  return std::nullopt;
}

json NumberOrNull(std::optional<double> v) { return v ? json(*v) : json(nullptr); }

}  // namespace

std::string PlatformsLabel(const json& platforms) {
  std::string label;
  for (const json& p : platforms) {
    if (!p.is_string()) continue;
    label += (label.empty() ? "" : " + ") + p.get<std::string>();
  }
  return label.empty() ? "no platform" : label;
}

absl::StatusOr<json> CompareReports(const std::vector<ComparedReport>& reports) {
  if (reports.size() < 2 || reports.size() > kMaxColumns) {
    return WithField(absl::InvalidArgumentError(absl::StrCat(
                         "/jobs: a comparison needs 2 to ", kMaxColumns, " jobs, got ",
                         reports.size())),
                     "/jobs");
  }
  json columns = json::array();
  std::vector<std::string> region_names;  // first-seen order across the reports
  std::string block;
  for (size_t c = 0; c < reports.size(); ++c) {
    const json& report = reports[c].report;
    if (absl::Status s = ValidateAgainstSchema("report", report); !s.ok()) {
      return ColumnError(c, absl::StrCat("report.json of ", reports[c].job,
                                         " is not a valid report: ", s.message()));
    }
    if (!report["mesh"].contains("overall")) {
      return ColumnError(c, absl::StrCat("report.json of ", reports[c].job,
                                         " has no cloud-to-mesh distances (the block has no "
                                         "reference cloud), so there is nothing to compare"));
    }
    const std::string name = report.value("block", "");
    if (c == 0) {
      block = name;
    } else if (name != block) {
      return ColumnError(c, absl::StrCat(reports[c].job, " reconstructs block '", name,
                                         "', the first job block '", block,
                                         "': only jobs of one block can be compared"));
    }
    for (const json& region : report["mesh"]["regions"]) {
      const std::string& region_name = region["name"].get_ref<const std::string&>();
      if (std::find(region_names.begin(), region_names.end(), region_name) ==
          region_names.end()) {
        region_names.push_back(region_name);
      }
    }
    const json platforms = ReportPlatforms(report);
    const json& sfm = report["sfm"];
    columns.push_back(
        {{"job", reports[c].job},
         {"label", PlatformsLabel(platforms)},
         {"platforms", platforms},
         {"images", sfm["images"]},
         {"check_points_rmse_m", NumberOrNull(OptNumber(sfm["check_points"], "rmse_m"))},
         {"reprojection_rmse_px", NumberOrNull(OptNumber(sfm, "reprojection_rmse_px"))},
         {"mesh_faces", report["mesh"].contains("faces") ? report["mesh"]["faces"] : json()}});
  }

  json regions = json::array();
  for (const std::string& region_name : region_names) {
    json row = {{"name", region_name}, {"cells", json::array()}};
    for (const ComparedReport& r : reports) {
      json cell = nullptr;
      for (const json& region : r.report["mesh"]["regions"]) {
        if (region["name"] == region_name) cell = Cell(region["cmd"]);
      }
      row["cells"].push_back(cell);
    }
    Summarise(row);
    regions.push_back(std::move(row));
  }
  json overall = {{"name", "overall"}, {"cells", json::array()}};
  for (const ComparedReport& r : reports) overall["cells"].push_back(Cell(r.report["mesh"]["overall"]));
  Summarise(overall);

  json comparison = {{"format", std::string(kComparisonFormat)},
                     {"block", block},
                     {"columns", std::move(columns)},
                     {"regions", std::move(regions)},
                     {"overall", std::move(overall)}};
  if (absl::Status s = ValidateAgainstSchema("comparison", comparison); !s.ok()) {
    return absl::InternalError(absl::StrCat("comparison breaks its own schema: ", s.message()));
  }
  return comparison;
}

// ---- HTML ----
namespace {

std::string Escape(const std::string& text) {
  std::string out;
  for (char ch : text) {
    switch (ch) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      default: out += ch;
    }
  }
  return out;
}

std::string Fixed(double v, int digits) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.*f", digits, v);
  return buffer;
}

std::string Rgb(const std::array<uint8_t, 3>& rgb) {
  char buffer[16];
  std::snprintf(buffer, sizeof buffer, "#%02x%02x%02x", rgb[0], rgb[1], rgb[2]);
  return buffer;
}

// Fixed palette for the columns (colour-blind safe, Okabe–Ito).
std::string ColumnColour(size_t c) {
  static const char* kPalette[] = {"#0072b2", "#e69f00", "#009e73", "#cc79a7", "#56b4e9",
                                   "#d55e00", "#f0e442", "#000000"};
  return kPalette[c % (sizeof kPalette / sizeof kPalette[0])];
}

std::string Legend(const json& columns) {
  std::ostringstream out;
  out << "<p class=\"legend\">";
  for (size_t c = 0; c < columns.size(); ++c) {
    out << "<span><i style=\"background:" << ColumnColour(c) << "\"></i>"
        << Escape(columns[c]["label"].get<std::string>()) << "</span> ";
  }
  out << "</p>";
  return out.str();
}

// Grouped bars: one group per row (regions, then overall), one bar per column, mean distance.
std::string MeanBarsSvg(const json& comparison) {
  std::vector<const json*> rows;
  for (const json& row : comparison["regions"]) rows.push_back(&row);
  rows.push_back(&comparison["overall"]);
  const size_t columns = comparison["columns"].size();
  double max_m = 0;
  for (const json* row : rows) {
    for (const json& cell : (*row)["cells"]) {
      if (cell.is_object()) max_m = std::max(max_m, cell["mean_m"].get<double>());
    }
  }
  if (!(max_m > 0)) max_m = 1;
  const int bar = 14, gap = 18, left = 150, width = 760, plot = width - left - 70;
  const int height = static_cast<int>(rows.size() * (columns * bar + gap)) + 40;
  std::ostringstream svg;
  svg << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << width << "\" height=\""
      << height << "\" role=\"img\" aria-label=\"mean cloud-to-mesh distance per region and "
      << "platform combination\">";
  int y = 10;
  for (const json* row : rows) {
    svg << "<text x=\"" << left - 8 << "\" y=\"" << y + columns * bar / 2 + 4
        << "\" text-anchor=\"end\" font-size=\"12\">" << Escape((*row)["name"].get<std::string>())
        << "</text>";
    for (size_t c = 0; c < columns; ++c) {
      const json& cell = (*row)["cells"][c];
      if (cell.is_object()) {
        const double mean = cell["mean_m"].get<double>();
        const int w = std::max(1, static_cast<int>(std::lround(plot * mean / max_m)));
        svg << "<rect x=\"" << left << "\" y=\"" << y << "\" width=\"" << w << "\" height=\""
            << bar - 2 << "\" fill=\"" << ColumnColour(c) << "\"><title>"
            << Escape(comparison["columns"][c]["label"].get<std::string>()) << ": "
            << Fixed(mean, 3) << " m</title></rect>";
        svg << "<text x=\"" << left + w + 4 << "\" y=\"" << y + bar - 4
            << "\" font-size=\"10\">" << Fixed(mean, 3) << "</text>";
      }
      y += bar;
    }
    y += gap;
  }
  svg << "<line x1=\"" << left << "\" y1=\"4\" x2=\"" << left << "\" y2=\"" << y - gap
      << "\" stroke=\"#444\"/>";
  svg << "<text x=\"" << left << "\" y=\"" << height - 8 << "\" font-size=\"11\">mean distance, m"
      << " (0 – " << Fixed(max_m, 2) << ")</text></svg>";
  return svg.str();
}

// The overall distance histograms of all columns as lines over 0..histogram_max_m, in fractions
// of each column's points so columns with different point counts compare.
std::string HistogramSvg(const json& comparison) {
  const int width = 760, height = 300, left = 60, right = 20, top = 20, bottom = 50;
  const json& cells = comparison["overall"]["cells"];
  double max_fraction = 0, range_m = kRampMaxM;
  for (const json& cell : cells) {
    if (!cell.is_object() || !cell.contains("histogram")) continue;
    const int64_t count = cell["count"].get<int64_t>();
    range_m = cell["histogram_max_m"].get<double>();
    for (const json& b : cell["histogram"]) {
      if (count > 0) max_fraction = std::max(max_fraction, b.get<double>() / count);
    }
  }
  if (!(max_fraction > 0)) return "<p>No histogram in the reports.</p>";
  const int plot_w = width - left - right, plot_h = height - top - bottom;
  std::ostringstream svg;
  svg << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << width << "\" height=\""
      << height << "\" role=\"img\" aria-label=\"distance histograms\">";
  svg << "<rect x=\"" << left << "\" y=\"" << top << "\" width=\"" << plot_w << "\" height=\""
      << plot_h << "\" fill=\"none\" stroke=\"#444\"/>";
  for (int k = 0; k <= 4; ++k) {
    const int x = left + plot_w * k / 4;
    svg << "<text x=\"" << x << "\" y=\"" << top + plot_h + 16
        << "\" text-anchor=\"middle\" font-size=\"11\">" << Fixed(range_m * k / 4, 2)
        << "</text>";
  }
  svg << "<text x=\"" << left + plot_w / 2 << "\" y=\"" << height - 10
      << "\" text-anchor=\"middle\" font-size=\"11\">distance, m (points beyond "
      << Fixed(range_m, 2) << " m not drawn)</text>";
  svg << "<text x=\"12\" y=\"" << top + plot_h / 2 << "\" font-size=\"11\" transform=\"rotate(-90 12 "
      << top + plot_h / 2 << ")\" text-anchor=\"middle\">fraction of points</text>";
  svg << "<text x=\"" << left - 4 << "\" y=\"" << top + 10 << "\" text-anchor=\"end\" "
      << "font-size=\"10\">" << Fixed(max_fraction, 3) << "</text>";
  for (size_t c = 0; c < cells.size(); ++c) {
    const json& cell = cells[c];
    if (!cell.is_object() || !cell.contains("histogram")) continue;
    const int64_t count = cell["count"].get<int64_t>();
    const json& bins = cell["histogram"];
    if (count <= 0 || bins.empty()) continue;
    svg << "<polyline fill=\"none\" stroke-width=\"2\" stroke=\"" << ColumnColour(c)
        << "\" points=\"";
    for (size_t b = 0; b < bins.size(); ++b) {
      const double fraction = bins[b].get<double>() / count;
      const double x0 = left + plot_w * static_cast<double>(b) / bins.size();
      const double x1 = left + plot_w * static_cast<double>(b + 1) / bins.size();
      const double y = top + plot_h * (1 - fraction / max_fraction);
      svg << Fixed(x0, 1) << "," << Fixed(y, 1) << " " << Fixed(x1, 1) << "," << Fixed(y, 1)
          << " ";
    }
    svg << "\"/>";
  }
  svg << "</svg>";
  return svg.str();
}

std::string CellHtml(const json& cell, bool best) {
  if (!cell.is_object()) return "<td class=\"none\">–</td>";
  const double mean = cell["mean_m"].get<double>();
  const std::array<uint8_t, 3> rgb = DistanceColour(mean, kRampMaxM);
  // Dark text on the light middle of the ramp, white on its dark ends.
  const double luma = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2];
  std::ostringstream out;
  out << "<td style=\"background:" << Rgb(rgb) << ";color:" << (luma > 140 ? "#000" : "#fff")
      << "\"" << (best ? " class=\"best\"" : "") << " title=\"median "
      << Fixed(cell["median_m"].get<double>(), 3) << " m, RMSE "
      << Fixed(cell["rmse_m"].get<double>(), 3) << " m, P90 "
      << Fixed(cell["p90_m"].get<double>(), 3) << " m, " << cell["count"].get<int64_t>()
      << " points\">" << Fixed(mean, 3) << "</td>";
  return out.str();
}

}  // namespace

std::string ComparisonHtml(const json& comparison) {
  const json& columns = comparison["columns"];
  std::ostringstream html;
  html << "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>Platform "
          "comparison — "
       << Escape(comparison.value("block", "")) << "</title><style>"
       << "body{font-family:sans-serif;margin:2em;max-width:70em;color:#222}"
       << "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
          "padding:.3em .6em;text-align:right}th{background:#eee}td.name,th.name{text-align:left}"
       << "td.best{outline:3px solid #000;outline-offset:-3px;font-weight:bold}td.none{color:#999}"
       << ".legend span{margin-right:1.5em}.legend i{display:inline-block;width:1em;height:1em;"
          "margin-right:.3em;vertical-align:middle}"
       << "</style></head><body>";
  html << "<h1>Platform comparison — " << Escape(comparison.value("block", "")) << "</h1>";
  html << "<p>Mean unsigned distance (m) from the reference LiDAR points to each job's mesh, per "
          "region, colour-ramped blue 0 m → red ≥ "
       << Fixed(kRampMaxM, 1)
       << " m. Framed: the best column of a row. Trend: how the mean moves from the first column "
          "to the last.</p>";
  html << "<table><tr><th class=\"name\">region</th>";
  for (const json& c : columns) {
    html << "<th>" << Escape(c["label"].get<std::string>()) << "<br><small>"
         << Escape(c["job"].get<std::string>()) << "</small></th>";
  }
  html << "<th>trend</th><th>last − first, m</th></tr>";
  auto row_html = [&](const json& row) {
    html << "<tr><td class=\"name\">" << Escape(row["name"].get<std::string>()) << "</td>";
    for (size_t c = 0; c < row["cells"].size(); ++c) {
      const bool best = row["best_column"].is_number() && row["best_column"].get<size_t>() == c;
      html << CellHtml(row["cells"][c], best);
    }
    html << "<td>" << Escape(row["trend"].get<std::string>()) << "</td><td>"
         << (row["change_m"].is_number() ? Fixed(row["change_m"].get<double>(), 3) : "–")
         << "</td></tr>";
  };
  for (const json& row : comparison["regions"]) row_html(row);
  row_html(comparison["overall"]);
  html << "</table>";

  html << "<h2>Mean distance per region</h2>" << Legend(columns) << MeanBarsSvg(comparison);
  html << "<h2>Distance histograms (all reference points)</h2>" << Legend(columns)
       << HistogramSvg(comparison);

  html << "<h2>Structure from motion</h2><table><tr><th class=\"name\">figure</th>";
  for (const json& c : columns) html << "<th>" << Escape(c["label"].get<std::string>()) << "</th>";
  html << "</tr>";
  for (const char* platform : {"aerial", "mms", "backpack"}) {
    html << "<tr><td class=\"name\">" << platform << " images registered / total</td>";
    for (const json& c : columns) {
      if (c["images"].contains(platform)) {
        html << "<td>" << c["images"][platform]["registered"].get<int64_t>() << " / "
             << c["images"][platform]["total"].get<int64_t>() << "</td>";
      } else {
        html << "<td class=\"none\">–</td>";
      }
    }
    html << "</tr>";
  }
  auto number_row = [&](const char* title, const char* key, int digits) {
    html << "<tr><td class=\"name\">" << title << "</td>";
    for (const json& c : columns) {
      html << (c[key].is_number() ? "<td>" + Fixed(c[key].get<double>(), digits) + "</td>"
                                  : std::string("<td class=\"none\">–</td>"));
    }
    html << "</tr>";
  };
  number_row("check-point RMSE, m", "check_points_rmse_m", 3);
  number_row("reprojection RMSE, px", "reprojection_rmse_px", 2);
  number_row("mesh faces", "mesh_faces", 0);
  html << "</table></body></html>\n";
  return html.str();
}

}  // namespace citymesh::api
