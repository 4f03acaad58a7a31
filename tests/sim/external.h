// Survey planning over an external scene (--scene): where the ground is free at street level,
// which free corridors a car (wide) and a walker (narrow) can follow, and where GCP targets can
// lie flat and unobstructed. Everything is found by vertical ray casting on a grid over the
// scene's footprint, so it works for any mesh without semantic labels.
#pragma once

#include <vector>

#include "tests/sim/render.h"
#include "tests/sim/scene.h"

namespace citymesh::sim {

struct Footprint {
  Vec2 min = Vec2::Zero();  // local xy of cell (0, 0)'s corner
  double cell_m = 0.5;
  int nx = 0, ny = 0;
  std::vector<float> top_z;        // first surface hit from above; NaN where the ray misses
  std::vector<float> normal_z;     // its normal's up component
  std::vector<float> ground_z;     // terrain estimate (grey opening of top_z: buildings removed)
  std::vector<uint8_t> street;     // 1 = free ground at street level (flat, at terrain height)
  std::vector<float> clearance_m;  // distance from a street cell to the nearest non-street cell
  size_t Index(int x, int y) const { return static_cast<size_t>(y) * nx + x; }
  Vec2 Center(int x, int y) const { return min + Vec2((x + 0.5) * cell_m, (y + 0.5) * cell_m); }
  // Cell of a local xy, false outside the grid.
  bool Cell(const Vec2& xy, int* x, int* y) const;
};

// `building_width_m` bounds the opening: flat roofs narrower than it are recognised as raised.
Footprint CastFootprint(const Scene& scene, const Tracer& tracer, double cell_m,
                        double building_width_m = 60.0);

// Straight free corridors: runs of street cells along a line whose clearance stays within
// [min_clearance_m, max_clearance_m] and that follow the corridor's middle (clearance a local
// maximum across the line). Best first by the summed clearance (wide) or by length (narrow),
// at most `count`, none shorter than min_length_m, each trimmed to max_length_m around its middle;
// later corridors keep `separation_m` from earlier ones. Points carry the terrain height.
std::vector<Path> FindCorridors(const Footprint& fp, double min_clearance_m, double max_clearance_m,
                                bool prefer_wide, int count, double min_length_m,
                                double max_length_m, double separation_m,
                                const std::vector<Path>& avoid = {});

// GCP target sites: flat (normal within ~10 deg of up, height within 2 cm over the target's
// size), unobstructed from above; ground sites at street level away from walls, roof sites on
// raised flat areas. First the sites nearest to each given path (so terrestrial images see
// targets), then spread by farthest-point sampling over the sites within [area_min, area_max]
// (local xy; the aerial coverage, so that the targets are imaged). Returns local xyz of the
// target centres.
std::vector<Vec3> FindGcpSites(const Footprint& fp, int count, double target_size_m,
                               const std::vector<Path>& near_paths, const Vec2& area_min,
                               const Vec2& area_max);

}  // namespace citymesh::sim
