// A dense surface of the aerial block for the cross-platform matching (paper §2.3: the aerial
// surface rendered into the terrestrial cameras).
//
// The sparse aerial tie points are too few for it: on the simulator's tiny block about 0.3 per m²,
// almost all on roofs, so a street between two roofs has no height and stray mismatches stand
// metres above it. Each registered aerial image is therefore matched densely (the dense stage's
// rectification + SGM, dense/stereo/rectify.h) with the aerial images that share most of its tie
// points from another station, at a reduced grid, and its depths are put back into the world:
// streets, roofs and, from the obliques, façade steps. Pairs that cannot be matched are skipped
// and counted; the result only feeds the DSM of the cross matching.
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/core/progress.h"
#include "worker/sfm/adjust/reconstruction.h"

namespace citymesh::sfm {

struct AerialSurfaceOptions {
  // Source images per aerial image: the ones sharing most of its tie points, from a station at
  // least min_baseline_m away (cameras of one station have no baseline).
  int max_neighbors = 2;
  double min_baseline_m = 5.0;
  int min_shared_points = 20;
  // Depth grid size relative to the image, and every n-th grid pixel kept as a point.
  double grid_scale = 0.5;
  int stride_px = 2;
  // Cell of the thinned copy written as sfm/aerial_surface.ply.
  double export_spacing_m = 0.5;
  absl::Status Check() const;  // names the field and the rule it breaks
};

struct AerialSurfaceSummary {
  int images = 0;   // aerial images with at least one matched pair
  int pairs = 0;    // pairs matched
  int skipped = 0;  // pairs that could not be matched (no range, no rectification, ...)
  size_t points = 0;
  double seconds = 0;
  nlohmann::json ToJson() const;
};

// Dense points (local frame) from the registered images of `subset` (the aerial block) and the
// tie points `points` of that block. An image that cannot be read is skipped like a pair.
// toward_camera, when given, receives per point the unit direction to the image that measured it.
std::vector<Eigen::Vector3d> DenseAerialSurface(
    const AerialSurfaceOptions& options, const api::Block& block,
    const std::filesystem::path& dataset_dir, const Reconstruction& rec,
    const std::vector<bool>& subset, const std::vector<Point3D>& points,
    AerialSurfaceSummary& summary, Progress& progress,
    std::vector<Eigen::Vector3d>* toward_camera = nullptr);

// sfm/aerial_surface.ply: the dense aerial surface thinned to one point per cell of spacing_m
// (mean position), with the mean direction to the measuring cameras as nx ny nz; local frame.
// The select stage finds façade planes on it (the sparse tie points are mostly roofs).
absl::Status WriteAerialSurface(const std::filesystem::path& file,
                                const std::vector<Eigen::Vector3d>& points,
                                const std::vector<Eigen::Vector3d>& toward_camera,
                                double spacing_m);

}  // namespace citymesh::sfm
