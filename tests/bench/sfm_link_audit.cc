// citymesh-sfm-link-audit: how wrong are the aerial ↔ terrestrial links an sfm stage kept? (development
// tool on simulated blocks; not used by the pipeline)
//
//   citymesh-sfm-link-audit --model RUN/sfm --truth BLOCK/truth/cameras.json [--json out.json]
//
// Every point of the COLMAP model whose track holds both aerial and terrestrial observations is
// a link. For each of its aerial observations, the error is the distance between its TRUE ray
// and the true rays of the track's terrestrial observations (median over them), seen from the
// aerial camera, in aerial pixels. A mismatch ALONG the epipolar line (a depth error along the
// terrestrial ray) keeps the rays intersecting and is not seen; scoring that would need the true
// surface (a ray cast into truth/mesh.ply, not done here). A correct link is within a pixel or two
// (matching and calibration noise); a mismatch across the epipolar line is many pixels off.
// This separates "the links are wrong" from "the adjustment cannot use right links".
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "api/block.h"
#include "worker/sfm/adjust/colmap_model.h"
#include "worker/sfm/model/camera.h"

namespace cm = citymesh;
namespace sfm = citymesh::sfm;

namespace {

struct TrueCamera {
  sfm::Intrinsics intrinsics;
  sfm::Pose pose;  // local frame of the model
  std::string platform;
};

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

nlohmann::json Stats(const std::vector<double>& errors_px) {
  nlohmann::json j;
  j["links"] = errors_px.size();
  for (double q : {0.5, 0.9, 0.99}) {
    j["p" + std::to_string(static_cast<int>(q * 100))] = Percentile(errors_px, q);
  }
  for (double t : {1.0, 2.0, 5.0}) {
    const auto within = std::count_if(errors_px.begin(), errors_px.end(),
                                      [t](double e) { return e <= t; });
    j["share_within_" + std::to_string(static_cast<int>(t)) + "px"] =
        errors_px.empty() ? 0.0 : static_cast<double>(within) / errors_px.size();
  }
  return j;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"error of the aerial-terrestrial links of an sfm model, against true cameras"};
  std::string model_dir, truth_file, json_out;
  app.add_option("--model", model_dir, "the sfm stage's COLMAP text folder (with origin.json)")
      ->required();
  app.add_option("--truth", truth_file, "truth/cameras.json of the simulated block")->required();
  app.add_option("--json", json_out, "also write the summary here");
  CLI11_PARSE(app, argc, argv);
  try {
    std::ifstream origin_in(std::filesystem::path(model_dir) / "origin.json");
    std::ifstream truth_in(truth_file);
    if (!origin_in) throw std::runtime_error("cannot read " + model_dir + "/origin.json");
    if (!truth_in) throw std::runtime_error("cannot read --truth " + truth_file);
    const nlohmann::json origin_json = nlohmann::json::parse(origin_in);
    const Eigen::Vector3d origin(origin_json.at("origin")[0].get<double>(),
                                 origin_json.at("origin")[1].get<double>(),
                                 origin_json.at("origin")[2].get<double>());
    auto truth = cm::api::ParseTruthCameras(nlohmann::json::parse(truth_in));
    if (!truth.ok()) throw std::runtime_error(truth_file + ": " + std::string(truth.status().message()));
    auto model = sfm::ReadColmapText(model_dir);
    if (!model.ok()) throw std::runtime_error(std::string(model.status().message()));

    std::map<std::string, const cm::api::Sensor*> sensors;
    for (const auto& s : truth->sensors) sensors[s.id] = &s;
    std::map<int, TrueCamera> cameras;  // by COLMAP image id
    std::map<int, const sfm::ColmapImage*> images;
    for (const auto& image : model->images) {
      const cm::api::Image* t = cm::api::FindImage(*truth, image.name);
      if (t == nullptr) throw std::runtime_error("image " + image.name + " is not in the truth");
      const cm::api::Sensor& s = *sensors.at(t->sensor);
      TrueCamera c;
      c.intrinsics = sfm::Intrinsics::FromSensor(s);
      c.pose.world_from_cam = t->world_from_cam;
      c.pose.center = t->center - origin;
      c.platform = std::string(cm::api::PlatformName(s.platform));
      cameras[image.id] = c;
      images[image.id] = &image;
    }

    std::map<std::string, std::vector<double>> errors;  // by terrestrial platform, and "all"
    int points = 0, single_terrestrial = 0;
    for (const auto& point : model->points) {
      std::vector<std::pair<const TrueCamera*, Eigen::Vector2d>> aerial, terrestrial;
      for (const auto& e : point.track) {
        const TrueCamera& c = cameras.at(e.image_id);
        const Eigen::Vector2d xy = images.at(e.image_id)->points2d.at(e.point2d_idx).xy;
        (c.platform == "aerial" ? aerial : terrestrial).push_back({&c, xy});
      }
      if (aerial.empty() || terrestrial.empty()) continue;
      ++points;
      const std::string platform = terrestrial.front().first->platform;
      // Per aerial observation: the distance between its true ray and each terrestrial
      // observation's true ray, in aerial pixels at the point; the median over the terrestrial
      // observations (a mismatched terrestrial keypoint in the track does not blame the link).
      // Not a triangulation of the terrestrial rays: their baselines are short, and a depth error
      // along them would show as an aerial error of a correct link.
      single_terrestrial += terrestrial.size() == 1;
      for (const auto& [c, xy] : aerial) {
        const Eigen::Vector3d da = sfm::WorldRayFromPixel(c->intrinsics, c->pose, xy).normalized();
        const double depth_m = (point.xyz - c->pose.center).norm();
        std::vector<double> per_terrestrial;
        for (const auto& [tc, txy] : terrestrial) {
          const Eigen::Vector3d dt =
              sfm::WorldRayFromPixel(tc->intrinsics, tc->pose, txy).normalized();
          const double distance_m = sfm::RayDistance(tc->pose.center, dt, c->pose.center, da);
          per_terrestrial.push_back(distance_m * c->intrinsics.fx() / std::max(depth_m, 1.0));
        }
        const double error_px = Percentile(per_terrestrial, 0.5);
        errors[platform].push_back(error_px);
        errors["all"].push_back(error_px);
      }
    }
    nlohmann::json out;
    out["model"] = model_dir;
    out["link_points"] = points;
    out["link_points_with_one_terrestrial_observation"] = single_terrestrial;
    for (const auto& [platform, e] : errors) out["aerial_error_px"][platform] = Stats(e);
    std::cout << out.dump(1) << "\n";
    if (!json_out.empty()) std::ofstream(json_out) << out.dump(1) << "\n";
  } catch (const std::exception& e) {
    std::cerr << "citymesh-sfm-link-audit: error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
