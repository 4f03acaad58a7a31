// PCL's screened Poisson behind a plain interface, so only poisson.cc includes PCL's surface
// headers. Internal to the mesh stage.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"
#include "worker/dense/cloud/cloud.h"

namespace citymesh::mesh::internal {

struct PoissonParameters {
  int depth = 8;
  // Side of Poisson's cube over the side of the points' bounding cube (PoissonRecon's default
  // 1.1); the finest cell is scale × extent / 2^depth. Tiles set it so every tile gets the same
  // cell (mesh.cc).
  double scale = 1.1;
  double point_weight = 4.0;
  double samples_per_node = 1.5;
  int threads = 0;  // 0 = all cores
};

struct PoissonResult {
  dense::TriangleMesh mesh;  // triangles, in the points' frame
  int64_t messages = 0;      // lines PoissonRecon printed (captured, not shown)
};

// `positions` and unit `normals` (same length, non-empty). Internal on a PCL exception or an
// empty result.
absl::StatusOr<PoissonResult> ReconstructPoisson(const std::vector<Eigen::Vector3f>& positions,
                                                 const std::vector<Eigen::Vector3f>& normals,
                                                 const PoissonParameters& parameters);

}  // namespace citymesh::mesh::internal
