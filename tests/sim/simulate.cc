#include "tests/sim/simulate.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "tests/sim/io.h"
#include "tests/sim/moving.h"
#include "tests/sim/random.h"
#include "tests/sim/render.h"
#include "tests/sim/render_mesh.h"

namespace citymesh::sim {

namespace fs = std::filesystem;
using Json = nlohmann::ordered_json;

void SimulateOptions::Check() const {
  if (!paths_file.empty() && scene_file.empty())
    throw std::invalid_argument("--paths needs --scene");
  if (preset != "tiny" && preset != "small" && preset != "city")
    throw std::invalid_argument("--preset must be tiny, small or city, not '" + preset + "'");
  if (out_dir.empty() && !dry_run) throw std::invalid_argument("--out is required");
  if (samples_per_pixel < 1 || samples_per_pixel > 64)
    throw std::invalid_argument("--spp must be in 1..64");
  if (jpeg_quality < 50 || jpeg_quality > 100)
    throw std::invalid_argument("--jpeg-quality must be in 50..100");
  if (io_error_scale < 0) throw std::invalid_argument("--io-error must be >= 0");
  if (!(aerial_resolution_scale >= 0.25 && aerial_resolution_scale <= 4))
    throw std::invalid_argument("--aerial-resolution must be in 0.25..4");
  if (!(gcp_pixel_sigma > 0)) throw std::invalid_argument("gcp_pixel_sigma must be > 0");
  if (!(gcp_survey_sigma_m > 0)) throw std::invalid_argument("gcp_survey_sigma_m must be > 0");
  gnss.Check();
}

SceneConfig PresetSceneConfig(const std::string& name) {
  SceneConfig c;
  if (name == "tiny") {
    c.blocks_x = c.blocks_y = 3;
    c.special_x = c.special_y = 1;
    c.cars_per_lane = 2;
    c.pedestrians_per_sidewalk = 3;
  } else if (name == "small") {
    c.blocks_x = c.blocks_y = 4;
    c.special_x = c.special_y = 1;
    c.cars_per_lane = 3;
    c.pedestrians_per_sidewalk = 4;
  } else if (name == "city") {
    c.blocks_x = c.blocks_y = 12;  // 960 m x 960 m
    c.special_x = c.special_y = 5;
    c.cars_per_lane = 6;
    c.pedestrians_per_sidewalk = 6;
    // The city is flown at 200 m with f = 700 px (GSD 0.29 m): a 0.8 m target would be under
    // 3 px, too small to measure, and no street platform drives most lots. 2.4 m targets are
    // 8 px in the nadir and >= 5 px in the obliques (MakePreset, CityLotTargetsAreMeasurable).
    c.lot_target_m = 2.4;
  } else {
    throw std::invalid_argument("unknown preset '" + name + "'");
  }
  return c;
}

namespace {

// The road along the south side of the special block, as a path running east.
const Path& SpecialRoad(const Scene& s, const SceneConfig& c) {
  return s.road_centres.at(static_cast<size_t>(c.blocks_x + 1 + c.special_y));
}
// Arc length along a west->east road path of the local x coordinate.
double SAtX(const Path& p, double x) { return x - p.points.front().x(); }

}  // namespace

Preset MakePreset(const std::string& name, const Scene& scene) {
  Preset p;
  p.name = name;
  p.scene = PresetSceneConfig(name);
  const double P = p.scene.pitch_m;
  const double bx = p.scene.special_x * P, by = p.scene.special_y * P;
  const Path& road = SpecialRoad(scene, p.scene);
  p.aerial.start_utc = "2016-11-07T02:31:05Z";    // 10:31 HKT, the UAV campaign
  p.mms.start_utc = "2019-05-21T06:12:40Z";       // 14:12 HKT
  p.backpack.start_utc = "2019-05-22T01:45:10Z";  // 09:45 HKT
  p.mms.speed_mps = 8.0;
  p.backpack.speed_mps = 1.1;
  if (name == "tiny") {
    p.aerial.width = 640, p.aerial.height = 480, p.aerial.fx = 800, p.aerial.height_m = 120;
    p.aerial.strips = 2, p.aerial.stations_per_strip = 2;
    p.aerial.center = Vec2(bx + P / 2, by + P / 2);
    p.mms.width = 512, p.mms.height = 384, p.mms.fx = 330, p.mms.spacing_m = 3.0;
    p.mms.runs = {{road, SAtX(road, bx + 22), SAtX(road, bx + 40)}};
    p.backpack.width = 512, p.backpack.height = 384, p.backpack.fx = 290;
    // 1.5 m steps along the first leg of the alley, to the corner (from there the right camera
    // looks down the second leg into the covered end). With 3 m steps over 24 m the side cameras,
    // 1.5 m from the walls, shared nothing from one station to the next and the backpack chain
    // broke in the alley (SfM centre RMSE 1.8 m on seed 7; 0.15 m with these steps).
    p.backpack.spacing_m = 1.5;
    p.backpack.runs = {{scene.alley_path, 0.0, 16.5}};
    p.lidar.profile_spacing_m = 0.25;
  } else if (name == "small") {
    p.aerial.width = 800, p.aerial.height = 600, p.aerial.fx = 1000, p.aerial.height_m = 120;
    p.aerial.strips = 3, p.aerial.stations_per_strip = 5;
    p.aerial.center = Vec2(bx + P / 2, by + P / 2);
    p.mms.width = 640, p.mms.height = 480, p.mms.fx = 420, p.mms.spacing_m = 3.0;
    p.mms.runs = {{road, SAtX(road, bx - 20), SAtX(road, bx + P + 20)}};
    p.backpack.width = 640, p.backpack.height = 480, p.backpack.fx = 360;
    p.backpack.spacing_m = 1.0;
    p.backpack.runs = {{scene.alley_path, 0.0, scene.alley_path.Length() - 0.5}};
    p.lidar.profile_spacing_m = 0.2;
  } else {  // city: >= 2,000 images over ~1 km²
    p.aerial.width = 800, p.aerial.height = 600, p.aerial.fx = 700, p.aerial.height_m = 200;
    const double gsd = p.aerial.height_m / p.aerial.fx;
    const double base = p.aerial.height * gsd * (1 - p.aerial.forward_overlap);
    const double gap = p.aerial.width * gsd * (1 - p.aerial.side_overlap);
    const double w = p.scene.blocks_x * P;
    p.aerial.stations_per_strip = static_cast<int>(std::ceil(w / base)) + 1;
    p.aerial.strips = static_cast<int>(std::ceil(w / gap)) + 1;
    p.aerial.center = Vec2(w / 2, w / 2);
    p.mms.width = 640, p.mms.height = 480, p.mms.fx = 420, p.mms.spacing_m = 3.0;
    p.mms.runs = {{road, SAtX(road, 0), SAtX(road, w)}};
    p.backpack.width = 640, p.backpack.height = 480, p.backpack.fx = 360;
    p.backpack.spacing_m = 1.0;
    p.backpack.runs = {{scene.alley_path, 0.0, scene.alley_path.Length() - 0.5}};
    // Around the special block on its sidewalk ring, too.
    const size_t ring =
        static_cast<size_t>(p.scene.special_y * p.scene.blocks_x + p.scene.special_x);
    p.backpack.runs.push_back(
        {scene.sidewalk_paths.at(ring), 0.0, scene.sidewalk_paths.at(ring).Length() - 1.0});
    p.lidar.profile_spacing_m = 0.5;
  }
  return p;
}

namespace {

Json Vec3Json(const Vec3& v, int decimals) {
  return Json::array({Round(v.x(), decimals), Round(v.y(), decimals), Round(v.z(), decimals)});
}

Json RotationRows(const Mat3& r) {
  Json rows = Json::array();
  for (int i = 0; i < 3; ++i)
    rows.push_back(Json::array({Round(r(i, 0), 9), Round(r(i, 1), 9), Round(r(i, 2), 9)}));
  return rows;
}

Json SensorJson(const Sensor& s, const Intrinsics& k) {
  Json j;
  j["id"] = s.id;
  j["platform"] = PlatformName(s.platform);
  j["rig"] = s.rig;
  j["width"] = k.width;
  j["height"] = k.height;
  j["fx"] = Round(k.fx, 4);
  j["fy"] = Round(k.fy, 4);
  j["cx"] = Round(k.cx, 4);
  j["cy"] = Round(k.cy, 4);
  j["k1"] = Round(k.k1, 7);
  j["k2"] = Round(k.k2, 7);
  j["k3"] = Round(k.k3, 7);
  j["p1"] = Round(k.p1, 7);
  j["p2"] = Round(k.p2, 7);
  j["mask"] = "masks/" + s.id + ".png";
  return j;
}

// The intrinsics in the files are what the renderer used: round them once, up front.
Intrinsics Rounded(const Intrinsics& k) {
  Intrinsics r = k;
  r.fx = Round(k.fx, 4), r.fy = Round(k.fy, 4), r.cx = Round(k.cx, 4), r.cy = Round(k.cy, 4);
  r.k1 = Round(k.k1, 7), r.k2 = Round(k.k2, 7), r.k3 = Round(k.k3, 7);
  r.p1 = Round(k.p1, 7), r.p2 = Round(k.p2, 7);
  return r;
}

std::string Stem(const std::string& file) {  // images/mms/0001_front.jpg -> mms/0001_front
  std::string s = file.substr(std::string("images/").size());
  return s.substr(0, s.size() - 4);
}

std::string BlockReadme(const Preset& p, uint64_t seed, const SimulateSummary& sum) {
  char head[512];
  std::snprintf(head, sizeof(head),
                "# Synthetic survey block `kowloon-bay-%s` (seed %llu)\n\n"
                "Written by `citymesh-simulate --preset %s --seed %llu`: %d images (%d aerial, "
                "%d MMS, %d backpack), %d GCPs with %d image observations, %zu reference LiDAR "
                "points.\n\n",
                p.name.c_str(), static_cast<unsigned long long>(seed), p.name.c_str(),
                static_cast<unsigned long long>(seed), sum.images, sum.aerial, sum.mms,
                sum.backpack, sum.gcps, sum.gcp_observations, sum.lidar_points);
  return std::string(head) + R"(## Layout
| path | content |
|---|---|
| `block.json` | the survey block (citymesh-block/1, EPSG:2326): sensors, images with initial EO from simulated GNSS/IMU and its sigma, GCPs with image observations, reference cloud, regions |
| `images/<platform>/NNNN_<camera>.jpg` | images; NNNN is the rig station, all cameras of a station fire together |
| `masks/<sensor>.png` | platform mask per sensor, 8-bit grey, same size as the images: **255 = valid pixel, 0 = the platform itself (MMS car body, backpack operator)**; aerial masks are all 255 |
| `reference/lidar.ply` | reference LiDAR (MMS + backpack scanners), binary PLY, double x y z in EPSG:2326, 5 mm range noise |
| `truth/` | ground truth, never to be read by the pipeline (below) |
| `contact_sheet.png` | one thumbnail per platform and camera (with `--contact-sheet`) |

## Conventions
- Coordinates: EPSG:2326 (Hong Kong 1980 Grid), heights in metres above datum; the scene is built
  in a local frame whose origin is in `block.json` under `x-simulator.local_origin`.
- Camera axes x right, y down, z forward; `world_from_cam` holds the rows of R_world_from_camera;
  a point X projects as x = K * distort(world_from_cam^T (X - center)); Brown-Conrady k1 k2 k3 p1 p2
  in OpenCV's order; pixel (0,0) is the top-left corner of the top-left pixel.
- Initial EO: aerial RTK white noise; MMS street-canyon multipath bias (Gauss-Markov over distance,
  sigma growing with the blocked sky fraction) plus heading bias; backpack larger sigma plus a random
  walk drift. The declared `center_sigma_m` / `rotation_sigma_deg` are the model's 1-sigma.
- Interior orientation in `block.json` is a calibration: it differs from the true values in
  `truth/cameras.json` by a realistic calibration error (fx ~0.02 %, cx/cy ~0.3 px, k1 ~1 %).
- GCPs: 2x2 black/white checker targets (0.6-0.8 m on the ground, 2.4 m on the lots of `city`, 1.2 m on roofs) rendered into the
  images; `xyz` is the surveyed target centre (sigma 1 cm), observations have 0.3 px noise.
- Times are UTC. Each platform has its own campaign date (UAV November 2016; MMS and backpack
  May 2019), so sun direction, exposure and white balance differ between platforms.
- Moving cars and pedestrians are positioned by capture time; they are not masked in `masks/`
  (the true moving-object masks are in `truth/moving/`).

## Truth
| path | content |
|---|---|
| `truth/cameras.json` | same structure as `sensors` and `images` of `block.json`, with the true values |
| `truth/gcps.json` | true GCP target centres |
| `truth/mesh.ply` | true static surface, double x y z (EPSG:2326), per-face `material` and `region` ids (names in header comments) |
| `truth/regions.json` | named report regions (boxes) |
| `truth/planes.json` | true façade planes: outward normal n and d with n.X = d (EPSG:2326), corners |
| `truth/moving/<platform>/NNNN_<camera>.png` | true moving-object mask per image (255 = moving object) |
| `truth/gsd.json` | nominal ground sampling distance per platform |

## What the images show
- aerial: nadir and four 45 deg obliques from a UAV at )" +
         std::to_string(static_cast<int>(p.aerial.height_m)) +
         R"( m: roofs with parapets and roof targets, streets with
  markings, the 80 m tower with its glass base, façades in the obliques; the covered end of the alley
  is hidden under its bridge.
- mms: six cameras on a car roof at 2.5 m driving the road south of the main block: shop fronts,
  posters, signs, lamp posts, trees, passing cars and pedestrians; the front and rear cameras see the
  car body at the bottom (masked).
- backpack: five cameras on a 2 m mast walking from the sidewalk into the 3 m dog-leg alley: brick
  and tile walls at close range, posters, the bridge over the dead end and the space under it; the
  front camera sees the operator's head at the bottom (masked).
)";
}

// Where a GCP target's centre is measurable in an image: inside it, facing the camera at a
// reasonable angle, at least 5 pixels across and not hidden by the scene (or by `dyn`, the moving
// objects and rig of that image, when given). nullopt when it is not.
std::optional<Vec2> GcpTargetInView(const Gcp& gcp, const Camera& camera, const Tracer& tracer,
                                    const Tracer::Dynamic* dyn) {
  const Vec3 c = gcp.center + gcp.normal * 0.004;
  const auto uv = camera.Project(c);
  if (!uv || !camera.InImage(*uv, 2.0)) return std::nullopt;
  const Vec3 to = c - camera.pose.center;
  const double dist = to.norm();
  if (-gcp.normal.dot(to / dist) < 0.25) return std::nullopt;
  if (gcp.size_m * camera.k.MeanFocal() / camera.Depth(c) < 5.0) return std::nullopt;
  const Hit h =
      tracer.Intersect(camera.pose.center, to / dist, 0.f, static_cast<float>(dist - 0.02), dyn);
  if (h.valid) return std::nullopt;
  return uv;
}

}  // namespace

SimulateSummary Simulate(const SimulateOptions& opt) {
  opt.Check();
  const auto t0 = std::chrono::steady_clock::now();
  const fs::path out(opt.out_dir);
  if (!opt.dry_run) fs::create_directories(out);
  auto elapsed_s = [&] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  };
  auto log = [&](const std::string& msg) {
    if (!opt.quiet) std::fprintf(stderr, "citymesh-simulate: %s\n", msg.c_str());
  };

  SimulateSummary sum;
  const bool external = !opt.scene_file.empty();
  Scene scene = external ? SceneFromMesh(opt.scene_file)
                         : BuildScene(PresetSceneConfig(opt.preset), opt.seed);
  // An external scene's plan adds its GCP targets to the geometry, so it comes before the BVH.
  Preset preset = external ? MakeExternalPreset(opt.preset, &scene, opt.paths_file)
                           : MakePreset(opt.preset, scene);
  if (opt.aerial_resolution_scale != 1.0) {
    const double f = opt.aerial_resolution_scale;
    preset.aerial.width = static_cast<int>(std::lround(preset.aerial.width * f));
    preset.aerial.height = static_cast<int>(std::lround(preset.aerial.height * f));
    preset.aerial.fx *= f;
  }
  const Tracer tracer(scene);
  Survey survey = PlanSurvey(scene, preset.aerial, preset.mms, preset.backpack, opt.seed);
  for (Sensor& s : survey.sensors) s.k = Rounded(s.k);
  for (Shot& shot : survey.shots) shot.camera.k = survey.sensors[shot.sensor].k;
  log("scene: " + std::to_string(scene.faces.size()) + " triangles, " +
      std::to_string(survey.shots.size()) + " images planned (" +
      std::to_string(static_cast<int>(elapsed_s())) + " s)");
  if (opt.dry_run) {
    for (const Shot& shot : survey.shots) {
      ++sum.images;
      const Platform p = survey.sensors[shot.sensor].platform;
      ++(p == Platform::kAerial ? sum.aerial : p == Platform::kMms ? sum.mms : sum.backpack);
    }
    // Which GCP targets the plan images, from the geometry alone: the rig body, masks and
    // moving objects need the renders, so a full run can observe slightly fewer.
    sum.gcps = static_cast<int>(scene.gcps.size());
    std::vector<int> views(scene.gcps.size(), 0);
    for (const Shot& shot : survey.shots)
      for (size_t g = 0; g < scene.gcps.size(); ++g)
        if (GcpTargetInView(scene.gcps[g], shot.camera, tracer, nullptr)) ++views[g];
    for (int n : views) {
      sum.gcp_observations += n;
      sum.gcps_observed += n >= 2 ? 1 : 0;
    }
    sum.seconds = elapsed_s();
    return sum;
  }
  const std::vector<InitialEo> eo = PerturbStations(survey, tracer, opt.gnss, opt.seed);

  // Platform masks: the rig body rendered alone, any-sample coverage, dilated 3 px so that
  // anti-aliased and shadowed rim pixels are masked too.
  std::vector<cv::Mat> masks(survey.sensors.size());
  for (size_t si = 0; si < survey.sensors.size(); ++si) {
    const Sensor& sensor = survey.sensors[si];
    masks[si] = cv::Mat(sensor.k.height, sensor.k.width, CV_8U, cv::Scalar(255));
    for (const Shot& shot : survey.shots) {
      if (shot.sensor != static_cast<int>(si)) continue;
      DynamicSet rig;
      AddRigBody(survey.stations[shot.station], &rig);
      if (rig.mesh.faces.empty()) break;
      const Tracer::Dynamic dyn(tracer, rig);
      cv::Mat cover = RenderCoverage(tracer, dyn, shot.camera, DynamicKind::kRig, 3);
      cv::dilate(cover, cover, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(7, 7)));
      masks[si].setTo(0, cover);
      break;
    }
    std::vector<uchar> png;
    cv::imencode(".png", masks[si], png);
    WriteFile(out / "masks" / (sensor.id + ".png"), png.data(), png.size());
  }

  // Contact sheet: the middle image of every sensor.
  std::map<int, int> sheet_shot;  // sensor -> shot index
  {
    std::map<int, std::vector<int>> by_sensor;
    for (size_t i = 0; i < survey.shots.size(); ++i)
      by_sensor[survey.shots[i].sensor].push_back(static_cast<int>(i));
    for (auto& [s, v] : by_sensor) sheet_shot[s] = v[v.size() / 2];
  }
  std::map<int, cv::Mat> thumbs;

  std::vector<std::string> sha(survey.shots.size());
  struct Obs {
    int shot;
    double u, v;
  };
  std::vector<std::vector<Obs>> gcp_obs(scene.gcps.size());
  const std::vector<int> jpeg_params = {cv::IMWRITE_JPEG_QUALITY, opt.jpeg_quality,
                                        cv::IMWRITE_JPEG_OPTIMIZE, 0};
  std::vector<Look> looks(survey.stations.size());
  for (size_t i = 0; i < survey.stations.size(); ++i) {
    looks[i] = CampaignLook(survey.stations[i].platform, survey.stations[i].time_s);
    looks[i].samples_per_pixel = opt.samples_per_pixel;
  }
  // Images render in parallel (each one's rows in parallel too): encoding, hashing and writing
  // an image then overlap with the tracing of others instead of idling the second core. Every
  // random number depends on (seed, image, pixel / GCP), never on the thread, and the results
  // are merged in image order below, so the output does not depend on the schedule.
  struct ImageResult {
    std::vector<Obs> gcp_obs;  // Obs::shot unused here: per GCP index
    std::vector<int> gcp_index;
    cv::Mat thumb;
  };
  std::vector<ImageResult> results(survey.shots.size());
  std::atomic<int> done{0};
  std::mutex log_mutex;
  tbb::parallel_for(
      tbb::blocked_range<size_t>(0, survey.shots.size(), 1),
      [&](const tbb::blocked_range<size_t>& range) {
        for (size_t i = range.begin(); i < range.end(); ++i) {
          const Shot& shot = survey.shots[i];
          const Station& st = survey.stations[shot.station];
          const Sensor& sensor = survey.sensors[shot.sensor];
          ImageResult& res = results[i];
          DynamicSet set;
          const double range_m = sensor.platform == Platform::kAerial ? 1e9 : 120.0;
          AddMovingObjects(scene, st.time_s, shot.camera.pose.center, 2.0, range_m, opt.seed, &set);
          AddRigBody(st, &set);
          const Tracer::Dynamic dyn(tracer, set);
          const RenderOutput r = RenderImage(tracer, dyn, shot.camera, looks[shot.station],
                                             sensor.vignetting, opt.seed, i);
          std::vector<uchar> jpg;
          cv::imencode(".jpg", r.image, jpg, jpeg_params);
          WriteFile(out / shot.file, jpg.data(), jpg.size());
          sha[i] = Sha256Hex(jpg.data(), jpg.size());
          std::vector<uchar> png;
          cv::imencode(".png", r.moving, png);
          WriteFile(out / "truth" / "moving" / (Stem(shot.file) + ".png"), png.data(), png.size());
          if (opt.contact_sheet && sheet_shot.count(shot.sensor) &&
              sheet_shot.at(shot.sensor) == static_cast<int>(i)) {
            cv::resize(r.image, res.thumb, cv::Size(240, 240 * r.image.rows / r.image.cols), 0, 0,
                       cv::INTER_AREA);
          }
          // GCP observations: the target centre is measurable when it is in the image,
          // unmasked, unoccluded, seen at a reasonable angle and at least a few pixels large.
          for (size_t g = 0; g < scene.gcps.size(); ++g) {
            const auto uv = GcpTargetInView(scene.gcps[g], shot.camera, tracer, &dyn);
            if (!uv) continue;
            const int px = static_cast<int>(uv->x()), py = static_cast<int>(uv->y());
            if (masks[shot.sensor].at<uint8_t>(py, px) == 0 || r.moving.at<uint8_t>(py, px))
              continue;
            Rng rng(opt.seed, Stream::kGcp, g, i);
            res.gcp_index.push_back(static_cast<int>(g));
            res.gcp_obs.push_back({static_cast<int>(i), uv->x() + rng.Normal(opt.gcp_pixel_sigma),
                                   uv->y() + rng.Normal(opt.gcp_pixel_sigma)});
          }
          const int n = ++done;
          if (n % 20 == 0 || n == static_cast<int>(survey.shots.size())) {
            const std::lock_guard<std::mutex> lock(log_mutex);
            log("rendered " + std::to_string(n) + "/" + std::to_string(survey.shots.size()) + " (" +
                std::to_string(static_cast<int>(elapsed_s())) + " s)");
          }
        }
      },
      tbb::simple_partitioner());
  for (size_t i = 0; i < survey.shots.size(); ++i) {
    const ImageResult& res = results[i];
    for (size_t k = 0; k < res.gcp_obs.size(); ++k) {
      gcp_obs[res.gcp_index[k]].push_back(res.gcp_obs[k]);
      ++sum.gcp_observations;
    }
    if (!res.thumb.empty()) thumbs[survey.shots[i].sensor] = res.thumb;
    const Platform p = survey.sensors[survey.shots[i].sensor].platform;
    ++sum.images;
    ++(p == Platform::kAerial ? sum.aerial : p == Platform::kMms ? sum.mms : sum.backpack);
  }
  for (const auto& obs : gcp_obs) sum.gcps_observed += obs.size() >= 2 ? 1 : 0;

  const std::vector<LidarPoint> lidar = ScanReference(survey, tracer, preset.lidar, opt.seed);
  log("reference LiDAR: " + std::to_string(lidar.size()) + " points (" +
      std::to_string(static_cast<int>(elapsed_s())) + " s)");
  WriteLidarPly(out / "reference" / "lidar.ply", lidar, scene.origin);
  sum.lidar_points = lidar.size();
  sum.gcps = static_cast<int>(scene.gcps.size());

  // block.json and truth/cameras.json share the structure of sensors and images.
  Json block;
  block["format"] = "citymesh-block/1";
  block["name"] = external ? fs::path(opt.scene_file).stem().string() + "-" + opt.preset
                           : "kowloon-bay-" + opt.preset;
  block["crs"] = scene.crs;
  Json sensors = Json::array(), true_sensors = Json::array();
  for (size_t si = 0; si < survey.sensors.size(); ++si) {
    const Sensor& s = survey.sensors[si];
    Rng rng(opt.seed, Stream::kIntrinsics, 1000 + si);
    Intrinsics cal = s.k;  // the calibration report's values
    const double e = opt.io_error_scale;
    cal.fx *= 1.0 + e * rng.Normal(2e-4);
    cal.fy *= 1.0 + e * rng.Normal(2e-4);
    cal.cx += e * rng.Normal(0.3);
    cal.cy += e * rng.Normal(0.3);
    cal.k1 *= 1.0 + e * rng.Normal(0.01);
    cal.k2 *= 1.0 + e * rng.Normal(0.02);
    sensors.push_back(SensorJson(s, cal));
    true_sensors.push_back(SensorJson(s, s.k));
  }
  block["sensors"] = sensors;
  Json images = Json::array(), true_images = Json::array();
  for (size_t i = 0; i < survey.shots.size(); ++i) {
    const Shot& shot = survey.shots[i];
    const Station& st = survey.stations[shot.station];
    const Sensor& sensor = survey.sensors[shot.sensor];
    const InitialEo& e = eo[shot.station];
    const Pose noisy = CameraPose(sensor, e.position, e.world_from_body);
    auto image_json = [&](const Pose& pose) {
      Json j;
      j["file"] = shot.file;
      j["sensor"] = sensor.id;
      j["time"] = FormatUtc(st.time_s);
      j["center"] = Vec3Json(pose.center + scene.origin, 4);
      j["center_sigma_m"] = Vec3Json(e.sigma_m, 4);
      j["world_from_cam"] = RotationRows(pose.world_from_cam);
      j["rotation_sigma_deg"] = Round(e.sigma_deg, 5);
      j["mask"] = nullptr;
      j["sha256"] = sha[i];
      return j;
    };
    images.push_back(image_json(noisy));
    true_images.push_back(image_json(shot.camera.pose));
  }
  block["images"] = images;
  Json gcps = Json::array(), true_gcps = Json::array();
  for (size_t g = 0; g < scene.gcps.size(); ++g) {
    const Gcp& gcp = scene.gcps[g];
    Rng rng(opt.seed, Stream::kGcp, g, 0xFFFFFFFF);
    const double s = opt.gcp_survey_sigma_m;
    const Vec3 surveyed = gcp.center + Vec3(rng.Normal(s), rng.Normal(s), rng.Normal(s));
    Json j;
    j["id"] = gcp.id;
    j["role"] = gcp.role;
    j["xyz"] = Vec3Json(surveyed + scene.origin, 4);
    j["sigma_m"] = Vec3Json(Vec3(s, s, s), 4);
    Json obs = Json::array();
    for (const Obs& o : gcp_obs[g])
      obs.push_back(
          {{"image", survey.shots[o.shot].file}, {"u", Round(o.u, 3)}, {"v", Round(o.v, 3)}});
    j["observations"] = obs;
    gcps.push_back(j);
    true_gcps.push_back({{"id", gcp.id},
                         {"role", gcp.role},
                         {"xyz", Vec3Json(gcp.center + scene.origin, 4)},
                         {"normal", Vec3Json(gcp.normal, 6)},
                         {"size_m", gcp.size_m}});
  }
  block["gcps"] = gcps;
  block["reference"] = {{"file", "reference/lidar.ply"}, {"kind", "lidar"}};
  Json regions = Json::array(), true_regions = Json::array();
  for (const Region& r : scene.regions) {
    regions.push_back({{"name", r.name},
                       {"min", Vec3Json(r.box.min + scene.origin, 3)},
                       {"max", Vec3Json(r.box.max + scene.origin, 3)}});
    true_regions.push_back({{"name", r.name},
                            {"description", r.description},
                            {"min", Vec3Json(r.box.min + scene.origin, 3)},
                            {"max", Vec3Json(r.box.max + scene.origin, 3)}});
  }
  block["regions"] = regions;
  block["x-simulator"] = {{"tool", "citymesh-simulate"},
                          {"preset", opt.preset},
                          {"seed", opt.seed},
                          {"scene", external ? opt.scene_file : "procedural"},
                          {"local_origin", Vec3Json(scene.origin, 4)},
                          {"truth", "truth/"}};
  WriteText(out / "block.json", block.dump(1) + "\n");

  Json cams;
  cams["format"] = "citymesh-truth-cameras/1";
  cams["crs"] = scene.crs;
  cams["sensors"] = true_sensors;
  cams["images"] = true_images;
  WriteText(out / "truth" / "cameras.json", cams.dump(1) + "\n");
  WriteText(out / "truth" / "gcps.json",
            Json({{"crs", scene.crs}, {"gcps", true_gcps}}).dump(1) + "\n");
  WriteText(out / "truth" / "regions.json",
            Json({{"crs", scene.crs}, {"regions", true_regions}}).dump(1) + "\n");
  Json planes = Json::array();
  for (const FacadePlane& f : scene.facades) {
    Json corners = Json::array();
    for (const Vec3& c : f.corners) corners.push_back(Vec3Json(c + scene.origin, 4));
    planes.push_back({{"building", f.building},
                      {"normal", Vec3Json(f.normal, 9)},
                      {"d", Round(f.normal.dot(f.corners[0] + scene.origin), 4)},
                      {"material", MaterialName(f.material)},
                      {"corners", corners}});
  }
  WriteText(out / "truth" / "planes.json",
            Json({{"crs", scene.crs}, {"planes", planes}}).dump(1) + "\n");
  {
    const AerialPlan& a = preset.aerial;
    Json gsd;
    gsd["aerial"] = {
        {"nadir_gsd_m", Round(a.height_m / a.fx, 5)},
        {"oblique_gsd_m_at_center", Round(a.height_m / std::cos(kPi / 4) / (a.fx * 1.25), 5)},
        {"flying_height_m", a.height_m},
        {"image_size", {a.width, a.height}}};
    gsd["mms"] = {{"gsd_m_at_10m", Round(10.0 / preset.mms.fx, 5)},
                  {"rig_height_m", 2.5},
                  {"spacing_m", preset.mms.spacing_m},
                  {"image_size", {preset.mms.width, preset.mms.height}}};
    gsd["backpack"] = {{"gsd_m_at_10m", Round(10.0 / preset.backpack.fx, 5)},
                       {"rig_height_m", 2.05},
                       {"spacing_m", preset.backpack.spacing_m},
                       {"image_size", {preset.backpack.width, preset.backpack.height}}};
    gsd["note"] =
        "reduced image sizes scale the full-size nominal GSD (aerial 6 cm, terrestrial 1 cm at "
        "10 m) by the image width ratio";
    WriteText(out / "truth" / "gsd.json", gsd.dump(1) + "\n");
  }
  WriteMeshPly(out / "truth" / "mesh.ply", scene);

  if (opt.contact_sheet) {
    // Rows: aerial, mms, backpack; one labelled thumbnail per camera.
    const int tw = 240, label_h = 22;
    int max_cols = 0, th = 0;
    std::map<Platform, std::vector<int>> rows;
    for (const auto& [s, img] : thumbs) {
      rows[survey.sensors[s].platform].push_back(s);
      th = std::max(th, img.rows);
    }
    for (const auto& [p, v] : rows) max_cols = std::max<int>(max_cols, static_cast<int>(v.size()));
    cv::Mat sheet(static_cast<int>(rows.size()) * (th + label_h), max_cols * tw, CV_8UC3,
                  cv::Scalar(32, 32, 32));
    int row = 0;
    for (const auto& [p, v] : rows) {
      for (size_t c = 0; c < v.size(); ++c) {
        const cv::Mat& t = thumbs[v[c]];
        const int x = static_cast<int>(c) * tw, y = row * (th + label_h);
        t.copyTo(sheet(cv::Rect(x, y + label_h, t.cols, t.rows)));
        cv::putText(sheet, survey.sensors[v[c]].id, cv::Point(x + 4, y + 16),
                    cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(240, 240, 240), 1, cv::LINE_AA);
      }
      ++row;
    }
    std::vector<uchar> png;
    cv::imencode(".png", sheet, png);
    WriteFile(out / "contact_sheet.png", png.data(), png.size());
  }
  sum.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  WriteText(out / "README.md", BlockReadme(preset, opt.seed, sum));
  return sum;
}

}  // namespace citymesh::sim
