// A coarse surface model from the sparse aerial cloud: a 2.5D raster (digital surface model)
// holding the highest point per cell, holes filled. Façades appear as steps at cell edges, which
// is as close as a sparse cloud gets to them; the cross matcher only needs the surface to within
// a metre because matching against the synthetic view absorbs the residual distortion.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <vector>

#include "absl/status/statusor.h"

namespace citymesh::sfm::cross {

class Dsm {
 public:
  // Cells of `cell_m` over the points' bounding box plus `margin_m`; the height of a cell is the
  // `percentile` (0..1; 1 = max) of its points. Empty cells take the lowest height of their
  // filled 8-neighbours, repeatedly, so gaps between roof points do not become spikes and streets
  // stay at street level. InvalidArgument when there are fewer than 3 points.
  static absl::StatusOr<Dsm> Build(const std::vector<Eigen::Vector3d>& points_m, double cell_m,
                                   double percentile = 1.0, double margin_m = 5.0);

  // The same from a sparse aerial cloud, which holds roofs, a few road marks and mismatches
  // metres above the street, with two repairs:
  //  - a cell more than spike_m above the median of the filled cells within 2 cells, or alone
  //    among them, is emptied (a mismatch in a street; a roof edge keeps its roof neighbours);
  //  - empty cells take the ground where `ground_points` (the terrestrial block's tie points,
  //    mostly road) give one: the ground_percentile of the points within ground_cell_m cells
  //    with at least 3 of them (not under roofs, where no terrestrial point is); elsewhere the
  //    rule above, but with the median of the neighbours.
  // Without ground points a street between two roofs would be filled at roof height.
  struct RepairOptions {
    double spike_m = 3.0;
    double ground_cell_m = 4.0;
    double ground_percentile = 0.2;
  };
  static absl::StatusOr<Dsm> BuildRepaired(const std::vector<Eigen::Vector3d>& points_m,
                                           const std::vector<Eigen::Vector3d>& ground_points_m,
                                           double cell_m, double percentile,
                                           const RepairOptions& repair, double margin_m = 5.0);

  // Height of the cell under (x, y), nullopt outside the raster.
  std::optional<double> HeightAt(double x_m, double y_m) const;

  // First point where the ray origin + t·dir (dir unit, t ≤ max_range_m) goes below the surface,
  // located to ~1 cm by bisection and kept on the outside. A ray that starts below the surface
  // (a terrestrial camera whose prior puts it inside a building) counts only hits after it has
  // come out. nullopt when it leaves the raster or the range first.
  std::optional<Eigen::Vector3d> CastRay(const Eigen::Vector3d& origin_m,
                                         const Eigen::Vector3d& dir, double max_range_m) const;

  // Whether the segment from surface point `point_m` to `eye_m` stays above the surface.
  bool Visible(const Eigen::Vector3d& point_m, const Eigen::Vector3d& eye_m) const;

  double cell_m() const { return cell_m_; }
  int nx() const { return nx_; }
  int ny() const { return ny_; }
  double min_height() const { return min_z_; }
  double max_height() const { return max_z_; }
  const Eigen::Vector2d& min_xy_m() const { return min_xy_m_; }

 private:
  // Ray marching with bisection; `skip_inside` enables the start-inside rule of CastRay.
  std::optional<double> FirstHit(const Eigen::Vector3d& origin_m, const Eigen::Vector3d& dir,
                                 double t_begin, double t_end, bool skip_inside) const;
  bool Below(const Eigen::Vector3d& p) const;
  // The cells' percentile heights, NaN where no point fell (Build's first half).
  static absl::StatusOr<Dsm> Rasterize(const std::vector<Eigen::Vector3d>& points_m, double cell_m,
                                       double percentile, double margin_m);
  // Fills NaN cells from their filled 8-neighbours, ring by ring: the lowest of them, or their
  // median (which keeps a roof whole where a row of its cells got no point).
  enum class Fill { kLowest, kMedian };
  void FillFromNeighbours(Fill rule);
  void UpdateRange();

  Eigen::Vector2d min_xy_m_ = Eigen::Vector2d::Zero();
  double cell_m_ = 1.0;
  int nx_ = 0, ny_ = 0;
  double min_z_ = 0, max_z_ = 0;
  std::vector<float> z_m_;  // ny × nx, row = y index
};

}  // namespace citymesh::sfm::cross
