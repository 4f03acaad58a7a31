#include "worker/sfm/adjust/synthetic_scene.h"

#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <random>

#include "worker/core/progress.h"
#include "worker/sfm/adjust/triangulation.h"

namespace citymesh::sfm::testing {
namespace {

constexpr double kDegToRad = M_PI / 180.0;
// A realistic projected-grid location (Hong Kong 1980 grid): the code must cope with it.
const Eigen::Vector3d kGridOffset(836000.0, 819000.0, 0.0);

// Camera looking along `forward` (world), x right, y down, world up = +z.
Eigen::Matrix3d LookAlong(const Eigen::Vector3d& forward_in) {
  const Eigen::Vector3d z = forward_in.normalized();
  Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  if (std::abs(z.dot(up)) > 0.99) up = Eigen::Vector3d::UnitY();  // nadir: top towards +y
  const Eigen::Vector3d x = z.cross(up).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d r;
  r.col(0) = x, r.col(1) = y, r.col(2) = z;
  return r;
}

Eigen::Matrix3d SmallRotation(std::mt19937_64& rng, double sigma_deg) {
  std::normal_distribution<double> n(0.0, sigma_deg * kDegToRad);
  const Eigen::Vector3d aa(n(rng), n(rng), n(rng));
  if (aa.norm() == 0) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(aa.norm(), aa.normalized()).toRotationMatrix();
}

std::string TimeOf(int station) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "2026-01-01T%02d:%02d:%02d.000Z", station / 3600,
                (station / 60) % 60, station % 60);
  return buffer;
}

api::Sensor MakeSensor(const std::string& id, api::Platform platform, const std::string& rig,
                       double f, int w, int h, int variant) {
  api::Sensor s;
  s.id = id;
  s.platform = platform;
  s.rig = rig;
  s.width = w, s.height = h;
  s.fx = f * (1.0 + 0.001 * variant), s.fy = s.fx * 0.9995;
  s.cx = w / 2.0 + 3.0 - variant, s.cy = h / 2.0 - 2.0 + 0.5 * variant;
  s.k1 = -0.06 + 0.01 * variant, s.k2 = 0.015, s.k3 = -0.002;
  s.p1 = 2e-4, s.p2 = -1e-4;
  return s;
}

api::Sensor Perturb(const api::Sensor& s, double e, std::mt19937_64& rng) {
  std::uniform_int_distribution<int> coin(0, 1);
  auto sign = [&] { return coin(rng) ? 1.0 : -1.0; };
  api::Sensor p = s;
  const double f = 1.0 + sign() * e;
  p.fx *= f, p.fy *= f;
  p.cx += sign() * e * s.cx, p.cy += sign() * e * s.cy;
  p.k1 *= 1.0 + sign() * e, p.k2 *= 1.0 + sign() * e, p.k3 *= 1.0 + sign() * e;
  p.p1 *= 1.0 + sign() * e, p.p2 *= 1.0 + sign() * e;
  return p;
}

struct Station {
  Eigen::Vector3d center;
  Eigen::Matrix3d world_from_rig;
};

// Common part: images from stations × rig cameras, perturbations, projections, GCPs.
Scene Build(const SceneOptions& o, const std::vector<api::Sensor>& sensors,
            const std::vector<Eigen::Matrix3d>& rig_from_cam,
            const std::vector<Eigen::Vector3d>& center_in_rig, const std::vector<Station>& stations,
            const std::vector<Eigen::Vector3d>& points_local,
            const std::vector<Eigen::Vector3d>& gcp_local, double max_distance_m,
            const std::string& name) {
  std::mt19937_64 rng(o.seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  Scene scene;
  scene.truth.name = name;
  scene.truth.crs = "EPSG:2326";
  scene.truth.sensors = sensors;
  scene.block = scene.truth;
  for (api::Sensor& s : scene.block.sensors) s = Perturb(s, o.intrinsics_error, rng);

  // Station errors: bias + random walk + white noise of σ center_sigma_m (a bias of 0 gives the
  // aerial case of independent errors).
  Eigen::Vector3d bias(normal(rng), normal(rng), 0.3 * normal(rng));
  bias = bias.normalized() * o.bias_m;
  Eigen::Vector3d walk = Eigen::Vector3d::Zero();
  for (size_t st = 0; st < stations.size(); ++st) {
    walk += o.random_walk_m * Eigen::Vector3d(normal(rng), normal(rng), normal(rng));
    const double white_sigma = o.white_noise_m < 0 ? o.center_sigma_m : o.white_noise_m;
    const Eigen::Vector3d station_error =
        bias + walk + white_sigma * Eigen::Vector3d(normal(rng), normal(rng), normal(rng));
    const Eigen::Matrix3d station_rotation_error = SmallRotation(rng, o.rotation_sigma_deg);
    for (size_t c = 0; c < sensors.size(); ++c) {
      api::Image truth;
      truth.file = "images/" + sensors[c].id + "/" + std::to_string(st) + ".jpg";
      truth.sensor = sensors[c].id;
      truth.time = TimeOf(static_cast<int>(st));
      truth.world_from_cam = stations[st].world_from_rig * rig_from_cam[c];
      truth.center =
          stations[st].center + stations[st].world_from_rig * center_in_rig[c] + kGridOffset;
      truth.center_sigma_m = Eigen::Vector3d::Constant(o.center_sigma_m);
      truth.rotation_sigma_deg = o.rotation_sigma_deg;
      api::Image prior = truth;
      // The rig's error moves all its cameras rigidly (about the rig origin).
      const Eigen::Vector3d lever = truth.center - kGridOffset - stations[st].center;
      prior.center =
          stations[st].center + station_rotation_error * lever + kGridOffset + station_error +
          o.camera_center_noise_m * Eigen::Vector3d(normal(rng), normal(rng), normal(rng));
      prior.world_from_cam = SmallRotation(rng, o.camera_rotation_noise_deg) *
                             station_rotation_error * truth.world_from_cam;
      scene.truth.images.push_back(truth);
      scene.block.images.push_back(prior);
    }
  }

  // Projections with the true cameras.
  std::vector<Intrinsics> intrinsics;
  for (const api::Sensor& s : sensors) intrinsics.push_back(Intrinsics::FromSensor(s));
  std::vector<Pose> poses;
  for (const api::Image& image : scene.truth.images) {
    Pose pose;
    pose.world_from_cam = image.world_from_cam;
    pose.center = image.center - kGridOffset;
    poses.push_back(pose);
  }
  auto visible = [&](size_t i, const Eigen::Vector3d& x, Eigen::Vector2d* uv) {
    const Pose& pose = poses[i];
    const Eigen::Vector3d cam = pose.CamFromWorld(x);
    if (cam.z() < 1.0 || cam.norm() > max_distance_m) return false;
    const Intrinsics& k = intrinsics[i % sensors.size()];
    const auto p = ProjectWorldPoint(k, pose, x);
    if (!p || p->x() < 2 || p->y() < 2 || p->x() > k.width - 2 || p->y() > k.height - 2)
      return false;
    // Far outside the field of view the distortion polynomial folds back into the image: such
    // a point is not really seen (a real lens would not image it there).
    const Eigen::Vector2d n = NormalizedFromPixel(k, *p);
    if ((n - Eigen::Vector2d(cam.x() / cam.z(), cam.y() / cam.z())).norm() > 1e-6) return false;
    *uv = *p;
    return true;
  };
  std::vector<uint32_t> next_feature(poses.size(), 0);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  for (const Eigen::Vector3d& x : points_local) {
    std::vector<Observation> track;
    for (size_t i = 0; i < poses.size(); ++i) {
      Eigen::Vector2d uv;
      if (!visible(i, x, &uv)) continue;
      uv += o.noise_px * Eigen::Vector2d(normal(rng), normal(rng));
      track.push_back({static_cast<int>(i), 0, uv});
    }
    if (track.size() < 2) continue;
    for (Observation& obs : track) {
      obs.feature = next_feature[obs.image]++;
      if (unit(rng) < o.outlier_fraction) {
        const double angle = unit(rng) * 2 * M_PI, length = 20.0 + 40.0 * unit(rng);
        obs.uv_px += length * Eigen::Vector2d(std::cos(angle), std::sin(angle));
        ++scene.outliers;
      }
    }
    scene.points.push_back(x + kGridOffset);
    scene.tracks.push_back(std::move(track));
  }

  for (size_t g = 0; g < gcp_local.size(); ++g) {
    api::Gcp gcp;
    const bool control = static_cast<int>(g) < o.control_gcps;
    gcp.id = (control ? "GCP" : "CHK") + std::to_string(g + 1);
    gcp.role = control ? api::GcpRole::kControl : api::GcpRole::kCheck;
    gcp.xyz = gcp_local[g] + kGridOffset;
    gcp.sigma_m = Eigen::Vector3d::Constant(o.gcp_sigma_m);
    for (size_t i = 0; i < poses.size(); ++i) {
      Eigen::Vector2d uv;
      if (!visible(i, gcp_local[g], &uv)) continue;
      uv += o.noise_px * Eigen::Vector2d(normal(rng), normal(rng));
      gcp.observations.push_back({scene.truth.images[i].file, uv.x(), uv.y()});
    }
    scene.truth.gcps.push_back(gcp);
  }
  scene.block.gcps = scene.truth.gcps;
  return scene;
}

}  // namespace

Scene MakeAerialScene(const AerialOptions& a) {
  const SceneOptions& o = a.scene;
  std::vector<api::Sensor> sensors;
  std::vector<Eigen::Matrix3d> rig_from_cam;
  std::vector<Eigen::Vector3d> center_in_rig;
  const char* names[] = {"uav-nadir", "uav-fwd", "uav-back", "uav-left", "uav-right"};
  // Rig axes = nadir camera axes (x east, y south, z down when heading north).
  const Eigen::Matrix3d nadir = LookAlong(-Eigen::Vector3d::UnitZ());
  const double tilt = 40.0 * kDegToRad;
  const Eigen::Vector3d dirs[] = {
      -Eigen::Vector3d::UnitZ(),
      Eigen::Vector3d(0, std::sin(tilt), -std::cos(tilt)),
      Eigen::Vector3d(0, -std::sin(tilt), -std::cos(tilt)),
      Eigen::Vector3d(-std::sin(tilt), 0, -std::cos(tilt)),
      Eigen::Vector3d(std::sin(tilt), 0, -std::cos(tilt)),
  };
  for (int c = 0; c < 5; ++c) {
    sensors.push_back(
        MakeSensor(names[c], api::Platform::kAerial, "uav", c == 0 ? 1600 : 1900, 1600, 1200, c));
    rig_from_cam.push_back(nadir.transpose() * LookAlong(dirs[c]));
    center_in_rig.push_back(Eigen::Vector3d(0.05 * (c % 3) - 0.05, 0.04 * (c / 3), 0.0));
  }
  std::mt19937_64 rng(o.seed * 7919 + 1);
  std::vector<Station> stations;
  for (int y = 0; y < a.stations_y; ++y) {
    for (int x = 0; x < a.stations_x; ++x) {
      Station s;
      s.center = Eigen::Vector3d(x * a.spacing_m, y * a.spacing_m, a.height_m);
      // Lines flown back and forth: heading 0° / 180°, plus a few degrees of crab and tilt.
      const double heading = (y % 2 ? M_PI : 0.0);
      s.world_from_rig = SmallRotation(rng, 2.0) *
                         Eigen::AngleAxisd(heading, Eigen::Vector3d::UnitZ()).toRotationMatrix() *
                         nadir;
      stations.push_back(s);
    }
  }
  // Points: a surface with "buildings" (heights 0–20 m) around and under the flight.
  const double margin = a.height_m * 1.2;
  std::uniform_real_distribution<double> ux(-margin, (a.stations_x - 1) * a.spacing_m + margin);
  std::uniform_real_distribution<double> uy(-margin, (a.stations_y - 1) * a.spacing_m + margin);
  std::uniform_real_distribution<double> uz(0.0, 20.0);
  std::vector<Eigen::Vector3d> points;
  for (int p = 0; p < o.points; ++p) points.emplace_back(ux(rng), uy(rng), uz(rng));
  std::vector<Eigen::Vector3d> gcps;
  const double ex = (a.stations_x - 1) * a.spacing_m, ey = (a.stations_y - 1) * a.spacing_m;
  const int n_gcps = o.control_gcps + o.check_gcps;
  for (int g = 0; g < n_gcps; ++g) {
    // Control on a ring around the block, check inside: the usual survey layout.
    const bool control = g < o.control_gcps;
    const double t = 2 * M_PI * (control ? g : g - o.control_gcps) /
                     std::max(1, control ? o.control_gcps : o.check_gcps);
    const double r = control ? 0.55 : 0.25;
    gcps.emplace_back(ex / 2 + r * ex * std::cos(t), ey / 2 + r * ey * std::sin(t),
                      2.0 + 3.0 * (g % 3));
  }
  return Build(o, sensors, rig_from_cam, center_in_rig, stations, points, gcps, 250.0, "aerial");
}

Scene MakeStreetScene(const StreetOptions& s) {
  const SceneOptions& o = s.scene;
  std::vector<api::Sensor> sensors;
  std::vector<Eigen::Matrix3d> rig_from_cam;
  std::vector<Eigen::Vector3d> center_in_rig;
  const char* names[] = {"mms-front", "mms-left", "mms-right", "mms-back"};
  // Rig axes = front camera axes; the vehicle drives along +x.
  const Eigen::Matrix3d front = LookAlong(Eigen::Vector3d::UnitX());
  const Eigen::Vector3d dirs[] = {Eigen::Vector3d::UnitX(), Eigen::Vector3d(0.2, 1, 0.15),
                                  Eigen::Vector3d(0.2, -1, 0.15), -Eigen::Vector3d::UnitX()};
  const Eigen::Vector3d offsets[] = {
      {0.0, 0.0, 0.0}, {-0.3, 0.4, 0.05}, {-0.3, -0.4, 0.05}, {-0.8, 0.0, 0.0}};
  for (int c = 0; c < 4; ++c) {
    sensors.push_back(MakeSensor(names[c], api::Platform::kMms, "mms", 1000, 1600, 1200, c));
    rig_from_cam.push_back(front.transpose() * LookAlong(dirs[c]));
    center_in_rig.push_back(front.transpose() * offsets[c]);  // offsets given in world axes
  }
  std::mt19937_64 rng(o.seed * 104729 + 3);
  std::vector<Station> stations;
  for (int st = 0; st < s.stations; ++st) {
    Station station;
    station.center = Eigen::Vector3d(st * s.spacing_m, 0.3 * std::sin(st * 0.2), 2.5);
    station.world_from_rig = SmallRotation(rng, 0.5) * front;
    stations.push_back(station);
  }
  const double length = (s.stations - 1) * s.spacing_m;
  std::uniform_real_distribution<double> ux(-15.0, length + 15.0), uz(0.0, 12.0), u01(0.0, 1.0);
  std::vector<Eigen::Vector3d> points;
  const double w = s.street_half_width_m;
  for (int p = 0; p < o.points; ++p) {
    const double r = u01(rng);
    if (r < 0.7) {  // façades on both sides
      points.emplace_back(ux(rng), (u01(rng) < 0.5 ? -w : w) + 0.5 * u01(rng), uz(rng));
    } else if (r < 0.85) {  // road surface
      points.emplace_back(ux(rng), (2 * u01(rng) - 1) * (w - 0.5), 0.02 * u01(rng));
    } else {  // buildings closing the street at both ends
      points.emplace_back(u01(rng) < 0.5 ? -25.0 : length + 25.0, (2 * u01(rng) - 1) * w, uz(rng));
    }
  }
  std::vector<Eigen::Vector3d> gcps;
  const int n_gcps = o.control_gcps + o.check_gcps;
  for (int g = 0; g < n_gcps; ++g) {
    const bool control = g < o.control_gcps;
    const int k = control ? g : g - o.control_gcps;
    const int n = control ? o.control_gcps : o.check_gcps;
    const double x = control ? length * k / std::max(1, n - 1) : length * (k + 0.5) / n;
    // Alternately a façade mark and a road mark.
    gcps.emplace_back(x, g % 2 ? w : 1.5, g % 2 ? 2.0 : 0.0);
  }
  return Build(o, sensors, rig_from_cam, center_in_rig, stations, points, gcps, 60.0, "street");
}

Reconstruction StartReconstruction(const Scene& scene, double max_reprojection_error_px) {
  Reconstruction rec = *ReconstructionFromBlock(scene.block, ChooseLocalOrigin(scene.block));
  RecordingProgress progress;
  TriangulationOptions options;
  options.max_reprojection_error_px = max_reprojection_error_px;
  options.min_angle_deg = 1.0;
  (void)*TriangulateTracks(options, scene.tracks, rec, progress);
  return rec;
}

PoseErrors ComparePoses(const Reconstruction& rec, const api::Block& truth,
                        std::optional<api::Platform> platform) {
  PoseErrors e;
  double sum_c = 0, sum_r = 0, sum_v = 0;
  for (const ReconImage& image : rec.images) {
    if (!image.registered || (platform && image.platform != *platform)) continue;
    const api::Image& t = truth.images[image.block_image];
    const Eigen::Vector3d d = image.pose.center + rec.origin - t.center;
    const double dc = d.norm();
    e.mean_center_error_m += d;
    sum_v += d.z() * d.z();
    const double dr = RotationAngleDeg(image.pose.world_from_cam, t.world_from_cam);
    ++e.images;
    sum_c += dc * dc, sum_r += dr * dr;
    e.center_max_m = std::max(e.center_max_m, dc);
    e.rotation_max_deg = std::max(e.rotation_max_deg, dr);
  }
  if (e.images > 0) {
    e.center_rmse_m = std::sqrt(sum_c / e.images);
    e.center_rmse_vertical_m = std::sqrt(sum_v / e.images);
    e.mean_center_error_m /= e.images;
    e.rotation_rmse_deg = std::sqrt(sum_r / e.images);
  }
  return e;
}

}  // namespace citymesh::sfm::testing
