#include "worker/mesh/poisson.h"

#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/surface/poisson.h>
#include <unistd.h>

#include <cstdio>
#include <exception>
#include <iostream>

#include "absl/strings/str_cat.h"

namespace citymesh::mesh::internal {
namespace {

// PoissonRecon 4 (inside PCL) printf()s a line to stdout for every non-manifold spot it meets.
// In a stage process stdout carries the JSON progress lines the worker parses, so for the length
// of the reconstruction file descriptor 1 points at a temporary file; its lines are counted.
// Only the stage's own thread reports progress, and it is busy here, so nothing of ours is lost.
class StdoutCapture {
 public:
  StdoutCapture() {
    std::fflush(stdout);
    std::cout.flush();
    file_ = std::tmpfile();
    if (file_ == nullptr) return;
    saved_ = ::dup(STDOUT_FILENO);
    if (saved_ < 0 || ::dup2(::fileno(file_), STDOUT_FILENO) < 0) {
      if (saved_ >= 0) ::close(saved_);
      saved_ = -1;
    }
  }
  ~StdoutCapture() { Finish(); }

  // Restores stdout and returns the number of captured lines.
  int64_t Finish() {
    if (file_ == nullptr) return lines_;
    std::fflush(stdout);
    std::cout.flush();
    if (saved_ >= 0) {
      ::dup2(saved_, STDOUT_FILENO);
      ::close(saved_);
      saved_ = -1;
    }
    std::rewind(file_);
    for (int c = std::fgetc(file_); c != EOF; c = std::fgetc(file_)) {
      if (c == '\n') ++lines_;
    }
    std::fclose(file_);
    file_ = nullptr;
    return lines_;
  }

 private:
  std::FILE* file_ = nullptr;
  int saved_ = -1;
  int64_t lines_ = 0;
};

}  // namespace

absl::StatusOr<PoissonResult> ReconstructPoisson(const std::vector<Eigen::Vector3f>& positions,
                                                 const std::vector<Eigen::Vector3f>& normals,
                                                 const PoissonParameters& parameters) {
  if (positions.empty() || positions.size() != normals.size()) {
    return absl::InvalidArgumentError(absl::StrCat("Poisson needs as many normals (",
                                                   normals.size(), ") as points (",
                                                   positions.size(), "), at least one"));
  }
  pcl::PointCloud<pcl::PointNormal>::Ptr cloud(new pcl::PointCloud<pcl::PointNormal>);
  cloud->resize(positions.size());
  for (size_t i = 0; i < positions.size(); ++i) {
    pcl::PointNormal& p = (*cloud)[i];
    p.x = positions[i].x();
    p.y = positions[i].y();
    p.z = positions[i].z();
    p.normal_x = normals[i].x();
    p.normal_y = normals[i].y();
    p.normal_z = normals[i].z();
  }
  pcl::Poisson<pcl::PointNormal> poisson;
  poisson.setInputCloud(cloud);
  poisson.setDepth(parameters.depth);
  poisson.setScale(static_cast<float>(parameters.scale));
  poisson.setPointWeight(static_cast<float>(parameters.point_weight));
  poisson.setSamplesPerNode(static_cast<float>(parameters.samples_per_node));
  poisson.setThreads(parameters.threads);
  poisson.setManifold(true);
  poisson.setOutputPolygons(false);  // triangles only

  pcl::PointCloud<pcl::PointNormal> vertices;
  std::vector<pcl::Vertices> polygons;
  PoissonResult result;
  try {
    StdoutCapture capture;
    poisson.reconstruct(vertices, polygons);
    result.messages = capture.Finish();
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("PCL Poisson failed: ", e.what()));
  }
  if (polygons.empty()) {
    return absl::InternalError(absl::StrCat("PCL Poisson returned no surface at depth ",
                                            parameters.depth, " from ", positions.size(),
                                            " points (are the normals oriented?)"));
  }
  result.mesh.vertices.reserve(vertices.size());
  for (const auto& v : vertices) result.mesh.vertices.emplace_back(v.x, v.y, v.z);
  result.mesh.faces.reserve(polygons.size());
  for (const auto& polygon : polygons) {
    const auto& ids = polygon.vertices;  // pcl::Indices: signed
    for (auto id : ids) {
      if (id < 0 || static_cast<size_t>(id) >= vertices.size()) {
        return absl::InternalError("PCL Poisson returned a face with an out-of-range vertex");
      }
    }
    // Fan-triangulates, in case a polygon of more than three corners slips through.
    for (size_t k = 1; k + 1 < ids.size(); ++k) {
      result.mesh.faces.push_back({static_cast<uint32_t>(ids[0]), static_cast<uint32_t>(ids[k]),
                                   static_cast<uint32_t>(ids[k + 1])});
    }
  }
  return result;
}

}  // namespace citymesh::mesh::internal
