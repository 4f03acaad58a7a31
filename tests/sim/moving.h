// Things that are not part of the static city: cars and pedestrians whose positions depend on
// the capture time (so they differ between consecutive images), and the platform itself (the MMS
// car body, the backpack operator) which sits fixed relative to its cameras.
#pragma once

#include <cstdint>
#include <vector>

#include "tests/sim/platforms.h"
#include "tests/sim/scene.h"

namespace citymesh::sim {

enum class DynamicKind : uint8_t { kMoving = 1, kRig = 2 };

struct DynamicSet {
  Scene mesh;                     // triangles only (vertices, faces, material, param, normal)
  std::vector<DynamicKind> kind;  // per face
};

// Moving objects at `time_s`; objects closer than `keep_clear_m` (horizontally) to `camera`
// step aside — a pedestrian does not walk through the backpack operator. Objects farther than
// `max_range_m` are left out: a few pixels at most, and every ray would pay for them.
void AddMovingObjects(const Scene& scene, double time_s, const Vec3& camera, double keep_clear_m,
                      double max_range_m, uint64_t seed, DynamicSet* out);

// The platform's own body at a station (nothing for the UAV).
void AddRigBody(const Station& station, DynamicSet* out);

}  // namespace citymesh::sim
