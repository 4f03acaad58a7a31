#include "worker/sfm/reconstruct/aerial_surface.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>

#include "absl/strings/str_cat.h"
#include "worker/dense/cloud/cloud.h"
#include "worker/dense/cloud/ply.h"
#include "worker/dense/stereo/dense.h"
#include "worker/dense/stereo/rectify.h"
#include "worker/dense/stereo/sgm.h"

namespace citymesh::sfm {

absl::Status AerialSurfaceOptions::Check() const {
  auto bad = [](std::string_view field, std::string_view rule) {
    return absl::InvalidArgumentError(
        absl::StrCat("AerialSurfaceOptions.", std::string(field), ": ", std::string(rule)));
  };
  if (max_neighbors < 0) return bad("max_neighbors", "must be >= 0 (0 = off)");
  if (!(min_baseline_m >= 0)) return bad("min_baseline_m", "must be >= 0");
  if (min_shared_points < 5) return bad("min_shared_points", "must be >= 5");
  if (!(grid_scale > 0.05 && grid_scale <= 1)) return bad("grid_scale", "must be in (0.05, 1]");
  if (stride_px < 1) return bad("stride_px", "must be >= 1");
  if (!(export_spacing_m > 0)) return bad("export_spacing_m", "must be > 0");
  return absl::OkStatus();
}

nlohmann::json AerialSurfaceSummary::ToJson() const {
  return {{"images", images},
          {"pairs", pairs},
          {"skipped_pairs", skipped},
          {"points", points},
          {"seconds", seconds}};
}

std::vector<Eigen::Vector3d> DenseAerialSurface(
    const AerialSurfaceOptions& options, const api::Block& block,
    const std::filesystem::path& dataset_dir, const Reconstruction& rec,
    const std::vector<bool>& subset, const std::vector<Point3D>& points,
    AerialSurfaceSummary& summary, Progress& progress,
    std::vector<Eigen::Vector3d>* toward_camera) {
  if (toward_camera != nullptr) toward_camera->clear();
  const auto start = std::chrono::steady_clock::now();
  std::vector<Eigen::Vector3d> out;
  if (options.max_neighbors == 0) return out;
  const size_t n = rec.images.size();
  // The tie points of each image, as indices into `points`.
  std::vector<std::vector<int>> points_of(n);
  for (size_t p = 0; p < points.size(); ++p) {
    for (const Observation& o : points[p].track) points_of[o.image].push_back(static_cast<int>(p));
  }
  for (auto& v : points_of) std::sort(v.begin(), v.end());
  std::vector<int> images;
  for (size_t i = 0; i < n; ++i) {
    if (subset[i] && rec.images[i].registered && points_of[i].size() >= 5) {
      images.push_back(static_cast<int>(i));
    }
  }
  const dense::RectifyOptions rectify;
  dense::SgmOptions sgm;
  sgm.num_paths = 4;  // a coarse surface: half the time of 8 paths
  // An image serves as reference and as source of its neighbours: the views read are kept, up
  // to kMaxLoaded of them (then dropped, so memory does not grow with the block); null = the
  // image could not be read.
  constexpr size_t kMaxLoaded = 64;
  std::map<int, std::shared_ptr<const dense::LoadedView>> loaded;
  const std::map<std::string, cv::Mat> no_colour_luts;
  auto view_of = [&](int image) -> std::shared_ptr<const dense::LoadedView> {
    if (auto it = loaded.find(image); it != loaded.end()) return it->second;
    if (loaded.size() >= kMaxLoaded) loaded.clear();
    absl::StatusOr<dense::LoadedView> v =
        dense::LoadView(block, block.images[image], rec.IntrinsicsOf(image), rec.images[image].pose,
                        options.grid_scale, dataset_dir,
                        /*want_color=*/false, no_colour_luts);
    auto view = v.ok() ? std::make_shared<const dense::LoadedView>(std::move(*v)) : nullptr;
    loaded.emplace(image, view);
    return view;
  };
  for (size_t k = 0; k < images.size(); ++k) {
    const int r = images[k];
    progress.Report(static_cast<double>(k) / images.size(),
                    absl::StrCat("dense aerial surface: ", block.images[r].file));
    // Neighbours: most shared tie points, from another station.
    struct Neighbor {
      int image;
      std::vector<int> shared;  // tie points both see: they set the disparity range
    };
    std::vector<Neighbor> ranked;
    for (int j : images) {
      if (j == r) continue;
      if ((rec.images[j].pose.center - rec.images[r].pose.center).norm() < options.min_baseline_m) {
        continue;
      }
      std::vector<int> shared;
      std::set_intersection(points_of[r].begin(), points_of[r].end(), points_of[j].begin(),
                            points_of[j].end(), std::back_inserter(shared));
      if (static_cast<int>(shared.size()) >= options.min_shared_points) {
        ranked.push_back({j, std::move(shared)});
      }
    }
    std::stable_sort(ranked.begin(), ranked.end(), [](const Neighbor& a, const Neighbor& b) {
      return a.shared.size() > b.shared.size();
    });
    if (ranked.size() > static_cast<size_t>(options.max_neighbors)) {
      ranked.resize(options.max_neighbors);
    }
    if (ranked.empty()) continue;
    const std::shared_ptr<const dense::LoadedView> ref = view_of(r);
    if (!ref) {
      summary.skipped += static_cast<int>(ranked.size());
      continue;
    }
    const dense::PinholeGrid grid = dense::PinholeGridOf(rec.IntrinsicsOf(r), options.grid_scale);
    bool matched = false;
    for (const Neighbor& neighbor : ranked) {
      const std::shared_ptr<const dense::LoadedView> src = view_of(neighbor.image);
      if (!src) {
        ++summary.skipped;
        continue;
      }
      std::vector<Eigen::Vector3d> shared;
      for (int p : neighbor.shared) shared.push_back(points[p].xyz);
      absl::StatusOr<dense::PairDepth> depth =
          dense::MatchPair(rectify, sgm, ref->view, ref->grey, ref->mask, src->view, src->grey,
                           src->mask, grid, shared);
      if (!depth.ok()) {
        ++summary.skipped;
        continue;
      }
      matched = true;
      ++summary.pairs;
      const Pose& pose = rec.images[r].pose;
      for (int y = 0; y < grid.height; y += options.stride_px) {
        for (int x = 0; x < grid.width; x += options.stride_px) {
          const float z = depth->depth.at<float>(y, x);
          if (!(z > 0)) continue;
          const Eigen::Vector3d cam(((x + 0.5) - grid.cx) / grid.fx * z,
                                    ((y + 0.5) - grid.cy) / grid.fy * z, z);
          out.push_back(pose.center + pose.world_from_cam * cam);
          if (toward_camera != nullptr) {
            toward_camera->push_back((pose.center - out.back()).normalized());
          }
        }
      }
    }
    summary.images += matched;
  }
  summary.points = out.size();
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  progress.Report(1.0, absl::StrCat("dense aerial surface: ", out.size(), " points from ",
                                    summary.pairs, " pairs"));
  return out;
}

absl::Status WriteAerialSurface(const std::filesystem::path& file,
                                const std::vector<Eigen::Vector3d>& points,
                                const std::vector<Eigen::Vector3d>& toward_camera,
                                double spacing_m) {
  if (toward_camera.size() != points.size()) {
    return absl::InvalidArgumentError("WriteAerialSurface: one direction per point expected");
  }
  const dense::VoxelMeans voxels = dense::ThinToVoxels(points, toward_camera, spacing_m);
  std::vector<dense::PlyColumn> columns;
  for (const char* name : {"x", "y", "z", "nx", "ny", "nz"}) {
    columns.push_back({.name = name, .type = dense::PlyType::kFloat32, .values = {}});
    columns.back().values.reserve(voxels.points.size());
  }
  for (size_t i = 0; i < voxels.points.size(); ++i) {
    for (int k = 0; k < 3; ++k) {
      columns[k].values.push_back(voxels.points[i][k]);
      columns[3 + k].values.push_back(voxels.directions[i][k]);
    }
  }
  return dense::WritePly(file, columns, {},
                         {"citymesh dense aerial surface (sfm), local frame (sfm/origin.json); "
                          "nx ny nz: unit direction to the measuring cameras"});
}

}  // namespace citymesh::sfm
