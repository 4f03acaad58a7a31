#include "worker/dense/cloud/point_index.h"

#include <nanoflann.hpp>

namespace citymesh::dense {

struct PointIndex::Tree {
  // The adaptor nanoflann reads the points through.
  struct Adaptor {
    const std::vector<Eigen::Vector3f>* points;
    size_t kdtree_get_point_count() const { return points->size(); }
    float kdtree_get_pt(size_t index, size_t dim) const { return (*points)[index][dim]; }
    template <class Box>
    bool kdtree_get_bbox(Box&) const {
      return false;  // let nanoflann compute it
    }
  };
  using KdTree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<float, Adaptor>,
                                                     Adaptor, 3, uint32_t>;
  explicit Tree(const std::vector<Eigen::Vector3f>& points)
      : adaptor{&points}, index(3, adaptor, nanoflann::KDTreeSingleIndexAdaptorParams(16)) {
    index.buildIndex();
  }
  Adaptor adaptor;
  KdTree index;
};

PointIndex::PointIndex(const std::vector<Eigen::Vector3f>& points)
    : tree_(std::make_unique<Tree>(points)) {}
PointIndex::~PointIndex() = default;

size_t PointIndex::size() const { return tree_->adaptor.points->size(); }

void PointIndex::Knn(const Eigen::Vector3f& query, int k, std::vector<uint32_t>* indices,
                     std::vector<float>* squared_distances) const {
  const size_t wanted = std::min<size_t>(static_cast<size_t>(std::max(k, 0)), size());
  indices->resize(wanted);
  squared_distances->resize(wanted);
  if (wanted == 0) return;
  const size_t found =
      tree_->index.knnSearch(query.data(), wanted, indices->data(), squared_distances->data());
  indices->resize(found);
  squared_distances->resize(found);
}

void PointIndex::Radius(const Eigen::Vector3f& query, float radius,
                        std::vector<uint32_t>* indices) const {
  std::vector<std::pair<uint32_t, float>> matches;
  nanoflann::SearchParams params;
  params.sorted = false;
  tree_->index.radiusSearch(query.data(), radius * radius, matches, params);
  indices->clear();
  indices->reserve(matches.size());
  for (const auto& match : matches) indices->push_back(match.first);
}

}  // namespace citymesh::dense
