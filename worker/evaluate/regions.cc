#include "worker/evaluate/regions.h"

namespace citymesh::evaluate {

std::vector<NamedBox> RegionsOf(const api::Block& block) {
  std::vector<NamedBox> regions;
  for (const api::Region& r : block.regions) regions.push_back({r.name, {r.min, r.max}});
  return regions;
}

AxisBox UnionBox(const std::vector<NamedBox>& regions) {
  if (regions.empty()) return {};
  AxisBox box = regions.front().box;
  for (const NamedBox& r : regions) {
    box.min = box.min.cwiseMin(r.box.min);
    box.max = box.max.cwiseMax(r.box.max);
  }
  return box;
}

std::vector<RegionDistances> DistancesByRegion(const std::vector<Eigen::Vector3d>& points,
                                               const std::vector<double>& distances,
                                               const std::vector<NamedBox>& regions,
                                               double histogram_max_m, int histogram_bins) {
  std::vector<RegionDistances> out;
  for (const NamedBox& region : regions) {
    std::vector<double> inside;
    for (size_t i = 0; i < points.size() && i < distances.size(); ++i) {
      if (region.Contains(points[i])) inside.push_back(distances[i]);
    }
    out.push_back({region, ComputeDistanceStats(inside, histogram_max_m, histogram_bins)});
  }
  return out;
}

std::vector<std::pair<std::string, DistanceStats>> DistancesByPlatform(
    const dense::DenseCloud& cloud, const std::vector<double>& distances) {
  std::vector<std::pair<std::string, DistanceStats>> out;
  for (api::Platform platform :
       {api::Platform::kAerial, api::Platform::kMms, api::Platform::kBackpack}) {
    std::vector<double> d;
    for (size_t i = 0; i < cloud.points.size() && i < distances.size(); ++i) {
      if (cloud.points[i].platform == platform) d.push_back(distances[i]);
    }
    if (d.empty()) continue;
    out.emplace_back(std::string(api::PlatformName(platform)), ComputeDistanceStats(d));
  }
  return out;
}

}  // namespace citymesh::evaluate
