// Ray visibility against the mesh being textured (Embree 3): is a surface point seen from a
// camera centre, or does another part of the mesh lie in between?
#pragma once

#include <Eigen/Core>

#include "worker/dense/cloud/cloud.h"

typedef struct RTCDeviceTy* RTCDevice;
typedef struct RTCSceneTy* RTCScene;

namespace citymesh::texture {

class Visibility {
 public:
  explicit Visibility(const dense::TriangleMesh& mesh);
  ~Visibility();
  Visibility(const Visibility&) = delete;
  Visibility& operator=(const Visibility&) = delete;

  // True when the segment from `from` to `to` crosses no face, ignoring the last
  // max(1 cm, 1e-4 · length) before `to` (the face `to` lies on, and its neighbours at a
  // crease). Safe to call from several threads.
  bool Visible(const Eigen::Vector3d& from, const Eigen::Vector3d& to) const;
  // Distance along the unit direction `dir` from `from` to the first face, or +inf.
  double FirstHit(const Eigen::Vector3d& from, const Eigen::Vector3d& dir) const;

 private:
  RTCDevice device_ = nullptr;
  RTCScene scene_ = nullptr;
};

}  // namespace citymesh::texture
