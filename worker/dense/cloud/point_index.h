// Nearest-neighbour queries over a fixed set of 3D points (nanoflann k-d tree), for the fuse
// filters, the mesh trimming and the accuracy report. The points must outlive the index.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <vector>

namespace citymesh::dense {

class PointIndex {
 public:
  explicit PointIndex(const std::vector<Eigen::Vector3f>& points);
  ~PointIndex();
  PointIndex(const PointIndex&) = delete;
  PointIndex& operator=(const PointIndex&) = delete;

  // Up to k nearest points (fewer when the set is smaller), nearest first; squared distances.
  // Thread-safe: any number of threads may query one index.
  void Knn(const Eigen::Vector3f& query, int k, std::vector<uint32_t>* indices,
           std::vector<float>* squared_distances) const;
  // Every point within `radius` (metres), in no particular order.
  void Radius(const Eigen::Vector3f& query, float radius, std::vector<uint32_t>* indices) const;
  size_t size() const;

 private:
  struct Tree;
  std::unique_ptr<Tree> tree_;
};

}  // namespace citymesh::dense
