// Shared helpers of the simulator tests: generate the `tiny` block once per test binary and read
// it back through its files (the way the pipeline will), with the library's scene rebuilt from
// the same seed where a test needs ray casting against the truth.
#pragma once

#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "tests/sim/geometry.h"
#include "tests/sim/io.h"
#include "tests/sim/platforms.h"

namespace citymesh::sim::testing {

namespace fs = std::filesystem;

inline std::string SimulatorBinary() {
  const char* dir = std::getenv("CITYMESH_BIN_DIR");
  // Without ctest's environment: test binaries live in build/bin beside the simulator.
  fs::path bin = dir ? fs::path(dir) : fs::read_symlink("/proc/self/exe").parent_path();
  return (bin / "citymesh-simulate").string();
}

inline fs::path MakeTempDir(const std::string& tag) {
  std::string tmpl = (fs::temp_directory_path() / ("citymesh-sim-" + tag + "-XXXXXX")).string();
  if (!mkdtemp(tmpl.data())) throw std::runtime_error("mkdtemp failed");
  return tmpl;
}

// Runs citymesh-simulate and returns its exit status.
inline int RunSimulator(const std::string& args) {
  const std::string cmd = SimulatorBinary() + " " + args;
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

// CITYMESH_SIM_REUSE_BLOCK=DIR (a `tiny` block written with the same seed) skips generation
// while iterating on a test; the folder is then left in place.
inline fs::path GenerateTiny(const std::string& tag, uint64_t seed) {
  if (const char* reuse = std::getenv("CITYMESH_SIM_REUSE_BLOCK"); reuse && *reuse) {
    const fs::path copy = MakeTempDir(tag);
    fs::copy(reuse, copy / "block", fs::copy_options::recursive);
    return copy / "block";
  }
  const fs::path dir = MakeTempDir(tag);
  const int rc = RunSimulator("--preset tiny --seed " + std::to_string(seed) + " --quiet --out " +
                              (dir / "block").string() + " > " + (dir / "summary.json").string());
  if (rc != 0)
    throw std::runtime_error("citymesh-simulate failed with status " + std::to_string(rc));
  return dir / "block";
}

inline nlohmann::json ReadJson(const fs::path& p) {
  std::ifstream f(p);
  if (!f) throw std::runtime_error("cannot open " + p.string());
  return nlohmann::json::parse(f);
}

struct FileCamera {
  std::string file, sensor, platform;
  Camera camera;  // local frame
  double time_s = 0;
};

// Cameras from truth/cameras.json (or block.json), shifted into the block's local frame.
inline std::vector<FileCamera> ReadCameras(const fs::path& json_file, const Vec3& origin) {
  const nlohmann::json j = ReadJson(json_file);
  std::map<std::string, std::pair<Intrinsics, std::string>> sensors;
  for (const auto& s : j.at("sensors")) {
    Intrinsics k;
    k.width = s.at("width"), k.height = s.at("height");
    k.fx = s.at("fx"), k.fy = s.at("fy"), k.cx = s.at("cx"), k.cy = s.at("cy");
    k.k1 = s.at("k1"), k.k2 = s.at("k2"), k.k3 = s.at("k3"), k.p1 = s.at("p1"), k.p2 = s.at("p2");
    sensors[s.at("id")] = {k, s.at("platform")};
  }
  std::vector<FileCamera> out;
  for (const auto& im : j.at("images")) {
    FileCamera c;
    c.file = im.at("file");
    c.sensor = im.at("sensor");
    c.platform = sensors.at(c.sensor).second;
    c.camera.k = sensors.at(c.sensor).first;
    for (int r = 0; r < 3; ++r) {
      c.camera.pose.center[r] = im.at("center").at(r).get<double>() - origin[r];
      for (int k = 0; k < 3; ++k)
        c.camera.pose.world_from_cam(r, k) = im.at("world_from_cam").at(r).at(k).get<double>();
    }
    const std::string t = im.at("time");
    c.time_s = ParseUtc(t.substr(0, 19) + "Z") + std::stod("0" + t.substr(19, 4));
    out.push_back(c);
  }
  return out;
}

inline Vec3 LocalOrigin(const fs::path& block_dir) {
  const nlohmann::json b = ReadJson(block_dir / "block.json");
  const auto& o = b.at("x-simulator").at("local_origin");
  return Vec3(o.at(0).get<double>(), o.at(1).get<double>(), o.at(2).get<double>());
}

inline uint64_t BlockSeed(const fs::path& block_dir) {
  return ReadJson(block_dir / "block.json").at("x-simulator").at("seed").get<uint64_t>();
}

}  // namespace citymesh::sim::testing
