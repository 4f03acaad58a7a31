// citymesh-bench-dense-block: runs the dense stage (RunDense) on a simulated block with its sfm
// model and scores the depth maps against the true mesh: every valid pixel (subsampled) is
// back-projected into the block CRS (local + sfm/origin.json) and its distance to truth/mesh.ply
// measured. Prints one JSON line: per platform the median distance, the median GSD of the depth
// maps and their ratio (the fused-cloud goal is ≤ 0.5 GSD; these are the raw depth maps
// before fusion), plus the stage summary (valid fraction, seconds per megapixel, peak memory).
#include <Eigen/Core>
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>

#include "CLI/CLI.hpp"
#include "api/block.h"
#include "worker/dense/cloud/cloud.h"
#include "worker/dense/stereo/dense.h"
#include "worker/dense/stereo/depth_map.h"
#include "worker/evaluate/surface_distance.h"

namespace fs = std::filesystem;

int main(int argc, char** argv) {
  CLI::App app{"Dense stage on a simulated block, scored against the true mesh"};
  std::string dataset, model, out, mesh_path;
  int stride = 1, sample = 3;
  citymesh::dense::DenseOptions options;
  app.add_option("--dataset", dataset, "block folder (block.json, images, masks, truth)")
      ->required();
  app.add_option("--model", model, "sfm/ folder: COLMAP text model + origin.json")->required();
  app.add_option("--out", out, "output folder for depth/")->required();
  app.add_option("--truth-mesh", mesh_path, "default: <dataset>/truth/mesh.ply");
  int first = 0;
  app.add_option("--stride", stride, "process every stride-th registered image");
  app.add_option("--first", first, "start at this image index (task_index)");
  app.add_option("--sample", sample, "score every sample-th pixel in x and y");
  app.add_option("--max-neighbors", options.max_neighbors);
  app.add_option("--max-image-size", options.max_image_size_px);
  app.add_option("--min-agreeing", options.min_agreeing_views);
  app.add_option("--disparity-margin", options.rectify.disparity_margin);
  app.add_option("--agreement-relative", options.agreement_relative);
  app.add_option("--agreement-sigma", options.agreement_sigma);
  app.add_option("--max-disparities", options.rectify.max_disparities);
  app.add_option("--prefilter", options.sgm.prefilter_sigma_px);
  app.add_option("--uniqueness", options.sgm.uniqueness_ratio);
  app.add_option("--p1", options.sgm.p1);
  app.add_option("--p2", options.sgm.p2);
  app.add_option("--speckle-window", options.sgm.speckle_window_px);
  std::string matcher = "auto";
  app.add_option("--matcher", matcher, "rectified | auto | sweep");
  app.add_option("--reverse-diff", options.sweep.reverse_max_diff_labels);
  app.add_option("--label-step", options.sweep.label_step_px);
  app.add_option("--max-labels", options.sweep.max_labels);
  app.add_option("--max-sigma-gsd", options.sweep.max_sigma_gsd);
  app.add_option("--lr-diff", options.sgm.lr_max_diff_px);
  app.add_option("--max-view-angle", options.max_view_angle_deg);
  app.add_option("--min-tri-angle", options.min_triangulation_angle_deg);
  app.add_option("--max-tri-angle", options.max_triangulation_angle_deg);
  app.add_option("--min-shared", options.min_shared_points);
  app.add_option("--axial-min-angle", options.axial_min_triangulation_angle_deg);
  app.add_option("--axial-gsd-ratio", options.axial_max_gsd_ratio);
  CLI11_PARSE(app, argc, argv);
  using Matcher = citymesh::dense::DenseOptions::Matcher;
  if (matcher == "rectified") {
    options.matcher = Matcher::kRectified;
  } else if (matcher == "sweep") {
    options.matcher = Matcher::kSweep;
  } else if (matcher != "auto") {
    std::cerr << "--matcher: rectified, auto or sweep\n";
    return 1;
  }
  if (mesh_path.empty()) mesh_path = (fs::path(dataset) / "truth" / "mesh.ply").string();

  std::ifstream block_file(fs::path(dataset) / "block.json");
  std::string text((std::istreambuf_iterator<char>(block_file)), std::istreambuf_iterator<char>());
  auto block = citymesh::api::ParseBlockText(text);
  if (!block.ok()) {
    std::cerr << block.status() << "\n";
    return 1;
  }
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  {
    std::ifstream in(fs::path(model) / "origin.json");
    if (in) {
      const nlohmann::json j = nlohmann::json::parse(in);
      for (int i = 0; i < 3; ++i) origin[i] = j.at("origin").at(i).get<double>();
    }
  }
  citymesh::dense::DenseInputs inputs;
  inputs.block = &*block;
  inputs.dataset_dir = dataset;
  inputs.model_dir = model;
  inputs.output_dir = out;
  inputs.task_count = stride;
  inputs.task_index = first;
  citymesh::JsonLinesProgress progress(stderr);
  auto summary = citymesh::dense::RunDense(options, inputs, progress);
  if (!summary.ok()) {
    std::cerr << summary.status() << "\n";
    return 1;
  }
  auto mesh = citymesh::dense::ReadMeshPly(mesh_path);
  if (!mesh.ok()) {
    std::cerr << mesh.status() << "\n";
    return 1;
  }
  auto index = citymesh::evaluate::SurfaceDistanceIndex::Build(*mesh);
  if (!index.ok()) {
    std::cerr << index.status() << "\n";
    return 1;
  }
  struct PlatformScore {
    std::vector<double> distances, gsd;
    int maps = 0;
    double valid = 0;
  };
  std::map<std::string, PlatformScore> scores;
  for (const auto& image : summary->per_image) {
    auto map = citymesh::dense::ReadDepthMap(out, image.image);
    if (!map.ok()) continue;
    std::vector<Eigen::Vector3d> points;
    std::vector<double> gsd;
    for (int r = 0; r < map->height; r += sample) {
      for (int c = 0; c < map->width; c += sample) {
        const float z = map->depth.at<float>(r, c);
        if (z <= 0) continue;
        const Eigen::Vector3d cam((c + 0.5 - map->cx) / map->fx * z,
                                  (r + 0.5 - map->cy) / map->fy * z, z);
        points.push_back(map->world_from_cam * cam + map->center + origin);
        gsd.push_back(z / map->fx);
      }
    }
    auto d = (*index)->Distances(points);
    if (!d.ok()) continue;
    PlatformScore& s = scores[image.platform];
    s.distances.insert(s.distances.end(), d->begin(), d->end());
    s.gsd.insert(s.gsd.end(), gsd.begin(), gsd.end());
    ++s.maps;
    s.valid += map->valid_fraction;
  }
  auto median = [](std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  };
  auto quantile = [](std::vector<double> v, double q) {
    if (v.empty()) return 0.0;
    const size_t k = static_cast<size_t>(q * (v.size() - 1));
    std::nth_element(v.begin(), v.begin() + k, v.end());
    return v[k];
  };
  nlohmann::json platforms = nlohmann::json::object();
  for (const auto& [name, s] : scores) {
    const double md = median(s.distances), mg = median(s.gsd);
    long within_gsd = 0;
    for (size_t i = 0; i < s.distances.size(); ++i) within_gsd += s.distances[i] <= s.gsd[i];
    platforms[name] = {{"depth_maps", s.maps},
                       {"mean_valid_fraction", s.maps ? s.valid / s.maps : 0.0},
                       {"points_scored", s.distances.size()},
                       {"median_distance_m", md},
                       {"p90_distance_m", quantile(s.distances, 0.9)},
                       {"median_gsd_m", mg},
                       {"median_distance_over_gsd", mg > 0 ? md / mg : 0.0},
                       {"share_within_1_gsd",
                        s.distances.empty() ? 0.0 : double(within_gsd) / s.distances.size()}};
  }
  nlohmann::json summary_json = summary->ToJson();
  std::ofstream(fs::path(out) / "dense_summary.json") << summary_json.dump(1) << "\n";
  summary_json.erase("per_image");
  std::cout << nlohmann::json{{"bench", "dense/block"},
                              {"dataset", dataset},
                              {"matcher", matcher},
                              {"platforms", platforms},
                              {"summary", summary_json}}
                   .dump()
            << std::endl;
  return 0;
}
