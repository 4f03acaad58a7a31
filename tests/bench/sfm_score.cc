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

using citymesh::evaluate::CameraPose;
using citymesh::evaluate::PosesOfBlock;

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
      auto step = citymesh::evaluate::PosesOfSfmStep(poses_json);
      if (!step.ok())
        throw std::runtime_error(poses_file + ": " + std::string(step.status().message()));
      estimate = std::move(*step);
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
