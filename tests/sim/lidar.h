// Reference LiDAR: profile scanners on the MMS car (two, crossed at ±45° like survey-grade mobile
// systems) and on the backpack, ray-cast against the static city along the true trajectories,
// with 5 mm range noise. This is the "ground truth cloud" of the paper's evaluation.
#pragma once

#include <cstdint>
#include <vector>

#include "tests/sim/platforms.h"
#include "tests/sim/render.h"

namespace citymesh::sim {

struct LidarOptions {
  double profile_spacing_m = 0.2;  // along the trajectory
  double angle_step_deg = 0.5;     // within a profile
  double max_range_m = 80;
  double range_sigma_m = 0.005;
};

struct LidarPoint {
  Vec3 p;            // local frame
  uint8_t platform;  // 1 = MMS, 2 = backpack
  uint8_t material;
  float range_m;
};

std::vector<LidarPoint> ScanReference(const Survey& survey, const Tracer& tracer,
                                      const LidarOptions& opt, uint64_t seed);

}  // namespace citymesh::sim
