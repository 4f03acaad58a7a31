// citymesh-dense-score: accuracy of a fused cloud and a mesh against a simulated block's truth
// (issue [D] "Must show"), as one JSON object.
//
//   citymesh-dense-score --block BLOCK_DIR --origin RESULT/sfm/origin.json
//                        [--cloud RESULT/dense.ply] [--mesh RESULT/mesh.ply]
//
// Cloud: per platform, the unsigned distance of the fused points to the true surface
// (truth/mesh.ply) — median, P90, the count farther than 0.25 m, and the median over the platform's
// GSD (truth/gsd.json: aerial nadir GSD, terrestrial GSD at 10 m) — and, per report region of the
// block, the share of reference LiDAR points within 5 cm of a fused point. Mesh: per region, the
// unsigned distance from the reference LiDAR points to the mesh (mean, median, P90), and the mesh
// area inside the block (the union box of its regions, which is where the truth is complete) over
// the true area there. Moving objects: a fused point more than 0.1 m off the static true surface
// that projects, with the true camera, into the true moving-object mask (truth/moving/) of an image
// of the platform that measured it is a "ghost" of a car or pedestrian; the ghost count is printed.
// Clouds and meshes are in the job's local frame; --origin moves them into block coordinates.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <fstream>
#include <iostream>
#include <opencv2/imgcodecs.hpp>

#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/dense/cloud/cloud.h"
#include "worker/dense/cloud/point_index.h"
#include "worker/evaluate/reference_cloud.h"
#include "worker/evaluate/regions.h"
#include "worker/evaluate/surface_distance.h"
#include "worker/sfm/model/camera.h"

namespace {

using citymesh::dense::TriangleMesh;
using citymesh::evaluate::AxisBox;

template <typename T>
T OrDie(absl::StatusOr<T> value) {
  if (!value.ok()) throw std::runtime_error(std::string(value.status().message()));
  return std::move(*value);
}

nlohmann::json ReadJson(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read " + path.string());
  return nlohmann::json::parse(in);
}

Eigen::Vector3d Vec(const nlohmann::json& j) {
  return {j.at(0).get<double>(), j.at(1).get<double>(), j.at(2).get<double>()};
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app("accuracy of a fused cloud and a mesh against a simulated block's truth, as JSON");
  std::string block_dir, origin_file, cloud_file, mesh_file;
  double coverage_m = 0.05;
  app.add_option("--block", block_dir, "simulated block folder (block.json, truth/, reference/)")
      ->required();
  app.add_option("--origin", origin_file, "sfm/origin.json of the result")->required();
  app.add_option("--cloud", cloud_file, "fused cloud (dense.ply)");
  app.add_option("--mesh", mesh_file, "mesh (mesh.ply)");
  app.add_option("--coverage-m", coverage_m, "LiDAR coverage distance (default 0.05 m)");
  CLI11_PARSE(app, argc, argv);
  try {
    const std::filesystem::path block(block_dir);
    const Eigen::Vector3d origin = Vec(ReadJson(origin_file).at("origin"));
    const nlohmann::json block_json = ReadJson(block / "block.json");
    const nlohmann::json gsd = ReadJson(block / "truth" / "gsd.json");
    const citymesh::api::Block block_meta = OrDie(citymesh::api::ParseBlock(block_json));
    const std::vector<citymesh::evaluate::NamedBox> regions =
        citymesh::evaluate::RegionsOf(block_meta);
    const AxisBox extent = citymesh::evaluate::UnionBox(regions);
    const TriangleMesh truth = OrDie(citymesh::dense::ReadMeshPly(block / "truth" / "mesh.ply"));
    if (!block_meta.reference) throw std::runtime_error("block.json has no reference cloud");
    const std::vector<Eigen::Vector3d> lidar =
        OrDie(citymesh::evaluate::ReadReferenceCloud(block / block_meta.reference->file));
    nlohmann::json out = {{"block", block.filename().string()}};

    if (!cloud_file.empty()) {
      const citymesh::dense::DenseCloud cloud = OrDie(citymesh::dense::ReadCloudPly(cloud_file));
      std::vector<Eigen::Vector3d> points;
      for (const auto& p : cloud.points) points.push_back(p.position.cast<double>() + origin);
      const std::vector<double> distances =
          OrDie(citymesh::evaluate::PointToMeshDistances(points, truth));
      nlohmann::json per_platform = nlohmann::json::object();
      for (const auto& [name, stats] : citymesh::evaluate::DistancesByPlatform(cloud, distances)) {
        const double platform_gsd = name == "aerial"
                                        ? gsd.at("aerial").at("nadir_gsd_m").get<double>()
                                        : gsd.at(name).at("gsd_m_at_10m").get<double>();
        int64_t far = 0;
        for (size_t i = 0; i < points.size(); ++i) {
          far +=
              citymesh::api::PlatformName(cloud.points[i].platform) == name && distances[i] > 0.25;
        }
        per_platform[name] = {
            {"points", stats.count},    {"farther_than_0_25m", far},
            {"median_m", stats.median}, {"p90_m", stats.p90},
            {"gsd_m", platform_gsd},    {"median_over_gsd", stats.median / platform_gsd}};
      }
      // Ghosts of moving objects (see the top of the file).
      {
        const citymesh::api::Block cameras =
            OrDie(citymesh::api::ParseTruthCameras(ReadJson(block / "truth" / "cameras.json")));
        std::vector<size_t> off_surface;
        for (size_t i = 0; i < points.size(); ++i) {
          if (distances[i] > 0.1) off_surface.push_back(i);
        }
        std::vector<char> ghost(points.size(), 0);
        for (const citymesh::api::Image& image : cameras.images) {
          const citymesh::api::Sensor* sensor = citymesh::api::FindSensor(cameras, image.sensor);
          if (sensor == nullptr) continue;
          std::filesystem::path mask_file = block / "truth" / "moving" /
                                            citymesh::api::PlatformName(sensor->platform).data() /
                                            std::filesystem::path(image.file).filename();
          mask_file.replace_extension(".png");
          const cv::Mat mask = cv::imread(mask_file.string(), cv::IMREAD_GRAYSCALE);
          if (mask.empty()) continue;
          const auto intrinsics = citymesh::sfm::Intrinsics::FromSensor(*sensor);
          const citymesh::sfm::Pose pose{image.world_from_cam, image.center};
          for (size_t i : off_surface) {
            if (ghost[i] || cloud.points[i].platform != sensor->platform) continue;
            const auto uv = citymesh::sfm::ProjectWorldPoint(intrinsics, pose, points[i]);
            if (!uv) continue;
            const int col = static_cast<int>(uv->x()), row = static_cast<int>(uv->y());
            if (row >= 0 && col >= 0 && row < mask.rows && col < mask.cols &&
                mask.at<uint8_t>(row, col) > 127) {
              ghost[i] = 1;
            }
          }
        }
        out["moving_object_ghosts"] = std::count(ghost.begin(), ghost.end(), 1);
      }
      // LiDAR coverage: nearest fused point within coverage_m (local frame, floats are fine).
      std::vector<Eigen::Vector3f> local(points.size());
      for (size_t i = 0; i < points.size(); ++i) local[i] = cloud.points[i].position;
      const citymesh::dense::PointIndex index(local);
      nlohmann::json coverage = nlohmann::json::object();
      std::vector<uint32_t> nearest;
      std::vector<float> squared;
      for (const citymesh::evaluate::NamedBox& region : regions) {
        int64_t inside = 0, covered = 0;
        for (const Eigen::Vector3d& p : lidar) {
          if (!region.Contains(p)) continue;
          ++inside;
          index.Knn((p - origin).cast<float>(), 1, &nearest, &squared);
          if (!squared.empty() && std::sqrt(squared[0]) <= coverage_m) ++covered;
        }
        coverage[region.name] = {{"lidar_points", inside},
                                 {"covered_fraction", inside ? double(covered) / inside : 0.0}};
      }
      out["cloud"] = {{"points", points.size()},
                      {"moving_object_ghosts", out["moving_object_ghosts"]},
                      {"farther_than_0_25m", std::count_if(distances.begin(), distances.end(),
                                                           [](double v) { return v > 0.25; })},
                      {"per_platform", per_platform},
                      {"lidar_coverage", coverage},
                      {"coverage_m", coverage_m}};
    }

    if (!mesh_file.empty()) {
      TriangleMesh mesh = OrDie(citymesh::dense::ReadMeshPly(mesh_file));
      for (Eigen::Vector3d& v : mesh.vertices) v += origin;
      const auto index = OrDie(citymesh::evaluate::SurfaceDistanceIndex::Build(mesh));
      const std::vector<double> distances = OrDie(index->Distances(lidar));
      nlohmann::json per_region = nlohmann::json::object();
      for (const citymesh::evaluate::RegionDistances& r :
           citymesh::evaluate::DistancesByRegion(lidar, distances, regions, 1.0, 20)) {
        per_region[r.region.name] = r.stats.ToJson();
        per_region[r.region.name].erase("histogram");
      }
      const double area = citymesh::evaluate::MeshAreaInBox(mesh, extent);
      const double true_area = citymesh::evaluate::MeshAreaInBox(truth, extent);
      out["mesh"] = {{"faces", mesh.faces.size()},
                     {"lidar_to_mesh", per_region},
                     {"area_in_block_m2", area},
                     {"true_area_in_block_m2", true_area},
                     {"area_ratio", true_area > 0 ? area / true_area : 0.0}};
    }
    std::cout << out.dump() << "\n";
  } catch (const std::exception& e) {
    std::cerr << "citymesh-dense-score: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
