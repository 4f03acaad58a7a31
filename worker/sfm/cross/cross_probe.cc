// sfm-cross-probe: runs the cross matcher on a simulated block and scores the links with the
// true cameras (development tool; not used by the pipeline).
//
//   sfm-cross-probe --block /work/blocks/tiny7 [--terrestrial block|truth|perturb] [--limit N]
//
// Aerial poses and all intrinsics are the truth; terrestrial poses are the block's initial GNSS
// EO (metres off), the truth, or the truth perturbed by --perturb-m / --perturb-deg. The sparse
// aerial cloud is sampled from truth/mesh.ply (--density per m², --noise-m σ); the DSM's highest
// point per cell keeps only what the air sees. Terrestrial features are SIFT, as the features
// stage makes them, so links can snap to them. A link is correct when the true terrestrial and
// aerial rays pass within --tolerance-gsd × the aerial GSD of each other.
#include <embree3/rtcore.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <sstream>

#include "api/block.h"
#include "worker/core/progress.h"
#include "worker/sfm/cross/cross.h"

namespace cm = citymesh;
namespace sfm = citymesh::sfm;

namespace {

std::string ReadText(const std::filesystem::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

// Binary little-endian PLY with double x y z and a uchar/uint face list (+ uchar extras).
bool ReadMesh(const std::filesystem::path& path, std::vector<Eigen::Vector3d>& vertices,
              std::vector<Eigen::Vector3i>& faces) {
  std::ifstream f(path, std::ios::binary);
  std::string line;
  size_t nv = 0, nf = 0;
  std::string element;
  std::vector<std::string> vertex_types, face_extra_types;
  bool binary = false;
  while (std::getline(f, line)) {
    std::istringstream ls(line);
    std::string word;
    ls >> word;
    if (word == "format") {
      std::string fmt;
      ls >> fmt;
      binary = fmt == "binary_little_endian";
    } else if (word == "element") {
      ls >> element;
      (element == "vertex" ? nv : nf) = 0;
      size_t count;
      ls >> count;
      (element == "vertex" ? nv : nf) = count;
    } else if (word == "property") {
      std::string type;
      ls >> type;
      if (element == "vertex") vertex_types.push_back(type);
      if (element == "face" && type != "list") face_extra_types.push_back(type);
    } else if (word == "end_header") {
      break;
    }
  }
  if (!binary || vertex_types.size() != 3 || vertex_types[0] != "double") return false;
  vertices.resize(nv);
  for (size_t i = 0; i < nv; ++i) f.read(reinterpret_cast<char*>(vertices[i].data()), 24);
  faces.reserve(nf);
  for (size_t i = 0; i < nf; ++i) {
    uint8_t count;
    f.read(reinterpret_cast<char*>(&count), 1);
    std::vector<uint32_t> idx(count);
    f.read(reinterpret_cast<char*>(idx.data()), 4 * count);
    for (const auto& t : face_extra_types) {
      char buf[8];
      f.read(buf, t == "uchar" ? 1 : 4);
    }
    for (int k = 1; k + 1 < count; ++k) {
      faces.emplace_back(static_cast<int>(idx[0]), static_cast<int>(idx[k]),
                         static_cast<int>(idx[k + 1]));
    }
  }
  return static_cast<bool>(f);
}

sfm::Pose PoseOf(const cm::api::Image& image, const Eigen::Vector3d& origin) {
  sfm::Pose p;
  p.world_from_cam = image.world_from_cam;
  p.center = image.center - origin;
  return p;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Cross matcher probe on a simulated block with truth"};
  std::string block_dir, terrestrial_mode = "block", debug_dir, json_out, points_file;
  int limit = 0, stride = 1;
  double margin_m = 40.0;
  double ground_noise_m = 0.1;
  double density = 1.0, noise_m = 0.05, perturb_m = 1.0, perturb_deg = 1.0, tolerance_gsd = 2.0;
  cm::sfm::cross::CrossMatchOptions options;
  app.add_option("--block", block_dir, "simulated block folder")->required();
  app.add_option("--terrestrial", terrestrial_mode, "block|truth|perturb");
  app.add_option("--limit", limit, "at most this many terrestrial images (0 = all)");
  app.add_option("--stride", stride, "every n-th terrestrial image");
  app.add_option("--density", density, "aerial points per m² of true surface");
  app.add_option("--ground-noise-m", ground_noise_m,
                 "σ of the terrestrial tie points that give the DSM its street level (< 0: none)");
  app.add_option("--points", points_file,
                 "aerial cloud from this file instead (x y z per line, block CRS − local origin)");
  app.add_option("--margin-m", margin_m, "aerial points this far around the camera centres");
  app.add_option("--noise-m", noise_m, "σ of the aerial points");
  app.add_option("--perturb-m", perturb_m, "terrestrial centre error for --terrestrial perturb");
  app.add_option("--perturb-deg", perturb_deg, "terrestrial rotation error for perturb");
  app.add_option("--tolerance-gsd", tolerance_gsd, "correct link: ray distance < this × GSD");
  app.add_option("--debug-dir", debug_dir, "write synthetic views here");
  app.add_option("--json", json_out, "write the summary JSON here");
  app.add_option("--max-aerial", options.max_aerial_per_image);
  app.add_option("--oversample", options.synthetic_px_per_aerial_px);
  app.add_option("--min-ncc", options.min_ncc);
  app.add_option("--ratio", options.ratio);
  app.add_option("--cell", options.dsm_cell_m);
  app.add_option("--percentile", options.dsm_percentile);
  app.add_option("--repair-dsm", options.repair_dsm);
  app.add_option("--spike", options.dsm_repair.spike_m);
  app.add_option("--ground-cell", options.dsm_repair.ground_cell_m);
  app.add_option("--guided-ncc", options.guided_min_ncc);
  app.add_option("--guided-search", options.guided_search_px);
  app.add_option("--guided-radius", options.guided_radius_px);
  app.add_option("--guided-unique", options.guided_uniqueness);
  app.add_option("--corners", options.guided_max_corners);
  app.add_option("--recall-mode", options.guided_recall_mode, "CrossMatchOptions::guided_recall_mode");
  app.add_option("--smooth", options.smoothness_px);
  app.add_option("--pose-threshold", options.pose_threshold_px);
  app.add_option("--keep-unrefined", options.keep_unrefined);
  app.add_option("--min-pair-links", options.min_pair_links);
  app.add_option("--f-threshold", options.fundamental_threshold_px);
  app.add_option("--e-threshold", options.essential_threshold_px);
  CLI11_PARSE(app, argc, argv);
  options.debug_dir = debug_dir;

  const std::filesystem::path dir(block_dir);
  auto block = cm::api::ParseBlockText(ReadText(dir / "block.json"));
  if (!block.ok()) {
    std::cerr << block.status() << "\n";
    return 1;
  }
  auto truth_json = nlohmann::json::parse(ReadText(dir / "truth/cameras.json"));
  auto truth = cm::api::ParseTruthCameras(truth_json);
  if (!truth.ok()) {
    std::cerr << truth.status() << "\n";
    return 1;
  }
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  if (block->extra.contains("x-simulator")) {
    const auto& o = block->extra["x-simulator"]["local_origin"];
    origin = {o[0].get<double>(), o[1].get<double>(), o[2].get<double>()};
  }
  const double aerial_gsd_m = 0.15;

  std::vector<Eigen::Vector3d> vertices;
  std::vector<Eigen::Vector3i> faces;
  if (!ReadMesh(dir / "truth/mesh.ply", vertices, faces)) {
    std::cerr << "cannot read truth/mesh.ply\n";
    return 1;
  }
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> uni(0, 1);
  std::normal_distribution<double> gauss(0, 1);
  // Only the surveyed area: the simulator's ground extends far beyond what the cameras see.
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e18), hi = -lo;
  for (const auto& image : truth->images) {
    lo = lo.cwiseMin((image.center - origin).head<2>());
    hi = hi.cwiseMax((image.center - origin).head<2>());
  }
  lo -= Eigen::Vector2d::Constant(margin_m);
  hi += Eigen::Vector2d::Constant(margin_m);
  auto inside = [&](const Eigen::Vector3d& p) {
    return p.x() >= lo.x() && p.y() >= lo.y() && p.x() <= hi.x() && p.y() <= hi.y();
  };
  std::vector<Eigen::Vector3d> points;
  for (const auto& f : faces) {
    const Eigen::Vector3d a = vertices[f[0]] - origin, b = vertices[f[1]] - origin,
                          c = vertices[f[2]] - origin;
    const double area = 0.5 * (b - a).cross(c - a).norm();
    const double expected = area * density;
    int count = static_cast<int>(expected);
    if (uni(rng) < expected - count) ++count;
    for (int i = 0; i < count; ++i) {
      double u = uni(rng), v = uni(rng);
      if (u + v > 1) u = 1 - u, v = 1 - v;
      const Eigen::Vector3d noise(gauss(rng), gauss(rng), gauss(rng));
      const Eigen::Vector3d x = a + u * (b - a) + v * (c - a) + noise_m * noise;
      if (inside(x)) points.push_back(x);
    }
  }

  // The true surface, for the aerial cloud's visibility and the terrestrial tie points.
  RTCDevice device = rtcNewDevice(nullptr);
  RTCScene scene = rtcNewScene(device);
  RTCGeometry g = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
  float* v = static_cast<float*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), vertices.size()));
  for (size_t i = 0; i < vertices.size(); ++i) {
    for (int k = 0; k < 3; ++k) v[3 * i + k] = static_cast<float>(vertices[i][k] - origin[k]);
  }
  unsigned* fi = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), faces.size()));
  for (size_t i = 0; i < faces.size(); ++i) {
    for (int k = 0; k < 3; ++k) fi[3 * i + k] = static_cast<unsigned>(faces[i][k]);
  }
  rtcCommitGeometry(g);
  rtcAttachGeometry(scene, g);
  rtcReleaseGeometry(g);
  rtcCommitScene(scene);
  if (!points_file.empty()) {
    points.clear();
    std::ifstream f(points_file);
    for (Eigen::Vector3d x; f >> x.x() >> x.y() >> x.z();) points.push_back(x);
    std::cerr << "aerial points: " << points.size() << " from " << points_file << "\n";
  } else {
    // Keep what at least two aerial cameras see (inside the image, unoccluded), as triangulated
    // aerial tie points would be.
    std::map<std::string, int> truth_sensor;
    for (size_t s = 0; s < truth->sensors.size(); ++s) truth_sensor[truth->sensors[s].id] = s;
    std::vector<Eigen::Vector3d> visible;
    for (const auto& x : points) {
      int seen = 0;
      for (const auto& image : truth->images) {
        const auto& sensor = truth->sensors[truth_sensor[image.sensor]];
        if (sensor.platform != cm::api::Platform::kAerial) continue;
        const auto k = sfm::Intrinsics::FromSensor(sensor);
        const auto px = sfm::ProjectWorldPoint(k, PoseOf(image, origin), x);
        if (!px || px->x() < 0 || px->y() < 0 || px->x() > k.width || px->y() > k.height) continue;
        const Eigen::Vector3d to_eye = image.center - origin - x;
        const Eigen::Vector3d dir = to_eye.normalized();
        RTCIntersectContext ctx;
        rtcInitIntersectContext(&ctx);
        RTCRay r;
        r.org_x = static_cast<float>(x.x());
        r.org_y = static_cast<float>(x.y());
        r.org_z = static_cast<float>(x.z());
        r.dir_x = static_cast<float>(dir.x());
        r.dir_y = static_cast<float>(dir.y());
        r.dir_z = static_cast<float>(dir.z());
        // Start past the point's own noise so it does not hide itself.
        r.tnear = static_cast<float>(std::max(0.05, 3 * noise_m));
        r.tfar = static_cast<float>(to_eye.norm());
        r.mask = 0xffffffff;
        r.flags = 0;
        r.time = 0;
        rtcOccluded1(scene, &ctx, &r);
        if (r.tfar >= 0 && ++seen >= 2) break;
      }
      if (seen >= 2) visible.push_back(x);
    }
    std::cerr << "aerial points: " << visible.size() << " of " << points.size() << " visible\n";
    points.swap(visible);
  }

  const size_t n = block->images.size();
  std::map<std::string, int> sensor_index;
  for (size_t s = 0; s < block->sensors.size(); ++s) sensor_index[block->sensors[s].id] = s;
  cm::sfm::cross::CrossMatchInputs in{.block = *block,
                                      .dataset_dir = dir,
                                      .intrinsics = {},
                                      .poses = {},
                                      .usable = {},
                                      .origin = origin,
                                      .aerial_points = points,
                                      .terrestrial_points = {},
                                      .tracked_keypoints = {},
                                      .candidates = {}};
  for (const auto& s : truth->sensors) in.intrinsics.push_back(sfm::Intrinsics::FromSensor(s));
  std::vector<sfm::Pose> truth_poses;
  std::mt19937 prng(7);
  int terrestrial_seen = 0;
  std::vector<sfm::ImageFeatures> features(n);
  auto sift = cv::SIFT::create(8000);
  double feature_seconds = 0;
  for (size_t i = 0; i < n; ++i) {
    const auto& image = block->images[i];
    const auto* t = cm::api::FindImage(*truth, image.file);
    truth_poses.push_back(PoseOf(*t, origin));
    const bool aerial =
        block->sensors[sensor_index[image.sensor]].platform == cm::api::Platform::kAerial;
    bool use = true;
    if (!aerial) {
      use = (terrestrial_seen % stride == 0) && (limit == 0 || terrestrial_seen / stride < limit);
      ++terrestrial_seen;
    }
    in.usable.push_back(use);
    sfm::Pose pose = PoseOf(aerial || terrestrial_mode != "block" ? *t : image, origin);
    if (!aerial && terrestrial_mode == "perturb") {
      Eigen::Vector3d d(gauss(prng), gauss(prng), gauss(prng));
      pose.center += perturb_m * d.normalized();
      Eigen::Vector3d axis(gauss(prng), gauss(prng), gauss(prng));
      pose.world_from_cam =
          Eigen::AngleAxisd(perturb_deg * M_PI / 180, axis.normalized()).toRotationMatrix() *
          pose.world_from_cam;
    }
    in.poses.push_back(pose);
    const auto& k = in.intrinsics[sensor_index[image.sensor]];
    features[i].width = k.width;
    features[i].height = k.height;
    if (!aerial && use) {
      const auto t0 = std::chrono::steady_clock::now();
      cv::Mat gray = cv::imread((dir / image.file).string(), cv::IMREAD_GRAYSCALE);
      std::vector<cv::KeyPoint> kps;
      cv::Mat desc;
      sift->detectAndCompute(gray, cv::noArray(), kps, desc);
      for (const auto& kp : kps) {
        const Eigen::Vector2d p = sfm::PixelFromOpenCv(kp.pt.x, kp.pt.y);
        features[i].keypoints.push_back(
            {static_cast<float>(p.x()), static_cast<float>(p.y()), kp.size, kp.angle});
      }
      features[i].descriptors.assign(kps.size() * 128, 0);
      // Terrestrial tie points as the terrestrial block would triangulate them: the true
      // surface point of every keypoint, with noise (in the true frame, as the poses here).
      if (ground_noise_m >= 0) {
        const sfm::Pose& tp = truth_poses.back();
        for (const auto& f : features[i].keypoints) {
          const Eigen::Vector2d px(f.x, f.y);
          const Eigen::Vector3d dir = sfm::WorldRayFromPixel(k, tp, px);
          RTCIntersectContext ctx;
          rtcInitIntersectContext(&ctx);
          RTCRayHit rh;
          rh.ray.org_x = static_cast<float>(tp.center.x());
          rh.ray.org_y = static_cast<float>(tp.center.y());
          rh.ray.org_z = static_cast<float>(tp.center.z());
          rh.ray.dir_x = static_cast<float>(dir.x());
          rh.ray.dir_y = static_cast<float>(dir.y());
          rh.ray.dir_z = static_cast<float>(dir.z());
          rh.ray.tnear = 0.01f;
          rh.ray.tfar = 500.0f;
          rh.ray.mask = 0xffffffff;
          rh.ray.flags = 0;
          rh.ray.time = 0;
          rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
          rtcIntersect1(scene, &ctx, &rh);
          if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) continue;
          const Eigen::Vector3d noise(gauss(prng), gauss(prng), gauss(prng));
          in.terrestrial_points.push_back(tp.center + rh.ray.tfar * dir + ground_noise_m * noise);
        }
      }
      feature_seconds +=
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    }
  }
  std::vector<size_t> original_sizes;
  for (const auto& f : features) original_sizes.push_back(f.size());

  cm::RecordingProgress progress;
  std::vector<sfm::PairMatches> out;
  auto summary = cm::sfm::cross::RunCrossMatch(options, in, features, out, progress);
  if (!summary.ok()) {
    std::cerr << summary.status() << "\n";
    return 1;
  }

  // Score with the true cameras.
  int correct = 0, total = 0, snapped = 0;
  std::vector<double> distances;
  std::map<int, int> correct_per_image;
  for (const auto& pair : out) {
    const int t = pair.image_a, a = pair.image_b;
    const auto& kt = in.intrinsics[sensor_index[block->images[t].sensor]];
    const auto& ka = in.intrinsics[sensor_index[block->images[a].sensor]];
    for (const auto& m : pair.matches) {
      const Eigen::Vector2d pt = features[t].xy(m.feature_a), pa = features[a].xy(m.feature_b);
      if (m.feature_a < original_sizes[t]) ++snapped;
      const double d =
          sfm::RayDistance(truth_poses[t].center, sfm::WorldRayFromPixel(kt, truth_poses[t], pt),
                      truth_poses[a].center, sfm::WorldRayFromPixel(ka, truth_poses[a], pa));
      distances.push_back(d);
      ++total;
      if (d < tolerance_gsd * aerial_gsd_m) {
        ++correct;
        ++correct_per_image[t];
      }
    }
  }
  std::sort(distances.begin(), distances.end());
  auto pct = [&](double q) {
    return distances.empty() ? 0.0
                             : distances[std::min(distances.size() - 1,
                                                  static_cast<size_t>(q * distances.size()))];
  };
  std::map<std::string, std::pair<int, int>> per_platform;  // images, with ≥ min_links
  std::map<std::string, std::vector<int>> links_by_platform;
  for (const auto& e : summary->images) {
    const auto platform = std::string(cm::api::PlatformName(
        block->sensors[sensor_index[block->images[e.image].sensor]].platform));
    per_platform[platform].first++;
    if (e.links >= options.min_links) per_platform[platform].second++;
    links_by_platform[platform].push_back(e.links);
  }
  nlohmann::json report = summary->ToJson();
  report.erase("images");
  report["terrestrial_mode"] = terrestrial_mode;
  report["aerial_points"] = points.size();
  report["links"] = total;
  report["correct_links"] = correct;
  report["correct_share"] = total ? static_cast<double>(correct) / total : 0.0;
  report["snapped_share"] = total ? static_cast<double>(snapped) / total : 0.0;
  report["ray_distance_m"] = {{"p50", pct(0.5)}, {"p90", pct(0.9)}, {"p99", pct(0.99)}};
  report["seconds_per_terrestrial_image"] =
      summary->terrestrial_images ? summary->seconds / summary->terrestrial_images : 0.0;
  report["terrestrial_sift_seconds"] = feature_seconds;
  for (auto& [platform, counts] : per_platform) {
    auto links = links_by_platform[platform];
    std::sort(links.begin(), links.end());
    report["platforms"][platform] = {
        {"images", counts.first},
        {"linked", counts.second},
        {"linked_share", static_cast<double>(counts.second) / counts.first},
        {"median_links", links[links.size() / 2]}};
  }
  int correct_linked = 0;
  for (const auto& e : summary->images) {
    if (correct_per_image[e.image] >= options.min_links) ++correct_linked;
  }
  report["images_with_min_links_correct"] = correct_linked;
  std::cout << report.dump(1) << "\n";
  rtcReleaseScene(scene);
  rtcReleaseDevice(device);
  if (!json_out.empty()) {
    nlohmann::json full = summary->ToJson();
    for (auto& e : full["images"]) {
      e["file"] = block->images[e["image"].get<int>()].file;
      e["correct"] = correct_per_image[e["image"].get<int>()];
    }
    std::ofstream(json_out) << full.dump(1);
  }
  return 0;
}
