// The fuse stage (DESIGN.md §3, issue [D] item 2, paper §2.4): the depth maps of the dense stage
// become one filtered cloud `dense.ply` (worker/dense/cloud/cloud.h).
//
// Steps, in order, each counting what it removes:
//  1. back-projection of every `pixel_step`-th valid depth pixel into a point with colour,
//     platform and σ; a normal from the depth map's neighbourhood;
//  2. multi-view consistency: a point must agree with ≥ `min_consistent_views` other depth maps
//     (their depth at its projection within tolerance); the agreeing measurements are averaged;
//  3. the paper's cross-check, with the cloud separated into aerial and terrestrial points:
//     a. terrestrial depth-conflict (visibility) test: a terrestrial point that lies in front of
//        what other terrestrial views measured along their rays (in their free space) is removed;
//     b. aerial normal-based test: an aerial point seen at a grazing angle, or whose normal
//        disagrees with the local surface of the aerial cloud, is removed (the depth-conflict test
//        would delete the roofs of low buildings seen past taller ones); the second half runs
//        after step 4, so the neighbourhood spans several spacings;
//  4. per platform, points closer than the measurement spacing are merged (σ-weighted), so every
//     surface holds each platform's points once;
//  5. redundancy between platforms: in a cell covered by aerial and terrestrial points, only the
//     platform with the smaller σ and the smoother neighbourhood keeps its points;
//  6. statistical outlier removal (mean k-nearest-neighbour distance);
//  7. normals by PCA of the neighbourhood, oriented towards the cameras (Poisson needs them).
#pragma once

#include <Eigen/Core>
#include <array>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/block.h"
#include "worker/core/progress.h"
#include "worker/dense/cloud/cloud.h"

namespace citymesh::dense {

// One depth map as the fuse stage sees it: a pinhole camera (undistorted) in the local frame with
// depth along its z axis, σ of the depth, and colour, all row-major on one grid.
struct FuseView {
  std::string image;  // block image file
  api::Platform platform = api::Platform::kAerial;
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;  // block pixel convention: (0, 0) = top-left corner
  Eigen::Matrix3d world_from_cam = Eigen::Matrix3d::Identity();
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  std::vector<float> depth_m;                // 0 = invalid
  std::vector<float> sigma_m;                // σ of depth; 0 = unknown
  std::vector<std::array<uint8_t, 3>> rgb;   // may be empty (grey points)
};

struct FuseOptions {
  int pixel_step = 2;  // back-project every n-th pixel in x and y (1 = all)
  // Multi-view consistency (step 2).
  // Other depth maps that must agree. 1 by default: every depth-map pixel is already the
  // agreement of ≥ 2 neighbour pairs (DenseOptions::min_agreeing_views), so one more depth map
  // makes ≥ 2 independent depth maps; with 2, a block with few overlapping views (the tiny
  // block's four nadir images are the only aerial views of its roofs) loses whole surfaces.
  int min_consistent_views = 1;
  double depth_tolerance = 0.01;      // relative depth difference accepted as agreement
  double sigma_tolerance = 3.0;       // ... or this many combined σ, whichever is larger
  int max_candidate_views = 16;       // views a point is checked against (nearest by centre)
  // Terrestrial depth-conflict test (step 3a): a point closer to view j than j's depth by more
  // than the tolerance is in j's free space; removed when this many views say so.
  bool terrestrial_depth_conflict = true;
  int min_conflicts_to_remove = 2;
  // Aerial normal test (step 3b).
  bool aerial_normal_test = true;
  double max_grazing_angle_deg = 78;     // between the normal and the ray to the camera
  double max_normal_deviation_deg = 40;  // between the point's normal and the local PCA normal
  // Merge within a platform (step 4): cell size = factor × median point spacing of the platform.
  double merge_spacing_factor = 1.0;
  // Redundancy between aerial and terrestrial points (step 5).
  bool remove_redundant = true;
  double redundancy_cell_m = 0;  // 0 = 4 × the aerial point spacing
  // Statistical outlier removal (step 6).
  int outlier_neighbors = 12;
  double outlier_std_ratio = 2.5;
  int normal_neighbors = 16;  // step 7
  int max_parallel = 0;       // 0 = all cores

  absl::Status Check() const;  // names the field and the rule it breaks
};

struct FuseInputs {
  std::vector<FuseView> views;
  std::filesystem::path output_file;  // dense.ply; empty = do not write
};

struct FuseSummary {
  int views = 0;
  int64_t back_projected = 0;
  int64_t removed_inconsistent = 0;    // step 2
  int64_t removed_depth_conflict = 0;  // step 3a
  int64_t removed_aerial_grazing = 0;  // step 3b, grazing angle
  int64_t removed_aerial_normal = 0;   // step 3b, normal deviation
  int64_t merged = 0;                  // step 4: points folded into another
  int64_t removed_redundant_aerial = 0, removed_redundant_terrestrial = 0;  // step 5
  int64_t removed_outliers = 0;                                             // step 6
  int64_t points = 0;                                                       // written
  std::array<int64_t, 3> points_per_platform = {0, 0, 0};
  std::array<double, 3> spacing_m = {0, 0, 0};  // median spacing per platform (merge cell)
  double seconds = 0;
  nlohmann::json ToJson() const;
};

// The cloud is returned and, with `output_file`, written. InvalidArgument naming the view when a
// view's arrays do not match its size or its camera is degenerate.
absl::StatusOr<FuseSummary> RunFuse(const FuseOptions& options, const FuseInputs& inputs,
                                    Progress& progress, DenseCloud* cloud = nullptr);

}  // namespace citymesh::dense
