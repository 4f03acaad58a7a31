// citymesh-simulate: writes a survey block (DESIGN.md §4) and its ground truth for a preset and
// a seed. Same preset + seed -> byte-identical files.
#pragma once

#include <cstdint>
#include <string>

#include "tests/sim/gnss.h"
#include "tests/sim/lidar.h"
#include "tests/sim/platforms.h"
#include "tests/sim/scene.h"

namespace citymesh::sim {

struct SimulateOptions {
  std::string preset = "tiny";  // tiny | small | city
  uint64_t seed = 1;
  std::string out_dir;
  bool contact_sheet = false;
  int samples_per_pixel = 4;  // rounded to a square number (2x2, 3x3, ...)
  int jpeg_quality = 92;
  double io_error_scale = 1.0;  // calibration error of the block's IO vs truth (0 = exact)
  // Aerial image size and focal length times this (same footprint, GSD / this): resolution
  // studies, e.g. the aerial↔terrestrial linking against the GSD ratio.
  double aerial_resolution_scale = 1.0;
  double gcp_pixel_sigma = 0.3;
  double gcp_survey_sigma_m = 0.01;
  GnssOptions gnss;
  bool quiet = false;
  bool dry_run = false;    // plan only: count images, write nothing
  std::string scene_file;  // external scene (.ply) instead of the procedural city
  std::string paths_file;  // with scene_file: MMS / backpack paths (JSON), optional
  void Check() const;      // throws std::invalid_argument naming the field
};

struct Preset {
  std::string name;
  SceneConfig scene;
  AerialPlan aerial;
  TerrestrialPlan mms, backpack;
  LidarOptions lidar;
};

// Plans need the scene (roads, alley); the scene config comes first.
SceneConfig PresetSceneConfig(const std::string& name);
Preset MakePreset(const std::string& name, const Scene& scene);
// For an external scene: aerial strips over its bounding box with the preset's overlaps and image
// sizes; MMS and backpack runs along the polylines of `paths_file`
// ({"mms": [[x, y], ...], "backpack": [[x, y], ...]}, scene CRS), on the surface found by a
// vertical ray, or without a paths file along free corridors found by ray casting
// (external.h); GCP targets on free flat ground and roofs are added to the scene's geometry.
Preset MakeExternalPreset(const std::string& name, Scene* scene, const std::string& paths_file);

struct SimulateSummary {
  int images = 0, aerial = 0, mms = 0, backpack = 0;
  size_t lidar_points = 0;
  int gcps = 0, gcp_observations = 0;
  int gcps_observed = 0;  // GCPs with two or more image observations (the dry run: from geometry)
  double seconds = 0;
};

SimulateSummary Simulate(const SimulateOptions& options);

}  // namespace citymesh::sim
