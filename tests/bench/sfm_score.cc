// citymesh-sfm-score: camera pose error of an SfM result against true cameras, as JSON.
//
//   citymesh-sfm-score --poses sfm/steps/final.json --truth truth/cameras.json [--align]
//
// --poses reads a citymesh-sfm-step/1 file (what the sfm stage writes after each step, block CRS)
// or a block.json (its initial poses: the "GNSS only" line of an ablation). --align removes a
// similarity first (blocks without control points). Only registered images are scored; the
// output says how many of each platform there were.
#include <CLI/CLI.hpp>
#include <fstream>
#include <iostream>

#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/evaluate/pose_error.h"

namespace {

using citymesh::evaluate::CameraPose;

Eigen::Vector3d ReadVector(const nlohmann::json& j) {
  return {j.at(0).get<double>(), j.at(1).get<double>(), j.at(2).get<double>()};
}

Eigen::Matrix3d ReadMatrix(const nlohmann::json& rows) {
  Eigen::Matrix3d m;
  for (int r = 0; r < 3; ++r) m.row(r) = ReadVector(rows.at(r)).transpose();
  return m;
}

std::vector<CameraPose> PosesOfBlock(const citymesh::api::Block& block) {
  std::vector<CameraPose> poses;
  for (const citymesh::api::Image& image : block.images) {
    const citymesh::api::Sensor* sensor = citymesh::api::FindSensor(block, image.sensor);
    poses.push_back({image.file,
                     sensor ? std::string(citymesh::api::PlatformName(sensor->platform)) : "",
                     image.center, image.world_from_cam});
  }
  return poses;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app("camera pose error of an SfM result against true cameras, as JSON");
  std::string poses_file, truth_file;
  bool align = false;
  app.add_option("--poses", poses_file, "sfm/steps/<step>.json or a block.json")->required();
  app.add_option("--truth", truth_file, "truth/cameras.json")->required();
  app.add_flag("--align", align, "remove a 7-parameter similarity first");
  CLI11_PARSE(app, argc, argv);
  try {
    std::ifstream poses_in(poses_file), truth_in(truth_file);
    if (!poses_in) throw std::runtime_error("cannot read --poses " + poses_file);
    if (!truth_in) throw std::runtime_error("cannot read --truth " + truth_file);
    const nlohmann::json poses_json = nlohmann::json::parse(poses_in);
    const nlohmann::json truth_json = nlohmann::json::parse(truth_in);
    auto truth = citymesh::api::ParseTruthCameras(truth_json);
    if (!truth.ok())
      throw std::runtime_error(truth_file + ": " + std::string(truth.status().message()));
    std::vector<CameraPose> estimate;
    if (poses_json.value("format", "") == "citymesh-sfm-step/1") {
      for (const nlohmann::json& image : poses_json.at("images")) {
        if (!image.value("registered", true)) continue;
        estimate.push_back({image.at("file").get<std::string>(), image.value("platform", ""),
                            ReadVector(image.at("center")),
                            ReadMatrix(image.at("world_from_cam"))});
      }
    } else {
      auto block = citymesh::api::ParseBlock(poses_json);
      if (!block.ok())
        throw std::runtime_error(poses_file + ": " + std::string(block.status().message()));
      estimate = PosesOfBlock(*block);
    }
    auto summary = citymesh::evaluate::ComparePoses(estimate, PosesOfBlock(*truth),
                                                    {.align_similarity = align});
    if (!summary.ok()) throw std::runtime_error(std::string(summary.status().message()));
    nlohmann::json out = summary->ToJson();
    out["poses"] = poses_file;
    out["aligned"] = align;
    std::cout << out.dump() << "\n";
  } catch (const std::exception& e) {
    std::cerr << "citymesh-sfm-score: error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
