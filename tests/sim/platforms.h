// Sensors, rigs and trajectories of the three platforms: the oblique UAV rig flown in strips, the
// car-roof mobile-mapping rig driven along road centre lines, and the backpack rig walked along
// sidewalks and through the alley. A Shot is one image: sensor + station + time + true pose.
#pragma once

#include <string>
#include <vector>

#include "tests/sim/geometry.h"
#include "tests/sim/scene.h"

namespace citymesh::sim {

enum class Platform { kAerial, kMms, kBackpack };
const char* PlatformName(Platform p);

// Body frame of every platform: x forward, y left, z up; origin on the ground under the rig for
// vehicles and people, at the rig itself for the UAV.
struct Sensor {
  std::string id;
  Platform platform;
  std::string rig;
  std::string short_name;  // camera name within the rig ("nadir", "front", ...)
  Intrinsics k;
  Mat3 body_from_cam = Mat3::Identity();
  Vec3 lever_m = Vec3::Zero();  // camera centre in the body frame
  double vignetting = 0.3;      // relative fall-off at the image corner
};

struct Station {
  Platform platform;
  int index = 0;          // per platform
  double time_s = 0;      // Unix time
  Vec3 position;          // body origin, local frame
  double yaw = 0;         // heading, radians counter-clockwise from +x
  double distance_m = 0;  // along the trajectory (GNSS error models are distance-based)
};

struct Shot {
  int sensor = 0;
  int station = 0;   // index into Survey::stations
  std::string file;  // relative to the block folder
  Camera camera;     // true, local frame
};

struct AerialPlan {
  int width = 640, height = 480;
  double fx = 800;        // pixels; nominal GSD = height_m / fx
  double height_m = 120;  // above ground
  int strips = 2, stations_per_strip = 2;
  double forward_overlap = 0.8, side_overlap = 0.6;
  Vec2 center = Vec2::Zero();  // local xy of the block centre
  double speed_mps = 8;
  std::string start_utc = "2016-11-07T02:31:05Z";
};
struct TerrestrialRun {
  Path path;
  double s_begin = 0, s_end = 0;
};
struct TerrestrialPlan {
  int width = 512, height = 384;
  double fx = 400;
  double spacing_m = 3;
  double speed_mps = 8;
  std::vector<TerrestrialRun> runs;
  std::string start_utc;
};

struct Survey {
  std::vector<Sensor> sensors;
  std::vector<Station> stations;
  std::vector<Shot> shots;
};

// Unix seconds from "YYYY-MM-DDTHH:MM:SSZ".
double ParseUtc(const std::string& iso);
// "YYYY-MM-DDTHH:MM:SS.mmmZ"
std::string FormatUtc(double unix_s);

Survey PlanSurvey(const Scene& scene, const AerialPlan& aerial, const TerrestrialPlan& mms,
                  const TerrestrialPlan& backpack, uint64_t seed);

// World pose of a camera of a rig at a station.
Pose CameraPose(const Sensor& sensor, const Vec3& body_position, const Mat3& world_from_body);
Mat3 BodyRotation(const Station& st);

}  // namespace citymesh::sim
