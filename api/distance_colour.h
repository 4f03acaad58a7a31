// The colour ramp of cloud-to-mesh distances, as the paper's figures: blue 0 m → cyan → green →
// yellow → red at ≥ ramp_max_m. One definition for the coloured clouds and plots of the evaluate
// stage and for the comparison pages (api/comparison.h), so a colour means the same everywhere.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>

namespace citymesh::api {

// RGB of distance `d_m`; grey for a non-finite distance or a ramp that is not positive.
inline std::array<uint8_t, 3> DistanceColour(double d_m, double ramp_max_m) {
  if (!std::isfinite(d_m) || !(ramp_max_m > 0)) return {128, 128, 128};
  // Four equal segments: blue → cyan → green → yellow → red.
  const double t = std::clamp(d_m / ramp_max_m, 0.0, 1.0) * 4.0;
  const int segment = std::min(3, static_cast<int>(t));
  const double f = t - segment;
  const auto up = [&] { return static_cast<uint8_t>(std::lround(255 * f)); };
  const auto down = [&] { return static_cast<uint8_t>(std::lround(255 * (1 - f))); };
  switch (segment) {
    case 0:
      return {0, up(), 255};
    case 1:
      return {0, 255, down()};
    case 2:
      return {up(), 255, 0};
    default:
      return {255, down(), 0};
  }
}

}  // namespace citymesh::api
