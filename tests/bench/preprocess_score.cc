// citymesh-preprocess-score: scores the pre-processing stages of a run against the simulator's
// truth (issue 7 Must show; tests/bench/bench_preprocess.sh).
//   planes  select/selection.json against truth/planes.json: a true façade is found when a
//           detected façade has its normal within --max-angle-deg, its centre within
//           --max-offset-m of the true plane, and its rectangle overlaps at least --min-overlap
//           of the true rectangle. Only observable true planes count: at least two aerial images
//           from different stations (true poses) each see --min-visible of the façade's 1 m
//           grid points (inside the image, the camera on the plane's outer side at most 80° off
//           its normal, no face of truth/mesh.ply in between: Embree rays). A façade fewer
//           than two stations see cannot be triangulated into any aerial cloud; a façade whose
//           centre merely projects into one image (this tool's count before, printed as
//           `centre_in_view_planes`) may be hidden behind the building across the street.
//   moving  mask/<image>.png (0 = masked) minus the platform mask, against
//           truth/moving/<platform>/<image>.png (255 = moving): pixel recall and precision per
//           platform over every MMS and backpack image of the block.
#include <CLI/CLI.hpp>
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "worker/dense/cloud/cloud.h"
#include "worker/texture/visibility.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

Eigen::Vector3d V(const json& j) { return {j.at(0).get<double>(), j.at(1).get<double>(), j.at(2).get<double>()}; }

struct Rect {
  Eigen::Vector3d n, u, v;
  double d = 0, u0 = 0, u1 = 0, v0 = 0, v1 = 0;
};

Rect MakeRect(const Eigen::Vector3d& n, double d, const std::vector<Eigen::Vector3d>& corners,
              const Eigen::Vector3d& u, const Eigen::Vector3d& v) {
  Rect r{n, u, v, d, 1e300, -1e300, 1e300, -1e300};
  for (const Eigen::Vector3d& c : corners) {
    r.u0 = std::min(r.u0, c.dot(u)), r.u1 = std::max(r.u1, c.dot(u));
    r.v0 = std::min(r.v0, c.dot(v)), r.v1 = std::max(r.v1, c.dot(v));
  }
  return r;
}

int Planes(const fs::path& selection_file, const fs::path& block_dir, double max_angle_deg,
           double max_offset_m, double min_overlap, double min_visible) {
  const json sel = json::parse(std::ifstream(selection_file));
  const json truth = json::parse(std::ifstream(block_dir / "truth" / "planes.json"));
  const json cams = json::parse(std::ifstream(block_dir / "truth" / "cameras.json"));
  const Eigen::Vector3d origin =
      V(json::parse(std::ifstream(selection_file.parent_path().parent_path() / "sfm" / "origin.json")).at("origin"));
  std::map<std::string, json> sensors;
  for (const json& s : cams.at("sensors")) sensors[s.at("id")] = s;
  struct Det { Eigen::Vector3d n, centre; std::vector<Eigen::Vector3d> corners; };
  std::vector<Det> dets;
  for (const json& p : sel.at("planes")) {
    if (p.at("kind") != "facade") continue;
    Det d{V(p.at("normal")), V(p.at("centre")) + origin, {}};
    for (const json& c : p.at("corners")) d.corners.push_back(V(c) + origin);
    dets.push_back(d);
  }
  // The true surface in a frame near the block (Embree works in float).
  absl::StatusOr<citymesh::dense::TriangleMesh> mesh =
      citymesh::dense::ReadMeshPly(block_dir / "truth" / "mesh.ply");
  if (!mesh.ok()) throw std::runtime_error(std::string(mesh.status().message()));
  const Eigen::Vector3d shift = mesh->vertices.empty() ? Eigen::Vector3d::Zero() : mesh->vertices[0];
  for (Eigen::Vector3d& v : mesh->vertices) v -= shift;
  const citymesh::texture::Visibility visibility(*mesh);
  int observable = 0, centre_in_view = 0, found = 0, total = 0;
  double angle_sum = 0, angle_max = 0;
  json missed = json::array();
  for (const json& t : truth.at("planes")) {
    ++total;
    const Eigen::Vector3d n = V(t.at("normal"));
    const double d = t.at("d").get<double>();
    std::vector<Eigen::Vector3d> corners;
    for (const json& c : t.at("corners")) corners.push_back(V(c));
    Eigen::Vector3d centre = Eigen::Vector3d::Zero();
    for (const Eigen::Vector3d& c : corners) centre += c / corners.size();
    int seen = 0;  // images the centre projects into (the old measure)
    // Grid points on the façade, 1 m apart, 0.25 m inside its edges.
    Eigen::Vector3d u = Eigen::Vector3d::UnitZ().cross(n).normalized();
    const Eigen::Vector3d v = n.cross(u).normalized();
    const Rect tr = MakeRect(n, d, corners, u, v);
    std::vector<Eigen::Vector3d> grid;
    for (double a = tr.u0 + 0.25; a <= tr.u1 - 0.25; a += 1.0) {
      for (double b = tr.v0 + 0.25; b <= tr.v1 - 0.25; b += 1.0) grid.push_back(a * u + b * v + d * n);
    }
    std::vector<Eigen::Vector3d> stations;  // centres of the images that see enough of it
    for (const json& im : cams.at("images")) {
      const json& s = sensors.at(im.at("sensor"));
      if (s.at("platform") != "aerial") continue;
      const Eigen::Vector3d c = V(im.at("center"));
      Eigen::Matrix3d r;
      for (int i = 0; i < 3; ++i) r.row(i) = V(im.at("world_from_cam").at(i)).transpose();
      auto project = [&](const Eigen::Vector3d& p) {
        const Eigen::Vector3d x = r.transpose() * (p - c);
        if (x.z() <= 0) return false;
        const double px = s.at("fx").get<double>() * x.x() / x.z() + s.at("cx").get<double>();
        const double py = s.at("fy").get<double>() * x.y() / x.z() + s.at("cy").get<double>();
        return px >= 0 && py >= 0 && px < s.at("width").get<double>() && py < s.at("height").get<double>();
      };
      if (n.dot((c - centre).normalized()) < std::cos(80 * M_PI / 180)) continue;
      if (project(centre)) ++seen;
      int visible = 0;
      for (const Eigen::Vector3d& g : grid) {
        if (project(g) && visibility.Visible(c - shift, g + 0.05 * n - shift)) ++visible;
      }
      if (!grid.empty() && visible >= min_visible * grid.size()) {
        bool new_station = true;
        for (const Eigen::Vector3d& other : stations) new_station &= (other - c).norm() > 1.0;
        if (new_station) stations.push_back(c);
      }
    }
    if (seen > 0) ++centre_in_view;
    if (stations.size() < 2) continue;
    ++observable;
    double best_angle = 1e9;
    for (const Det& det : dets) {
      const double angle = std::acos(std::clamp(det.n.dot(n), -1.0, 1.0)) * 180 / M_PI;
      if (angle > max_angle_deg || std::abs(n.dot(det.centre) - d) > max_offset_m) continue;
      const Rect dr = MakeRect(n, d, det.corners, u, v);
      const double ou = std::max(0.0, std::min(tr.u1, dr.u1) - std::max(tr.u0, dr.u0));
      const double ov = std::max(0.0, std::min(tr.v1, dr.v1) - std::max(tr.v0, dr.v0));
      const double area = (tr.u1 - tr.u0) * (tr.v1 - tr.v0);
      if (area > 0 && ou * ov / area >= min_overlap) best_angle = std::min(best_angle, angle);
    }
    if (best_angle < 1e9) {
      ++found;
      angle_sum += best_angle;
      angle_max = std::max(angle_max, best_angle);
    } else {
      missed.push_back({{"building", t.at("building")},
                        {"normal", t.at("normal")},
                        {"aerial_views", seen},
                        {"aerial_stations", stations.size()}});
    }
  }
  std::cout << json({{"true_planes", total},
                     {"centre_in_view_planes", centre_in_view},
                     {"observable_planes", observable},
                     {"min_visible", min_visible},
                     {"detected_facades", dets.size()},
                     {"found", found},
                     {"found_fraction", observable ? double(found) / observable : 0},
                     {"normal_error_mean_deg", found ? angle_sum / found : 0},
                     {"normal_error_max_deg", angle_max},
                     {"missed", missed}})
                   .dump()
            << "\n";
  return 0;
}

int Moving(const fs::path& mask_dir, const fs::path& block_dir) {
  const json block = json::parse(std::ifstream(block_dir / "block.json"));
  std::map<std::string, json> sensors;
  for (const json& s : block.at("sensors")) sensors[s.at("id")] = s;
  struct Counts { int64_t tp = 0, fp = 0, fn = 0; int images = 0, masks = 0; };
  std::map<std::string, Counts> per;
  for (const json& im : block.at("images")) {
    const json& s = sensors.at(im.at("sensor"));
    const std::string platform = s.at("platform");
    if (platform == "aerial") continue;
    const std::string file = im.at("file");
    const fs::path stem = fs::path(file).filename().replace_extension(".png");
    cv::Mat truth = cv::imread((block_dir / "truth" / "moving" / platform / stem).string(), cv::IMREAD_GRAYSCALE);
    if (truth.empty()) continue;
    cv::Mat platform_mask(truth.size(), CV_8U, cv::Scalar(255));
    if (s.contains("mask") && s.at("mask").is_string()) {
      platform_mask = cv::imread((block_dir / s.at("mask").get<std::string>()).string(), cv::IMREAD_GRAYSCALE);
    }
    cv::Mat predicted(truth.size(), CV_8U, cv::Scalar(0));
    const fs::path mask_file = mask_dir / (file + ".png");
    Counts& c = per[platform];
    ++c.images;
    if (fs::exists(mask_file)) {
      cv::Mat m = cv::imread(mask_file.string(), cv::IMREAD_GRAYSCALE);
      predicted = (m != 255) & (platform_mask == 255);
      ++c.masks;
    }
    const cv::Mat t = (truth == 255) & (platform_mask == 255);
    c.tp += cv::countNonZero(predicted & t);
    c.fp += cv::countNonZero(predicted & ~t);
    c.fn += cv::countNonZero(~predicted & t);
  }
  json out = json::object();
  for (const auto& [platform, c] : per) {
    out[platform] = {{"images", c.images}, {"masks", c.masks},
                     {"true_pixels", c.tp + c.fn}, {"detected_pixels", c.tp + c.fp},
                     {"recall", c.tp + c.fn ? double(c.tp) / (c.tp + c.fn) : 0},
                     {"precision", c.tp + c.fp ? double(c.tp) / (c.tp + c.fp) : 0}};
  }
  std::cout << out.dump() << "\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Scores select/mask outputs against the simulator's truth"};
  app.require_subcommand(1);
  fs::path selection, block, masks;
  double max_angle = 5, max_offset = 0.5, min_overlap = 0.3, min_visible = 0.3;
  CLI::App* planes = app.add_subcommand("planes", "found true façade planes");
  planes->add_option("--selection", selection, "RUN/select/selection.json (RUN/sfm/origin.json beside)")->required();
  planes->add_option("--block", block, "the simulated block folder")->required();
  planes->add_option("--max-angle-deg", max_angle);
  planes->add_option("--max-offset-m", max_offset);
  planes->add_option("--min-overlap", min_overlap);
  planes->add_option("--min-visible", min_visible,
                     "share of a façade an aerial image must see (of two stations) to count");
  CLI::App* moving = app.add_subcommand("moving", "moving-object masks against the true ones");
  moving->add_option("--masks", masks, "RUN/mask")->required();
  moving->add_option("--block", block, "the simulated block folder")->required();
  CLI11_PARSE(app, argc, argv);
  try {
    if (*planes) return Planes(selection, block, max_angle, max_offset, min_overlap, min_visible);
    return Moving(masks, block);
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
  }
}
