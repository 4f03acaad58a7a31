// Figures per named region of the block (block.json `regions`, boxes in block coordinates): the
// report's per-region cloud-to-mesh statistics and the benchmarks' scores share these.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/dense/cloud/cloud.h"
#include "worker/evaluate/surface_distance.h"

namespace citymesh::evaluate {

struct NamedBox {
  std::string name;
  AxisBox box;
  bool Contains(const Eigen::Vector3d& p) const {
    return (p.array() >= box.min.array()).all() && (p.array() <= box.max.array()).all();
  }
};

std::vector<NamedBox> RegionsOf(const api::Block& block);

// The smallest box holding every region (where a simulated block's truth is complete); all
// zeros when there is none.
AxisBox UnionBox(const std::vector<NamedBox>& regions);

struct RegionDistances {
  NamedBox region;
  DistanceStats stats;
};

// For each region, the statistics of distances[i] over the points[i] inside it (a point may lie
// in several regions). `distances` has one value per point.
std::vector<RegionDistances> DistancesByRegion(const std::vector<Eigen::Vector3d>& points,
                                               const std::vector<double>& distances,
                                               const std::vector<NamedBox>& regions,
                                               double histogram_max_m, int histogram_bins);

// Distance of the fused points to a true surface per platform that measured them ("aerial",
// "mms", "backpack"; platforms without points are left out). `distances[i]` belongs to
// cloud.points[i].
std::vector<std::pair<std::string, DistanceStats>> DistancesByPlatform(
    const dense::DenseCloud& cloud, const std::vector<double>& distances);

}  // namespace citymesh::evaluate
