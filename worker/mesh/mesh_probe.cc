// mesh_probe: runs the mesh stage on a cloud sampled from a true mesh (or on a given cloud) and
// measures the result against the true mesh: distances both ways, area inside the true mesh's
// box, time. A developer tool for tuning on simulator blocks (which CI does not have); prints one
// JSON object on stdout.
//
//   mesh_probe --truth truth/mesh.ply --out /tmp/probe [--per-m2 400] [--noise 0.01]
//              [--cloud dense.ply] [--no-trim] [--depth 0] [--max-depth 11]
//              [--max-tile-points 2000000] [--tile-size 0]
#include <CLI/CLI.hpp>
#include <Eigen/Geometry>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <random>
#include <sstream>
#include <string>

#include "worker/evaluate/surface_distance.h"
#include "worker/mesh/mesh.h"

namespace {

using namespace citymesh;

class StderrProgress final : public Progress {
 public:
  void Report(double fraction, std::string_view message) override {
    std::cerr << static_cast<int>(100 * fraction) << "% " << message << "\n";
  }
};

// "origin x y z" from the simulator's comments; zero when absent (the mesh is local already).
Eigen::Vector3d OriginOf(const dense::TriangleMesh& mesh) {
  for (const std::string& c : mesh.comments) {
    std::istringstream in(c);
    std::string word;
    Eigen::Vector3d o;
    if (in >> word && word == "origin" && in >> o.x() >> o.y() >> o.z()) return o;
  }
  return Eigen::Vector3d::Zero();
}

// Area-weighted uniform samples with the face normal (the truth's winding faces outwards, towards
// where cameras can be), plus isotropic Gaussian noise.
dense::DenseCloud Sample(const dense::TriangleMesh& mesh, double per_m2, double noise_m,
                         uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::normal_distribution<double> noise(0.0, noise_m);
  dense::DenseCloud cloud;
  double carry = 0;
  for (const auto& f : mesh.faces) {
    const Eigen::Vector3d a = mesh.vertices[f[0]], b = mesh.vertices[f[1]], c = mesh.vertices[f[2]];
    const Eigen::Vector3d cross = (b - a).cross(c - a);
    const double area = 0.5 * cross.norm();
    if (!(area > 0)) continue;
    carry += area * per_m2;
    const Eigen::Vector3f normal = cross.normalized().cast<float>();
    for (; carry >= 1.0; carry -= 1.0) {
      double s = u(rng), t = u(rng);
      if (s + t > 1) s = 1 - s, t = 1 - t;
      const Eigen::Vector3d p =
          a + s * (b - a) + t * (c - a) + Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
      dense::CloudPoint point;
      point.position = p.cast<float>();
      point.normal = normal;
      point.sigma_m = static_cast<float>(noise_m);
      cloud.points.push_back(point);
    }
  }
  return cloud;
}

double PeakRssMb() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;  // kB
  }
  return -1;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Mesh a (sampled) cloud and measure it against a true mesh"};
  std::string truth_file, cloud_file, out_dir;
  double per_m2 = 400, noise_m = 0.01;
  bool no_trim = false;
  std::vector<double> box_values;
  mesh::MeshOptions options;
  app.add_option("--truth", truth_file, "true mesh PLY")->required();
  app.add_option("--out", out_dir, "output directory")->required();
  app.add_option("--cloud", cloud_file, "use this cloud (local frame) instead of sampling");
  app.add_option("--per-m2", per_m2, "samples per square metre of true surface");
  app.add_option("--noise", noise_m, "Gaussian noise σ, m");
  app.add_flag("--no-trim", no_trim, "keep the raw Poisson surface");
  bool no_lod = false;
  app.add_flag("--no-lod", no_lod, "skip the levels of detail");
  app.add_option("--depth", options.depth, "Poisson depth, 0 = auto");
  app.add_option("--max-depth", options.max_depth, "cap of the automatic depth");
  app.add_option("--trim-factor", options.trim_distance_factor, "trim_distance_factor");
  app.add_option("--max-tile-points", options.max_tile_points,
                 "mesh tile by tile above this many points");
  app.add_option("--tile-size", options.tile_size_m, "regular tiles of this side, m (0 = adaptive)");
  app.add_option("--box", box_values, "crop the truth to xmin ymin zmin xmax ymax zmax (local)")
      ->expected(6);
  CLI11_PARSE(app, argc, argv);
  options.trim = !no_trim;
  if (no_lod) options.lod_face_fractions.clear();

  auto truth = dense::ReadMeshPly(truth_file);
  if (!truth.ok()) {
    std::cerr << truth.status() << "\n";
    return 1;
  }
  const Eigen::Vector3d origin = OriginOf(*truth);
  for (auto& v : truth->vertices) v -= origin;  // into the local frame, like the pipeline's files
  if (box_values.size() == 6) {
    // The simulator's ground runs kilometres beyond the block: keep the block's part only.
    const evaluate::AxisBox crop{{box_values[0], box_values[1], box_values[2]},
                                 {box_values[3], box_values[4], box_values[5]}};
    dense::TriangleMesh cropped;
    for (const auto& f : truth->faces) {
      const auto polygon = evaluate::ClipTriangleToBox(truth->vertices[f[0]], truth->vertices[f[1]],
                                                       truth->vertices[f[2]], crop);
      const uint32_t first = static_cast<uint32_t>(cropped.vertices.size());
      for (const auto& p : polygon) cropped.vertices.push_back(p);
      for (uint32_t k = 1; k + 1 < polygon.size(); ++k)
        cropped.faces.push_back({first, first + k, first + k + 1});
    }
    *truth = std::move(cropped);
  }
  std::filesystem::create_directories(out_dir);
  {
    Eigen::Vector3d lo = truth->vertices[0], hi = truth->vertices[0];
    for (const auto& v : truth->vertices) lo = lo.cwiseMin(v), hi = hi.cwiseMax(v);
    std::cerr << "truth: " << truth->vertices.size() << " vertices, " << truth->faces.size()
              << " faces, area " << evaluate::MeshArea(*truth) << " m², box " << lo.transpose()
              << " .. " << hi.transpose() << "\n";
  }
  if (cloud_file.empty()) {
    cloud_file = (std::filesystem::path(out_dir) / "dense.ply").string();
    const dense::DenseCloud cloud = Sample(*truth, per_m2, noise_m, 1);
    std::cerr << "sampled " << cloud.points.size() << " points\n";
    if (auto s = dense::WriteCloudPly(cloud_file, cloud); !s.ok()) {
      std::cerr << s << "\n";
      return 1;
    }
  }
  StderrProgress progress;
  auto summary = mesh::RunMesh(options, {cloud_file, out_dir}, progress);
  if (!summary.ok()) {
    std::cerr << summary.status() << "\n";
    return 1;
  }
  // The process's peak resident memory so far (the mesh stage's, as nothing heavier ran before
  // it), from /proc; -1 where there is no /proc.
  const double peak_rss_mb = PeakRssMb();
  auto result = dense::ReadMeshPly(std::filesystem::path(out_dir) / "mesh.ply");
  if (!result.ok()) {
    std::cerr << result.status() << "\n";
    return 1;
  }
  evaluate::AxisBox box{truth->vertices[0], truth->vertices[0]};
  for (const auto& v : truth->vertices) {
    box.min = box.min.cwiseMin(v);
    box.max = box.max.cwiseMax(v);
  }
  // A margin, so that a surface reconstructed within the noise of a plane at the box's border
  // (a ground at z = min) is not cut in half.
  box.min.array() -= 0.25;
  box.max.array() += 0.25;
  // Truth-surface samples without noise, to see holes in the result.
  const dense::DenseCloud check = Sample(*truth, 100, 0.0, 2);
  std::vector<Eigen::Vector3d> check_points;
  for (const auto& p : check.points) check_points.push_back(p.position.cast<double>());
  nlohmann::json out;
  out["summary"] = summary->ToJson();
  out["peak_rss_mb"] = peak_rss_mb;
  out["seconds"] = summary->seconds_total;
  auto to_truth = evaluate::PointToMeshDistances(result->vertices, *truth);
  auto from_truth = evaluate::PointToMeshDistances(check_points, *result);
  if (to_truth.ok()) out["mesh_to_truth"] = evaluate::ComputeDistanceStats(*to_truth).ToJson();
  if (from_truth.ok()) out["truth_to_mesh"] = evaluate::ComputeDistanceStats(*from_truth).ToJson();
  const double true_area = evaluate::MeshAreaInBox(*truth, box);
  const double area = evaluate::MeshAreaInBox(*result, box);
  out["true_area_in_box_m2"] = true_area;
  out["area_in_box_m2"] = area;
  out["area_ratio"] = area / true_area;
  for (const auto& lod : summary->lods) {
    auto lod_mesh = dense::ReadMeshPly(std::filesystem::path(out_dir) / lod.file);
    if (!lod_mesh.ok()) continue;
    auto d = evaluate::PointToMeshDistances(check_points, *lod_mesh);
    if (d.ok()) out["truth_to_" + lod.file] = evaluate::ComputeDistanceStats(*d).ToJson();
  }
  std::cout << out.dump(1) << "\n";
  return 0;
}
