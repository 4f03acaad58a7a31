#include "worker/evaluate/report_html.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "worker/evaluate/cmd_cloud.h"
#include "worker/sfm/model/camera.h"

namespace citymesh::evaluate {
namespace {

const cv::Scalar kInk(40, 40, 40);
const cv::Scalar kGrid(215, 215, 215);

cv::Scalar Bgr(const std::array<uint8_t, 3>& rgb) { return cv::Scalar(rgb[2], rgb[1], rgb[0]); }

std::string Png(const cv::Mat& image) {
  std::vector<uint8_t> bytes;
  if (!cv::imencode(".png", image, bytes)) return "";
  return std::string(bytes.begin(), bytes.end());
}

std::string Fixed(double v, int digits) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.*f", digits, v);
  return buffer;
}

void Text(cv::Mat& image, const std::string& text, cv::Point at, double scale = 0.45,
          const cv::Scalar& colour = kInk) {
  cv::putText(image, text, at, cv::FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv::LINE_AA);
}

// A horizontal colour bar 0..ramp_max_m with ticks, at the bottom of `image`.
void Legend(cv::Mat& image, double ramp_max_m, int y) {
  const int x0 = 60, x1 = std::min(image.cols - 60, x0 + 400);
  for (int x = x0; x <= x1; ++x) {
    const double d = ramp_max_m * (x - x0) / (x1 - x0);
    cv::line(image, {x, y}, {x, y + 12}, Bgr(DistanceColour(d, ramp_max_m)));
  }
  for (int k = 0; k <= 4; ++k) {
    const int x = x0 + (x1 - x0) * k / 4;
    Text(image, Fixed(ramp_max_m * k / 4, 2) + (k == 4 ? " m+" : ""), {x - 14, y + 28}, 0.4);
  }
}

}  // namespace

std::string HistogramPng(const DistanceStats& stats, double ramp_max_m, int width_px) {
  const int bins = static_cast<int>(stats.histogram.size());
  if (bins == 0 || stats.count == 0) return "";
  const int height = width_px * 9 / 20, left = 70, right = 20, top = 30, bottom = 60;
  cv::Mat image(height, width_px, CV_8UC3, cv::Scalar(255, 255, 255));
  // One more bar for the distances beyond the histogram.
  const int bars = bins + 1;
  int64_t peak = stats.above_histogram;
  for (int64_t c : stats.histogram) peak = std::max(peak, c);
  const double plot_w = width_px - left - right, plot_h = height - top - bottom;
  for (int k = 0; k <= 4; ++k) {
    const int y = top + static_cast<int>(plot_h * (4 - k) / 4);
    cv::line(image, {left, y}, {width_px - right, y}, kGrid);
    Text(image, Fixed(100.0 * peak * k / 4 / stats.count, 1) + "%", {8, y + 4}, 0.4);
  }
  const double bin_w = stats.histogram_max_m / bins;
  for (int b = 0; b < bars; ++b) {
    const int64_t c = b < bins ? stats.histogram[b] : stats.above_histogram;
    const int x0 = left + static_cast<int>(plot_w * b / bars) + 1;
    const int x1 = left + static_cast<int>(plot_w * (b + 1) / bars) - 1;
    const int y = top + static_cast<int>(plot_h * (1.0 - double(c) / std::max<int64_t>(peak, 1)));
    const double centre = b < bins ? (b + 0.5) * bin_w : stats.histogram_max_m;
    cv::rectangle(image, {x0, y}, {x1, top + static_cast<int>(plot_h)},
                  Bgr(DistanceColour(centre, ramp_max_m)), cv::FILLED);
  }
  for (int b = 0; b < bins; b += std::max(1, bins / 5)) {
    const int x = left + static_cast<int>(plot_w * b / bars);
    Text(image, Fixed(b * bin_w, 2), {x - 12, height - bottom + 18}, 0.4);
  }
  Text(image, ">=" + Fixed(stats.histogram_max_m, 1),
       {left + static_cast<int>(plot_w * bins / bars), height - bottom + 18}, 0.4);
  Text(image,
       "unsigned distance to the mesh (m); share of " + std::to_string(stats.count) +
           " reference points",
       {left, height - 16});
  return Png(image);
}

std::string RegionBarsPng(const std::vector<RegionDistances>& regions, double ramp_max_m,
                          int width_px) {
  if (regions.empty()) return "";
  const int row = 34, top = 30, left = 190, right = 80;
  const int height = top + row * static_cast<int>(regions.size()) + 50;
  cv::Mat image(height, width_px, CV_8UC3, cv::Scalar(255, 255, 255));
  double scale_max = 0;
  for (const RegionDistances& r : regions) scale_max = std::max(scale_max, r.stats.p90);
  scale_max = std::max(0.05, std::min(scale_max, 2 * ramp_max_m));
  const double plot_w = width_px - left - right;
  for (int k = 0; k <= 4; ++k) {
    const int x = left + static_cast<int>(plot_w * k / 4);
    cv::line(image, {x, top - 6}, {x, height - 44}, kGrid);
    Text(image, Fixed(scale_max * k / 4, 2), {x - 12, height - 26}, 0.4);
  }
  for (size_t i = 0; i < regions.size(); ++i) {
    const DistanceStats& s = regions[i].stats;
    const int y = top + static_cast<int>(i) * row;
    Text(image, regions[i].region.name, {8, y + 16});
    if (s.count == 0) {
      Text(image, "no reference points", {left + 4, y + 16}, 0.4);
      continue;
    }
    const auto w = [&](double v) {
      return static_cast<int>(plot_w * std::min(v, scale_max) / scale_max);
    };
    // P90 as a light bar behind the mean.
    cv::rectangle(image, {left, y + 4}, {left + w(s.p90), y + row - 8}, cv::Scalar(225, 225, 225),
                  cv::FILLED);
    cv::rectangle(image, {left, y + 8}, {left + std::max(1, w(s.mean)), y + row - 12},
                  Bgr(DistanceColour(s.mean, ramp_max_m)), cv::FILLED);
    Text(image, Fixed(s.mean, 3) + " m", {left + w(s.p90) + 6, y + 18}, 0.4);
  }
  Text(image, "mean (coloured) and P90 (grey) unsigned distance, m", {left, height - 6}, 0.4);
  return Png(image);
}

std::string TopViewPng(const std::vector<Eigen::Vector3d>& points,
                       const std::vector<double>& distances, double ramp_max_m, int width_px) {
  if (points.empty()) return "";
  Eigen::Vector3d lo = points[0], hi = points[0];
  for (const Eigen::Vector3d& p : points) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  const double span_x = std::max(hi.x() - lo.x(), 1e-3), span_y = std::max(hi.y() - lo.y(), 1e-3);
  const int margin = 20, legend = 50;
  const double px_per_m = (width_px - 2 * margin) / span_x;
  // Tall blocks are shrunk to 1.2 widths so the page stays readable.
  const int plot_h = std::clamp(static_cast<int>(span_y * px_per_m), 50, width_px * 6 / 5);
  const double scale = std::min(px_per_m, (plot_h) / span_y);
  cv::Mat image(plot_h + 2 * margin + legend, width_px, CV_8UC3, cv::Scalar(255, 255, 255));
  std::vector<size_t> order(points.size());
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(),
            [&](size_t a, size_t b) { return points[a].z() < points[b].z(); });
  const int radius = std::clamp(static_cast<int>(scale * 0.1), 1, 3);  // ~10 cm footprints
  for (size_t i : order) {
    const int x = margin + static_cast<int>((points[i].x() - lo.x()) * scale);
    const int y = margin + static_cast<int>((hi.y() - points[i].y()) * scale);  // north up
    cv::circle(image, {x, y}, radius, Bgr(DistanceColour(distances[i], ramp_max_m)), cv::FILLED);
  }
  // Scale bar of a round length near a fifth of the width.
  const double bar_m = std::pow(10.0, std::floor(std::log10(span_x / 5)));
  const int bar_px = static_cast<int>(bar_m * scale);
  const int by = plot_h + 2 * margin + 8;
  cv::line(image, {width_px - margin - bar_px, by}, {width_px - margin, by}, kInk, 2);
  Text(image, Fixed(bar_m, bar_m < 1 ? 1 : 0) + " m", {width_px - margin - bar_px, by + 18}, 0.4);
  Text(image, "N", {width_px - margin - 8, margin + 12});
  Legend(image, ramp_max_m, by);
  return Png(image);
}

std::string CameraViewPng(const std::vector<Eigen::Vector3d>& points,
                          const std::vector<double>& distances, double ramp_max_m,
                          const ViewCamera& camera, int width_px) {
  const sfm::Intrinsics intrinsics = sfm::Intrinsics::FromSensor(camera.sensor);
  if (intrinsics.width <= 0 || intrinsics.height <= 0) return "";
  const sfm::Pose pose{camera.world_from_cam, camera.center};
  const double s = double(width_px) / intrinsics.width;
  const int height = std::max(1, static_cast<int>(intrinsics.height * s));
  cv::Mat depth(height, width_px, CV_32F, cv::Scalar(std::numeric_limits<float>::infinity()));
  cv::Mat image(height + 50, width_px, CV_8UC3, cv::Scalar(30, 30, 30));
  image.rowRange(height, height + 50).setTo(cv::Scalar(255, 255, 255));
  const int radius = 2;
  for (size_t i = 0; i < points.size(); ++i) {
    const double z = (camera.world_from_cam.transpose() * (points[i] - camera.center)).z();
    if (!(z > 0.3)) continue;
    const std::optional<Eigen::Vector2d> uv = sfm::ProjectWorldPoint(intrinsics, pose, points[i]);
    if (!uv) continue;
    const int cx = static_cast<int>(uv->x() * s), cy = static_cast<int>(uv->y() * s);
    if (cx < 0 || cy < 0 || cx >= width_px || cy >= height) continue;
    const cv::Scalar colour = Bgr(DistanceColour(distances[i], ramp_max_m));
    for (int y = std::max(0, cy - radius); y <= std::min(height - 1, cy + radius); ++y) {
      for (int x = std::max(0, cx - radius); x <= std::min(width_px - 1, cx + radius); ++x) {
        float& d = depth.at<float>(y, x);
        if (z < d) {
          d = static_cast<float>(z);
          image.at<cv::Vec3b>(y, x) = cv::Vec3b(colour[0], colour[1], colour[2]);
        }
      }
    }
  }
  Legend(image, ramp_max_m, height + 8);
  return Png(image);
}

std::optional<ViewCamera> ChooseStreetCamera(const std::vector<ViewCamera>& cameras,
                                             const std::vector<Eigen::Vector3d>& points,
                                             int max_candidates) {
  if (cameras.empty() || points.empty()) return std::nullopt;
  // A few thousand points are enough to rank views.
  const size_t step = std::max<size_t>(1, points.size() / 4000);
  for (api::Platform platform :
       {api::Platform::kMms, api::Platform::kBackpack, api::Platform::kAerial}) {
    std::vector<const ViewCamera*> candidates;
    for (const ViewCamera& c : cameras) {
      if (c.sensor.platform == platform) candidates.push_back(&c);
    }
    if (candidates.empty()) continue;
    const size_t stride = std::max<size_t>(1, candidates.size() / max_candidates);
    const ViewCamera* best = nullptr;
    int best_count = 0;
    for (size_t k = 0; k < candidates.size(); k += stride) {
      const ViewCamera& c = *candidates[k];
      const sfm::Intrinsics intrinsics = sfm::Intrinsics::FromSensor(c.sensor);
      const sfm::Pose pose{c.world_from_cam, c.center};
      int count = 0;
      for (size_t i = 0; i < points.size(); i += step) {
        const auto uv = sfm::ProjectWorldPoint(intrinsics, pose, points[i], 0.3);
        if (uv && uv->x() >= 0 && uv->y() >= 0 && uv->x() < intrinsics.width &&
            uv->y() < intrinsics.height) {
          ++count;
        }
      }
      if (count > best_count) {
        best_count = count;
        best = &c;
      }
    }
    if (best != nullptr) return *best;
  }
  return std::nullopt;
}

namespace {

std::string Escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

std::string Base64(const std::string& bytes) {
  static const char* kAlphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  for (size_t i = 0; i < bytes.size(); i += 3) {
    uint32_t v = static_cast<uint8_t>(bytes[i]) << 16;
    if (i + 1 < bytes.size()) v |= static_cast<uint8_t>(bytes[i + 1]) << 8;
    if (i + 2 < bytes.size()) v |= static_cast<uint8_t>(bytes[i + 2]);
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += i + 1 < bytes.size() ? kAlphabet[(v >> 6) & 63] : '=';
    out += i + 2 < bytes.size() ? kAlphabet[v & 63] : '=';
  }
  return out;
}

// A number cell: metres with millimetres, other values as JSON prints them, "–" when absent.
std::string Cell(const nlohmann::json& parent, const std::string& key, int digits = 3) {
  if (!parent.is_object() || !parent.contains(key) || parent[key].is_null()) return "<td>–</td>";
  const nlohmann::json& v = parent[key];
  if (v.is_number_float()) return "<td>" + Fixed(v.get<double>(), digits) + "</td>";
  if (v.is_string()) return "<td>" + Escape(v.get<std::string>()) + "</td>";
  return "<td>" + Escape(v.dump()) + "</td>";
}

void Figure(std::ostringstream& html, const std::string& png, const std::string& alt,
            const std::string& caption) {
  if (png.empty()) return;
  html << "<figure><img alt=\"" << Escape(alt) << "\" src=\"data:image/png;base64," << Base64(png)
       << "\"><figcaption>" << Escape(caption) << "</figcaption></figure>\n";
}

}  // namespace

std::string RenderReportHtml(const nlohmann::json& report, const ReportFigures& figures) {
  const nlohmann::json empty = nlohmann::json::object();
  const nlohmann::json& sfm = report.contains("sfm") ? report["sfm"] : empty;
  const nlohmann::json& mesh = report.contains("mesh") ? report["mesh"] : empty;
  std::ostringstream html;
  html << "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n<title>citymesh "
          "accuracy report – "
       << Escape(report.value("block", "")) << "</title>\n<style>\n"
       << "body{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}\n"
       << "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid "
          "#ccc;padding:3px 8px;text-align:right}th{background:#f0f0f0}td:first-child,"
          "th:first-child{text-align:left}\nfigure{margin:1em 0}img{max-width:100%}\n"
       << "figcaption{font-size:90%;color:#555}\n</style></head><body>\n";
  html << "<h1>Accuracy report: " << Escape(report.value("block", "")) << "</h1>\n";
  html << "<p>Job " << Escape(report.value("job", "–")) << ", CRS "
       << Escape(report.value("crs", ""))
       << ". Distances are unsigned, from each reference point to the nearest mesh triangle, in "
          "metres.</p>\n";

  // Summary.
  const nlohmann::json& overall = mesh.value("overall", empty);
  html << "<h2>Summary</h2>\n<table><tr><th>figure</th><th>value</th></tr>\n";
  html << "<tr><td>reference points</td>" << Cell(mesh.value("reference", empty), "points")
       << "</tr>\n";
  html << "<tr><td>mean distance to the mesh (m)</td>" << Cell(overall, "mean_m") << "</tr>\n";
  html << "<tr><td>median / P90 (m)</td><td>" << Fixed(overall.value("median_m", 0.0), 3) << " / "
       << Fixed(overall.value("p90_m", 0.0), 3) << "</td></tr>\n";
  html << "<tr><td>SfM reprojection RMSE (px)</td>" << Cell(sfm, "reprojection_rmse_px")
       << "</tr>\n";
  html << "<tr><td>check-point RMSE 3D (m)</td>" << Cell(sfm.value("check_points", empty), "rmse_m")
       << "</tr>\n</table>\n";

  // SfM per platform.
  html << "<h2>Structure from motion</h2>\n<table><tr><th>platform</th><th>images</th>"
          "<th>registered</th><th>reprojection RMSE (px)</th></tr>\n";
  const nlohmann::json& images = sfm.value("images", empty);
  const nlohmann::json& reprojection = sfm.value("reprojection_rmse_px_by_platform", empty);
  for (const auto& [platform, counts] : images.items()) {
    html << "<tr><td>" << Escape(platform) << "</td>" << Cell(counts, "total")
         << Cell(counts, "registered") << Cell(reprojection, platform, 3) << "</tr>\n";
  }
  html << "</table>\n<p>Tie points: " << sfm.value("tie_points", 0)
       << "; cross-platform links (aerial–terrestrial tracks): "
       << sfm.value("cross_platform_links", 0) << ".</p>\n";

  // Ground control and check points.
  for (const char* kind : {"check_points", "control_points"}) {
    const nlohmann::json& section = sfm.value(kind, empty);
    if (section.empty()) continue;
    html << "<h3>" << (std::string(kind) == "check_points" ? "Check points" : "Control points")
         << "</h3>\n<table><tr><th>point</th><th>dX</th><th>dY</th><th>dZ</th>"
            "<th>horizontal</th><th>3D</th></tr>\n";
    for (const nlohmann::json& p : section.value("points", nlohmann::json::array())) {
      html << "<tr><td>" << Escape(p.value("id", "")) << "</td>" << Cell(p, "dx_m")
           << Cell(p, "dy_m") << Cell(p, "dz_m") << Cell(p, "horizontal_m") << Cell(p, "d3_m")
           << "</tr>\n";
    }
    html << "<tr><th>RMSE (" << section.value("count", 0) << ")</th><th></th><th></th><th>"
         << Fixed(section.value("rmse_vertical_m", 0.0), 3) << "</th><th>"
         << Fixed(section.value("rmse_horizontal_m", 0.0), 3) << "</th><th>"
         << Fixed(section.value("rmse_m", 0.0), 3) << "</th></tr>\n</table>\n";
  }

  // Cloud-to-mesh distances.
  html << "<h2>Reference cloud to mesh</h2>\n<table><tr><th>region</th><th>points</th><th>mean</th>"
          "<th>median</th><th>RMSE</th><th>P90</th><th>P95</th><th>max</th></tr>\n";
  std::vector<std::pair<std::string, nlohmann::json>> rows;
  for (const nlohmann::json& r : mesh.value("regions", nlohmann::json::array())) {
    rows.emplace_back(r.value("name", ""), r.value("cmd", empty));
  }
  rows.emplace_back("all reference points", overall);
  for (const auto& [name, s] : rows) {
    html << "<tr><td>" << Escape(name) << "</td>" << Cell(s, "count") << Cell(s, "mean_m")
         << Cell(s, "median_m") << Cell(s, "rmse_m") << Cell(s, "p90_m") << Cell(s, "p95_m")
         << Cell(s, "max_m") << "</tr>\n";
  }
  html << "</table>\n";
  Figure(html, figures.region_bars_png, "per-region bars", "Mean and P90 distance per region.");
  Figure(html, figures.histogram_png, "histogram", "Histogram of the distances, 0–1 m.");
  Figure(html, figures.top_view_png, "heat map from above",
         "Reference points from above, coloured by distance (blue 0 m, red ≥ ramp end).");
  Figure(html, figures.street_view_png, "heat map from the street", figures.street_view_caption);

  // Truth.
  if (sfm.contains("truth")) {
    html << "<h2>Against simulator truth</h2>\n<table><tr><th>platform</th><th>images</th>"
            "<th>centre RMSE (m)</th><th>rotation RMSE (°)</th></tr>\n";
    for (const auto& [platform, e] : sfm["truth"].items()) {
      html << "<tr><td>" << Escape(platform) << "</td>" << Cell(e, "images")
           << Cell(e, "center_rmse_m", 4) << Cell(e, "rotation_rmse_deg", 4) << "</tr>\n";
    }
    html << "</table>\n";
  }
  if (report.contains("cloud") && report["cloud"].contains("truth")) {
    html << "<table><tr><th>fused points of</th><th>points</th><th>median to true surface (m)</th>"
            "<th>P90 (m)</th></tr>\n";
    for (const auto& [platform, s] : report["cloud"]["truth"].items()) {
      html << "<tr><td>" << Escape(platform) << "</td>" << Cell(s, "count") << Cell(s, "median_m")
           << Cell(s, "p90_m") << "</tr>\n";
    }
    html << "</table>\n";
  }
  if (mesh.contains("truth")) {
    const nlohmann::json& t = mesh["truth"];
    html << "<p>Mesh area inside the regions' box: " << Fixed(t.value("area_m2", 0.0), 1)
         << " m² against " << Fixed(t.value("true_area_m2", 0.0), 1) << " m² true (ratio "
         << Fixed(t.value("area_ratio", 0.0), 3) << "); mesh vertices to the true surface: median "
         << Fixed(t.value("vertex_median_m", 0.0), 3) << " m, P90 "
         << Fixed(t.value("vertex_p90_m", 0.0), 3) << " m.</p>\n";
  }

  // Stages.
  html << "<h2>Stages</h2>\n<table><tr><th>stage</th><th>tasks</th><th>seconds</th>"
          "<th>CPU seconds</th><th>peak memory (MB)</th></tr>\n";
  for (const nlohmann::json& s : report.value("stages", nlohmann::json::array())) {
    html << "<tr><td>" << Escape(s.value("name", "")) << "</td>" << Cell(s, "tasks")
         << Cell(s, "seconds", 1) << Cell(s, "cpu_seconds", 1) << Cell(s, "peak_rss_mb", 0)
         << "</tr>\n";
  }
  html << "</table>\n<p><small>citymesh evaluate, report format "
       << Escape(report.value("format", "")) << "</small></p>\n</body></html>\n";
  return html.str();
}

}  // namespace citymesh::evaluate
