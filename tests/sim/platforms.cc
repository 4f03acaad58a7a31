#include "tests/sim/platforms.h"

#include <cmath>
#include <cstdio>
#include <ctime>
#include <stdexcept>

#include "tests/sim/random.h"

namespace citymesh::sim {

const char* PlatformName(Platform p) {
  switch (p) {
    case Platform::kAerial:
      return "aerial";
    case Platform::kMms:
      return "mms";
    case Platform::kBackpack:
      return "backpack";
  }
  return "?";
}

double ParseUtc(const std::string& iso) {
  std::tm tm{};
  int ok = std::sscanf(iso.c_str(), "%d-%d-%dT%d:%d:%dZ", &tm.tm_year, &tm.tm_mon, &tm.tm_mday,
                       &tm.tm_hour, &tm.tm_min, &tm.tm_sec);
  if (ok != 6) throw std::invalid_argument("bad UTC time '" + iso + "', want YYYY-MM-DDTHH:MM:SSZ");
  tm.tm_year -= 1900;
  tm.tm_mon -= 1;
  return static_cast<double>(timegm(&tm));
}

std::string FormatUtc(double unix_s) {
  const double rounded = std::round(unix_s * 1000.0) / 1000.0;
  const std::time_t whole = static_cast<std::time_t>(std::floor(rounded));
  const int ms = static_cast<int>(std::lround((rounded - std::floor(rounded)) * 1000.0)) % 1000;
  std::tm tm{};
  gmtime_r(&whole, &tm);
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, ms);
  return buf;
}

Mat3 BodyRotation(const Station& st) { return RotZ(st.yaw); }

Pose CameraPose(const Sensor& sensor, const Vec3& body_position, const Mat3& world_from_body) {
  Pose p;
  p.center = body_position + world_from_body * sensor.lever_m;
  p.world_from_cam = world_from_body * sensor.body_from_cam;
  return p;
}

namespace {

// Camera looking along body-frame yaw (left positive) and pitch (up positive), image up = up.
Mat3 BodyFromCam(double yaw_deg, double pitch_deg) {
  const double y = Deg2Rad(yaw_deg), p = Deg2Rad(pitch_deg);
  const Vec3 f(std::cos(p) * std::cos(y), std::cos(p) * std::sin(y), std::sin(p));
  return LookRotation(f, Vec3::UnitZ());
}

// Calibrated lenses differ a little per camera; the values come from the seed.
Intrinsics MakeIntrinsics(int w, int h, double fx, uint64_t seed, uint64_t cam, double k1_base) {
  Rng rng(seed, Stream::kIntrinsics, cam);
  Intrinsics k;
  k.width = w;
  k.height = h;
  k.fx = fx * (1.0 + rng.Uniform(-0.01, 0.01));
  k.fy = k.fx * (1.0 + rng.Uniform(-0.001, 0.001));
  k.cx = w / 2.0 + rng.Uniform(-0.01, 0.01) * w;
  k.cy = h / 2.0 + rng.Uniform(-0.01, 0.01) * h;
  k.k1 = k1_base * (1.0 + rng.Uniform(-0.2, 0.2));
  k.k2 = -0.3 * k1_base * rng.Uniform(0.5, 1.5);
  k.k3 = 0.0;
  k.p1 = rng.Uniform(-2e-4, 2e-4);
  k.p2 = rng.Uniform(-2e-4, 2e-4);
  return k;
}

void AddSensor(Survey& s, Platform p, const std::string& rig, const std::string& name,
               const Intrinsics& k, const Mat3& body_from_cam, const Vec3& lever, double vig) {
  Sensor sensor;
  sensor.id = rig + "-" + name;
  sensor.platform = p;
  sensor.rig = rig;
  sensor.short_name = name;
  sensor.k = k;
  sensor.body_from_cam = body_from_cam;
  sensor.lever_m = lever;
  sensor.vignetting = vig;
  s.sensors.push_back(sensor);
}

void AddShots(Survey& s, const Station& st, int station_index) {
  const Mat3 wfb = BodyRotation(st);
  for (size_t i = 0; i < s.sensors.size(); ++i) {
    const Sensor& sensor = s.sensors[i];
    if (sensor.platform != st.platform) continue;
    Shot shot;
    shot.sensor = static_cast<int>(i);
    shot.station = station_index;
    char name[64];
    std::snprintf(name, sizeof(name), "%04d_%s.jpg", st.index + 1, sensor.short_name.c_str());
    shot.file = std::string("images/") + PlatformName(st.platform) + "/" + name;
    shot.camera.k = sensor.k;
    shot.camera.pose = CameraPose(sensor, st.position, wfb);
    // Poses are written with 0.1 mm / 1e-9 resolution; render from exactly what is written so
    // that the truth file is the truth.
    for (int r = 0; r < 3; ++r) {
      shot.camera.pose.center[r] = std::round(shot.camera.pose.center[r] * 1e4) / 1e4;
      for (int c = 0; c < 3; ++c)
        shot.camera.pose.world_from_cam(r, c) =
            std::round(shot.camera.pose.world_from_cam(r, c) * 1e9) / 1e9;
    }
    s.shots.push_back(shot);
  }
}

void PlanTerrestrial(Survey& s, Platform p, const TerrestrialPlan& plan) {
  double t = ParseUtc(plan.start_utc);
  double dist = 0;
  int index = 0;
  for (const TerrestrialRun& run : plan.runs) {
    for (double d = run.s_begin; d <= run.s_end + 1e-9; d += plan.spacing_m) {
      Vec3 tangent;
      const Vec3 pt = run.path.At(d, &tangent);
      Station st;
      st.platform = p;
      st.index = index++;
      st.time_s = t;
      st.position = pt;  // paths carry the walking / driving surface height
      st.yaw = std::atan2(tangent.y(), tangent.x());
      st.distance_m = dist;
      s.stations.push_back(st);
      AddShots(s, st, static_cast<int>(s.stations.size() - 1));
      t += plan.spacing_m / plan.speed_mps;
      dist += plan.spacing_m;
    }
    t += 20.0;  // turning / walking to the next run
    dist += 20.0;
  }
}

}  // namespace

Survey PlanSurvey(const Scene& scene, const AerialPlan& a, const TerrestrialPlan& mms,
                  const TerrestrialPlan& bp, uint64_t seed) {
  Survey s;
  // Aerial 5-camera oblique rig (nadir + 4 x 45°), body x = flight direction.
  {
    const Intrinsics base = MakeIntrinsics(a.width, a.height, a.fx, seed, 0, -0.02);
    Mat3 nadir = LookRotation(Vec3(0, 0, -1), Vec3::UnitX());  // image top = forward
    AddSensor(s, Platform::kAerial, "uav", "nadir", base, nadir, Vec3::Zero(), 0.25);
    const char* names[] = {"fwd", "left", "back", "right"};
    for (int i = 0; i < 4; ++i) {
      const double oblique_fx = a.fx * 1.25;  // obliques carry longer lenses, as on real rigs
      AddSensor(s, Platform::kAerial, "uav", names[i],
                MakeIntrinsics(a.width, a.height, oblique_fx, seed, 1 + i, -0.03),
                BodyFromCam(90.0 * i, -45.0),
                Vec3(0.05 * std::cos(kPi / 2 * i), 0.05 * std::sin(kPi / 2 * i), 0), 0.3);
    }
  }
  // MMS: six cameras on a roof rack at 2.5 m; front and rear look down onto the car body.
  {
    const struct {
      const char* name;
      double yaw, pitch;
    } cams[] = {{"front", 0, -15},  {"front-left", 45, -3}, {"left", 90, -5},
                {"rear", 180, -15}, {"right", -90, -5},     {"front-right", -45, -3}};
    for (int i = 0; i < 6; ++i) {
      const Vec3 lever(0.12 * std::cos(Deg2Rad(cams[i].yaw)), 0.12 * std::sin(Deg2Rad(cams[i].yaw)),
                       2.5);
      AddSensor(s, Platform::kMms, "mms", cams[i].name,
                MakeIntrinsics(mms.width, mms.height, mms.fx, seed, 10 + i, -0.06),
                BodyFromCam(cams[i].yaw, cams[i].pitch), lever, 0.35);
    }
  }
  // Backpack: five cameras on a mast behind the operator's head at ~2.05 m.
  {
    const struct {
      const char* name;
      double yaw, pitch;
    } cams[] = {{"front", 0, -25},
                {"left", 72, -8},
                {"rear-left", 144, -8},
                {"rear-right", -144, -8},
                {"right", -72, -8}};
    for (int i = 0; i < 5; ++i) {
      const Vec3 lever(-0.15 + 0.08 * std::cos(Deg2Rad(cams[i].yaw)),
                       0.08 * std::sin(Deg2Rad(cams[i].yaw)), 2.05);
      AddSensor(s, Platform::kBackpack, "backpack", cams[i].name,
                MakeIntrinsics(bp.width, bp.height, bp.fx, seed, 20 + i, -0.08),
                BodyFromCam(cams[i].yaw, cams[i].pitch), lever, 0.4);
    }
  }

  // Aerial strips: along x, spacing from the overlaps of the nadir footprint.
  {
    const double gsd = a.height_m / a.fx;
    const double along = a.height * gsd, across = a.width * gsd;
    const double base = along * (1.0 - a.forward_overlap);
    const double gap = across * (1.0 - a.side_overlap);
    double t = ParseUtc(a.start_utc);
    int index = 0;
    for (int strip = 0; strip < a.strips; ++strip) {
      const double y = a.center.y() + (strip - 0.5 * (a.strips - 1)) * gap;
      const bool east = strip % 2 == 0;  // serpentine pattern
      for (int k = 0; k < a.stations_per_strip; ++k) {
        const int kk = east ? k : a.stations_per_strip - 1 - k;
        const double x = a.center.x() + (kk - 0.5 * (a.stations_per_strip - 1)) * base;
        Station st;
        st.platform = Platform::kAerial;
        st.index = index++;
        st.time_s = t;
        st.position = Vec3(x, y, a.height_m);
        st.yaw = east ? 0.0 : kPi;
        st.distance_m = index * base;
        s.stations.push_back(st);
        AddShots(s, st, static_cast<int>(s.stations.size() - 1));
        t += base / a.speed_mps;
      }
      t += 25.0;  // turn
    }
  }
  PlanTerrestrial(s, Platform::kMms, mms);
  PlanTerrestrial(s, Platform::kBackpack, bp);
  return s;
}

}  // namespace citymesh::sim
