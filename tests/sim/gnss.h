// Initial exterior orientation as a GNSS/IMU would deliver it: the true body trajectory plus
// errors shaped like the real ones — white noise for the RTK-fixed UAV, slowly varying
// street-canyon multipath bias and heading error for the car, drift for the backpack in GNSS-
// denied alleys. Errors apply to the body; all cameras of a rig station share them.
#pragma once

#include <vector>

#include "tests/sim/platforms.h"
#include "tests/sim/render.h"

namespace citymesh::sim {

struct GnssOptions {
  double aerial_sigma_m = 0.05, aerial_sigma_z_m = 0.08, aerial_sigma_deg = 0.01;
  double mms_sigma_min_m = 0.3, mms_sigma_max_m = 1.5;  // open street .. deep canyon
  double mms_heading_sigma_deg = 0.15, mms_correlation_m = 40;
  double backpack_sigma_min_m = 1.0, backpack_sigma_max_m = 3.0;
  double backpack_heading_sigma_deg = 1.0, backpack_drift_m_per_sqrt_m = 0.15;
  void Check() const;  // throws std::invalid_argument naming the bad field
};

struct InitialEo {
  Vec3 position;         // body origin, local frame (perturbed)
  Mat3 world_from_body;  // perturbed
  Vec3 sigma_m;          // declared 1-sigma of the camera centres (E, N, U)
  double sigma_deg = 0;  // declared attitude 1-sigma
  double canyon = 0;     // fraction of the upper sky hidden by buildings (0 open, 1 closed)
};

// One entry per Survey::stations.
std::vector<InitialEo> PerturbStations(const Survey& survey, const Tracer& tracer,
                                       const GnssOptions& opt, uint64_t seed);

}  // namespace citymesh::sim
