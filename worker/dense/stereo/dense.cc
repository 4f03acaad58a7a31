#include "worker/dense/stereo/dense.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <unordered_map>

#include "absl/strings/str_cat.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"
#include "worker/dense/stereo/depth_map.h"

namespace citymesh::dense {
namespace fs = std::filesystem;
namespace {

constexpr double kPi = 3.14159265358979323846;

absl::Status Bad(const char* field, const std::string& rule) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": ", rule));
}

bool Terrestrial(api::Platform p) { return p != api::Platform::kAerial; }

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

double PeakMemoryMb() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;  // kB
  }
  return 0;
}

// The sparse points a camera would see, as a stand-in for the reference's own points when the
// model gave it none (terrestrial images placed through their rig may have no triangulated
// observation): of the points that project into its image (in front of it), the nearest in each
// cell of a coarse grid, a z-buffer at cell resolution. All points inside the frustum would do if
// nothing were occluded; in a 3 m alley they are mostly the streets and roofs behind the wall
// 1.5 m away, and their median depth (tens of metres) chose neighbours 6 m further on that do not
// see the wall at all.
std::vector<int> VisibleFrustumPoints(const sfm::ColmapModel& model, const sfm::Intrinsics& k,
                                      const sfm::Pose& pose) {
  constexpr int kCols = 8, kRows = 6;
  std::vector<std::pair<double, int>> nearest(kCols * kRows, {0.0, -1});
  for (int p = 0; p < static_cast<int>(model.points.size()); ++p) {
    const auto px = sfm::ProjectWorldPoint(k, pose, model.points[p].xyz);
    if (!px || px->x() < 0 || px->y() < 0 || px->x() >= k.width || px->y() >= k.height) continue;
    const double depth = pose.CamFromWorld(model.points[p].xyz).z();
    const int cell = std::min(kRows - 1, static_cast<int>(px->y() * kRows / k.height)) * kCols +
                     std::min(kCols - 1, static_cast<int>(px->x() * kCols / k.width));
    if (nearest[cell].second < 0 || depth < nearest[cell].first) nearest[cell] = {depth, p};
  }
  std::vector<int> out;
  for (const auto& [depth, p] : nearest) {
    if (p >= 0) out.push_back(p);
  }
  std::sort(out.begin(), out.end());
  return out;
}

}  // namespace

absl::StatusOr<LoadedView> LoadView(const api::Block& block, const api::Image& image,
                                    const sfm::Intrinsics& full, const sfm::Pose& pose,
                                    double scale, const fs::path& dataset_dir, bool want_color,
                                    const std::map<std::string, cv::Mat>& colour_luts) {
  cv::Mat pixels = cv::imread((dataset_dir / image.file).string(), cv::IMREAD_COLOR);
  if (pixels.empty()) return absl::InvalidArgumentError(absl::StrCat(image.file, ": cannot read"));
  if (auto lut = colour_luts.find(image.file); lut != colour_luts.end()) {
    cv::LUT(pixels, lut->second, pixels);
  }
  if (pixels.cols != full.width || pixels.rows != full.height) {
    return absl::InvalidArgumentError(absl::StrCat(image.file, ": image is ", pixels.cols, "x",
                                                   pixels.rows, ", the model's camera ", full.width,
                                                   "x", full.height));
  }
  LoadedView out;
  out.view.intrinsics = ScaleIntrinsics(full, scale);
  out.view.pose = pose;
  const cv::Size work(out.view.intrinsics.width, out.view.intrinsics.height);
  if (work != pixels.size()) cv::resize(pixels, pixels, work, 0, 0, cv::INTER_AREA);
  cv::cvtColor(pixels, out.grey, cv::COLOR_BGR2GRAY);
  if (want_color) out.color = pixels;
  absl::StatusOr<cv::Mat> mask =
      ReadMask(block, image, dataset_dir, cv::Size(full.width, full.height), work);
  if (!mask.ok()) return mask.status();
  out.mask = *mask;
  return out;
}

absl::StatusOr<cv::Mat> ReadMask(const api::Block& block, const api::Image& image,
                                 const fs::path& dataset_dir, cv::Size full, cv::Size work) {
  const api::Sensor* sensor = api::FindSensor(block, image.sensor);
  const std::optional<std::string>& file =
      image.mask ? image.mask : (sensor ? sensor->mask : std::nullopt);
  if (!file) return cv::Mat();
  cv::Mat mask = cv::imread((dataset_dir / *file).string(), cv::IMREAD_UNCHANGED);
  if (mask.empty() || mask.channels() != 1 || mask.depth() != CV_8U) {
    return absl::InvalidArgumentError(
        absl::StrCat(image.file, ": mask ", *file, " missing or not 8-bit single channel"));
  }
  if (mask.size() != full) {
    return absl::InvalidArgumentError(
        absl::StrCat(image.file, ": mask ", *file, " does not have the image's size"));
  }
  cv::Mat usable = mask == 255;
  if (work != full) {
    cv::resize(usable, usable, work, 0, 0, cv::INTER_AREA);
    usable = usable == 255;
  }
  return usable;
}

absl::Status DenseOptions::Check() const {
  if (max_image_size_px < 64 || max_image_size_px > 20000) {
    return Bad("max_image_size_px", "must be in [64, 20000]");
  }
  if (max_neighbors < 1 || max_neighbors > 16) return Bad("max_neighbors", "must be in [1, 16]");
  if (min_shared_points < 1) return Bad("min_shared_points", "must be >= 1");
  if (!(min_triangulation_angle_deg >= 0 && min_triangulation_angle_deg < 90)) {
    return Bad("min_triangulation_angle_deg", "must be in [0, 90)");
  }
  if (!(max_triangulation_angle_deg > min_triangulation_angle_deg &&
        max_triangulation_angle_deg <= 90)) {
    return Bad("max_triangulation_angle_deg", "must be > min_triangulation_angle_deg and <= 90");
  }
  if (!(max_view_angle_deg > 0 && max_view_angle_deg <= 180)) {
    return Bad("max_view_angle_deg", "must be in (0, 180]");
  }
  if (!(max_gsd_ratio >= 1)) return Bad("max_gsd_ratio", "must be >= 1");
  if (!(axial_max_gsd_ratio >= 1)) return Bad("axial_max_gsd_ratio", "must be >= 1");
  if (!(axial_min_triangulation_angle_deg >= 0 && axial_min_triangulation_angle_deg < 90)) {
    return Bad("axial_min_triangulation_angle_deg", "must be in [0, 90)");
  }
  if (!(same_platform_group_bonus > 0)) return Bad("same_platform_group_bonus", "must be > 0");
  if (min_agreeing_views < 1) return Bad("min_agreeing_views", "must be >= 1");
  if (!(ground_radius_m > 0)) return Bad("ground_radius_m", "must be > 0");
  if (min_agreeing_views_terrestrial < 1) {
    return Bad("min_agreeing_views_terrestrial", "must be >= 1");
  }
  if (!(agreement_sigma > 0)) return Bad("agreement_sigma", "must be > 0");
  if (!(agreement_relative >= 0 && agreement_relative < 1)) {
    return Bad("agreement_relative", "must be in [0, 1)");
  }
  if (absl::Status st = sgm.Check(); !st.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("sgm.", std::string(st.message())));
  }
  if (absl::Status st = rectify.Check(); !st.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("rectify.", std::string(st.message())));
  }
  if (absl::Status st = sweep.Check(); !st.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("sweep.", std::string(st.message())));
  }
  return absl::OkStatus();
}

nlohmann::json DenseSummary::ToJson() const {
  nlohmann::json list = nlohmann::json::array();
  for (const DenseImageSummary& s : per_image) {
    list.push_back({{"image", s.image},
                    {"platform", s.platform},
                    {"width", s.width},
                    {"height", s.height},
                    {"neighbors", s.neighbors},
                    {"skipped", s.skipped},
                    {"matchers", s.matchers},
                    {"pair_valid_fractions", s.pair_valid_fractions},
                    {"pair_ground_fractions", s.pair_ground_fractions},
                    {"ground_height_m", s.ground_height_m ? nlohmann::json(*s.ground_height_m)
                                                          : nlohmann::json(nullptr)},
                    {"valid_fraction", s.valid_fraction},
                    {"gsd_m", s.gsd_m},
                    {"seconds", s.seconds}});
  }
  return {{"images", images},
          {"images_with_depth", images_with_depth},
          {"seconds", seconds},
          {"seconds_per_megapixel", seconds_per_megapixel},
          {"peak_memory_mb", peak_memory_mb},
          {"per_image", list}};
}

absl::StatusOr<sfm::Intrinsics> IntrinsicsFromColmap(const sfm::ColmapCamera& camera) {
  sfm::Intrinsics k;
  k.width = camera.width;
  k.height = camera.height;
  const std::vector<double>& p = camera.params;
  auto need = [&](size_t n) -> absl::Status {
    if (p.size() != n) {
      return absl::InvalidArgumentError(
          absl::StrCat("camera ", camera.id, ": ", camera.model, " needs ", n, " parameters"));
    }
    return absl::OkStatus();
  };
  // params = {fx, fy, cx, cy, k1, k2, k3, p1, p2}
  const std::string& m = camera.model;
  absl::Status st;
  if (m == "FULL_OPENCV") {
    if (st = need(12); !st.ok()) return st;
    if (p[9] != 0 || p[10] != 0 || p[11] != 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("camera ", camera.id, ": FULL_OPENCV with k4..k6 != 0 is not supported"));
    }
    k = {camera.width, camera.height, {p[0], p[1], p[2], p[3], p[4], p[5], p[8], p[6], p[7]}};
  } else if (m == "OPENCV") {
    if (st = need(8); !st.ok()) return st;
    k = {camera.width, camera.height, {p[0], p[1], p[2], p[3], p[4], p[5], 0, p[6], p[7]}};
  } else if (m == "PINHOLE") {
    if (st = need(4); !st.ok()) return st;
    k = {camera.width, camera.height, {p[0], p[1], p[2], p[3], 0, 0, 0, 0, 0}};
  } else if (m == "SIMPLE_PINHOLE") {
    if (st = need(3); !st.ok()) return st;
    k = {camera.width, camera.height, {p[0], p[0], p[1], p[2], 0, 0, 0, 0, 0}};
  } else if (m == "SIMPLE_RADIAL") {
    if (st = need(4); !st.ok()) return st;
    k = {camera.width, camera.height, {p[0], p[0], p[1], p[2], p[3], 0, 0, 0, 0}};
  } else if (m == "RADIAL") {
    if (st = need(5); !st.ok()) return st;
    k = {camera.width, camera.height, {p[0], p[0], p[1], p[2], p[3], p[4], 0, 0, 0}};
  } else {
    return absl::InvalidArgumentError(
        absl::StrCat("camera ", camera.id, ": unsupported model ", m));
  }
  return k;
}

std::optional<double> GroundHeight(std::vector<double> heights) {
  constexpr double kBand = 0.25;
  constexpr size_t kMinPoints = 8;
  if (heights.size() < kMinPoints) return std::nullopt;
  std::sort(heights.begin(), heights.end());
  // The densest window of width kBand, by two pointers over the sorted heights (the same as
  // every bin grid at once); ties go to the lower window, the ground being below the walls.
  size_t best_lo = 0, best_n = 0;
  for (size_t lo = 0, hi = 0; lo < heights.size(); ++lo) {
    while (hi < heights.size() && heights[hi] < heights[lo] + kBand) ++hi;
    if (hi - lo > best_n) {
      best_n = hi - lo;
      best_lo = lo;
    }
  }
  if (best_n < kMinPoints) return std::nullopt;
  return heights[best_lo + best_n / 2];
}

std::vector<int> DenseNeighbors(const DenseOptions& options, const sfm::ColmapModel& model,
                                const std::vector<api::Platform>& platforms, int ref) {
  const int n = static_cast<int>(model.images.size());
  std::unordered_map<int, int> index_of_id;
  for (int i = 0; i < n; ++i) index_of_id[model.images[i].id] = i;
  std::unordered_map<int, double> focal;  // camera id → mean focal (px)
  const Eigen::Vector3d ref_dir =
      model.images.empty() ? Eigen::Vector3d::UnitZ() : model.images[ref].ToPose().ViewDirection();
  for (const sfm::ColmapCamera& c : model.cameras) {
    absl::StatusOr<sfm::Intrinsics> k = IntrinsicsFromColmap(c);
    if (k.ok()) focal[c.id] = 0.5 * (k->fx() + k->fy());
  }
  std::vector<sfm::Pose> poses(n);
  for (int i = 0; i < n; ++i) poses[i] = model.images[i].ToPose();
  const int ref_id = model.images[ref].id;
  const double f_ref =
      focal.count(model.images[ref].camera_id) ? focal[model.images[ref].camera_id] : 0;
  std::vector<std::vector<double>> angles(n), gsd_ratios(n);
  std::vector<double> ref_depths;
  for (const sfm::ColmapPoint3D& point : model.points) {
    bool seen = false;
    for (const auto& t : point.track) seen |= t.image_id == ref_id;
    if (!seen) continue;
    const Eigen::Vector3d a = point.xyz - poses[ref].center;
    const double depth_ref = poses[ref].CamFromWorld(point.xyz).z();
    if (depth_ref > 0) ref_depths.push_back(depth_ref);
    for (const auto& t : point.track) {
      auto it = index_of_id.find(t.image_id);
      if (it == index_of_id.end() || it->second == ref) continue;
      const int j = it->second;
      if (!angles[j].empty() && angles[j].size() > 4096) continue;  // enough for medians
      const Eigen::Vector3d b = point.xyz - poses[j].center;
      const double c = a.normalized().dot(b.normalized());
      angles[j].push_back(std::acos(std::clamp(c, -1.0, 1.0)) * 180 / kPi);
      const double depth_j = poses[j].CamFromWorld(point.xyz).z();
      const double f_j =
          focal.count(model.images[j].camera_id) ? focal[model.images[j].camera_id] : 0;
      if (depth_ref > 0 && depth_j > 0 && f_ref > 0 && f_j > 0) {
        gsd_ratios[j].push_back((depth_j / f_j) / (depth_ref / f_ref));
      }
    }
  }
  struct Candidate {
    int image;
    double score;
  };
  std::vector<Candidate> candidates;
  for (int j = 0; j < n; ++j) {
    if (j == ref || static_cast<int>(angles[j].size()) < options.min_shared_points) continue;
    const Eigen::Vector3d baseline = poses[j].center - poses[ref].center;
    if (baseline.norm() < 1e-9) continue;
    const double view_angle =
        std::acos(std::min(1.0, std::abs(ref_dir.dot(baseline.normalized())))) * 180 / kPi;
    const bool axial = options.matcher != DenseOptions::Matcher::kRectified &&
                       view_angle < options.rectify.min_baseline_view_angle_deg;
    const double angle = Median(angles[j]);
    const double min_angle =
        axial ? options.axial_min_triangulation_angle_deg : options.min_triangulation_angle_deg;
    if (angle < min_angle || angle > options.max_triangulation_angle_deg) continue;
    const double axes = std::acos(std::clamp(ref_dir.dot(poses[j].ViewDirection()), -1.0, 1.0));
    if (axes * 180 / kPi > options.max_view_angle_deg) continue;
    const double ratio = gsd_ratios[j].empty() ? 1.0 : Median(gsd_ratios[j]);
    const double spread = std::max(ratio, 1.0 / ratio);
    if (!(spread <= (axial ? options.axial_max_gsd_ratio : options.max_gsd_ratio))) continue;
    if (options.matcher == DenseOptions::Matcher::kRectified &&
        view_angle < options.rectify.min_baseline_view_angle_deg) {
      continue;
    }
    // Plateau 5-20°: smaller angles give noisy depth, larger ones views too different to match
    // (on the simulated street, 40° pairs of wide-angle backpack views matched on < 5 %).
    const double angle_weight =
        std::min(1.0, angle / 5.0) * std::min(1.0, std::pow(20.0 / angle, 2));
    double score = double(angles[j].size()) * angle_weight / spread;
    if (Terrestrial(platforms[j]) == Terrestrial(platforms[ref])) {
      score *= options.same_platform_group_bonus;
    }
    candidates.push_back({j, score});
  }
  // Geometric fallback when the sparse ties are too few (terrestrial images placed by their rig
  // often share only a handful of points with their neighbours): views whose optical axis is
  // within max_view_angle_deg / 2, that see the reference's median scene point inside their
  // image, with a triangulation angle at it within the bounds. Ranked below every tie-based
  // candidate.
  if (static_cast<int>(candidates.size()) < options.max_neighbors && options.geometric_fallback &&
      ref_depths.empty()) {
    for (const sfm::ColmapCamera& c : model.cameras) {
      if (c.id != model.images[ref].camera_id) continue;
      absl::StatusOr<sfm::Intrinsics> k = IntrinsicsFromColmap(c);
      if (!k.ok()) break;
      for (int p : VisibleFrustumPoints(model, *k, poses[ref])) {
        ref_depths.push_back(poses[ref].CamFromWorld(model.points[p].xyz).z());
      }
    }
  }
  if (static_cast<int>(candidates.size()) < options.max_neighbors && options.geometric_fallback &&
      !ref_depths.empty()) {
    const Eigen::Vector3d x = poses[ref].center + Median(ref_depths) * ref_dir;
    for (int j = 0; j < n; ++j) {
      if (j == ref || std::any_of(candidates.begin(), candidates.end(),
                                  [&](const Candidate& c) { return c.image == j; })) {
        continue;
      }
      const double axes =
          std::acos(std::clamp(ref_dir.dot(poses[j].ViewDirection()), -1.0, 1.0)) * 180 / kPi;
      if (axes > options.max_view_angle_deg / 2) continue;
      const Eigen::Vector3d baseline = poses[j].center - poses[ref].center;
      if (baseline.norm() < 1e-9) continue;
      const double view_angle =
          std::acos(std::min(1.0, std::abs(ref_dir.dot(baseline.normalized())))) * 180 / kPi;
      if (options.matcher == DenseOptions::Matcher::kRectified &&
          view_angle < options.rectify.min_baseline_view_angle_deg) {
        continue;
      }
      const double angle =
          std::acos(std::clamp(
              (x - poses[ref].center).normalized().dot((x - poses[j].center).normalized()), -1.0,
              1.0)) *
          180 / kPi;
      if (angle < options.min_triangulation_angle_deg ||
          angle > options.max_triangulation_angle_deg) {
        continue;
      }
      const Eigen::Vector3d in_j = poses[j].CamFromWorld(x);
      auto cam = focal.find(model.images[j].camera_id);
      if (in_j.z() <= 0 || cam == focal.end()) continue;
      const sfm::ColmapCamera* cj = nullptr;
      for (const sfm::ColmapCamera& c : model.cameras) {
        if (c.id == model.images[j].camera_id) cj = &c;
      }
      if (cj == nullptr) continue;
      // Inside the middle 80 % of the image (pinhole approximation is enough here).
      const double u = cam->second * in_j.x() / in_j.z(), v = cam->second * in_j.y() / in_j.z();
      if (std::abs(u) > 0.4 * cj->width || std::abs(v) > 0.4 * cj->height) continue;
      const double score = 1e-3 * std::min(1.0, angle / 5.0) *
                           std::min(1.0, std::pow(20.0 / angle, 2)) / (1.0 + baseline.norm());
      candidates.push_back({j, score});
    }
  }
  std::sort(candidates.begin(), candidates.end(),
            [](const Candidate& a, const Candidate& b) { return a.score > b.score; });
  std::vector<int> out;
  for (const Candidate& c : candidates) {
    if (static_cast<int>(out.size()) >= options.max_neighbors) break;
    out.push_back(c.image);
  }
  return out;
}

absl::StatusOr<DenseSummary> RunDense(const DenseOptions& options, const DenseInputs& inputs,
                                      Progress& progress) {
  const auto start = std::chrono::steady_clock::now();
  if (absl::Status st = options.Check(); !st.ok()) return st;
  if (inputs.block == nullptr) return absl::InvalidArgumentError("inputs.block: is null");
  if (inputs.task_count < 1 || inputs.task_index < 0 || inputs.task_index >= inputs.task_count) {
    return absl::InvalidArgumentError("inputs.task_index: must be in [0, task_count)");
  }
  const api::Block& block = *inputs.block;
  absl::StatusOr<sfm::ColmapModel> model_or = sfm::ReadColmapText(inputs.model_dir);
  if (!model_or.ok()) return model_or.status();
  const sfm::ColmapModel& model = *model_or;
  const int n = static_cast<int>(model.images.size());

  std::map<int, sfm::Intrinsics> intrinsics;  // camera id → full-resolution camera
  for (const sfm::ColmapCamera& c : model.cameras) {
    absl::StatusOr<sfm::Intrinsics> k = IntrinsicsFromColmap(c);
    if (!k.ok()) return k.status();
    intrinsics[c.id] = *k;
  }
  std::vector<const api::Image*> block_images(n);
  std::vector<api::Platform> platforms(n);
  std::vector<sfm::Pose> poses(n);
  std::unordered_map<int, int> index_of_id;
  for (int i = 0; i < n; ++i) {
    const sfm::ColmapImage& im = model.images[i];
    block_images[i] = api::FindImage(block, im.name);
    if (block_images[i] == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat("model image ", im.name, " is not in the block"));
    }
    const api::Sensor* sensor = api::FindSensor(block, block_images[i]->sensor);
    if (sensor == nullptr) {
      return absl::InvalidArgumentError(absl::StrCat(im.name, ": unknown sensor"));
    }
    if (!intrinsics.count(im.camera_id)) {
      return absl::InvalidArgumentError(absl::StrCat(im.name, ": unknown camera ", im.camera_id));
    }
    platforms[i] = sensor->platform;
    poses[i] = im.ToPose();
    index_of_id[im.id] = i;
  }
  // Sparse points per image pair are looked up from the tracks.
  std::vector<std::vector<int>> points_of(n);
  for (int p = 0; p < static_cast<int>(model.points.size()); ++p) {
    for (const auto& t : model.points[p].track) {
      auto it = index_of_id.find(t.image_id);
      if (it != index_of_id.end() &&
          (points_of[it->second].empty() || points_of[it->second].back() != p)) {
        points_of[it->second].push_back(p);
      }
    }
  }

  // The selected images are dealt out to the tasks in model order.
  auto selected = [&](int i) {
    return !inputs.selected_images || inputs.selected_images->count(model.images[i].name) > 0;
  };
  std::vector<int> refs;
  for (int r = 0, k = 0; r < n; ++r) {
    if (!selected(r)) continue;
    if (k++ % inputs.task_count == inputs.task_index) refs.push_back(r);
  }
  DenseSummary summary;
  summary.images = static_cast<int>(refs.size());
  double megapixels = 0;
  for (size_t k = 0; k < refs.size(); ++k) {
    const int r = refs[k];
    const auto t0 = std::chrono::steady_clock::now();
    const sfm::ColmapImage& ref_im = model.images[r];
    progress.Report(double(k) / std::max<size_t>(refs.size(), 1),
                    absl::StrCat("dense ", k + 1, "/", refs.size(), ": ", ref_im.name));
    const sfm::Intrinsics& full = intrinsics[ref_im.camera_id];
    const double scale =
        std::min(1.0, double(options.max_image_size_px) / std::max(full.width, full.height));
    const PinholeGrid grid = PinholeGridOf(full, scale);
    DenseImageSummary is;
    is.image = ref_im.name;
    is.platform = std::string(api::PlatformName(platforms[r]));
    is.width = grid.width;
    is.height = grid.height;

    try {
      absl::StatusOr<LoadedView> ref =
          LoadView(block, *block_images[r], full, poses[r], scale, inputs.dataset_dir,
                   /*want_color=*/true, inputs.colour_luts);
      if (!ref.ok()) return ref.status();
      // The ground under a street-level camera (DenseOptions::ground_pass).
      std::optional<Eigen::Vector4d> ground;
      if (options.ground_pass && platforms[r] != api::Platform::kAerial) {
        const Eigen::Vector3d c = poses[r].center;
        std::vector<double> heights;
        for (int p : points_of[r]) {
          const Eigen::Vector3d& x = model.points[p].xyz;
          if ((x - c).head<2>().norm() <= options.ground_radius_m && x.z() < c.z() - 0.5) {
            heights.push_back(x.z());
          }
        }
        if (std::optional<double> z = GroundHeight(heights)) {
          ground = Eigen::Vector4d(0, 0, 1, -*z);  // z up in the local frame
          is.ground_height_m = *z;
        }
      }
      std::vector<int> neighbors;
      if (!inputs.selected_images) {
        neighbors = DenseNeighbors(options, model, platforms, r);
      } else {
        // Ranked over every view, then the best selected ones.
        DenseOptions all = options;
        all.max_neighbors = n;
        for (int j : DenseNeighbors(all, model, platforms, r)) {
          if (selected(j) && static_cast<int>(neighbors.size()) < options.max_neighbors) {
            neighbors.push_back(j);
          }
        }
      }
      std::vector<PairDepth> depths;
      for (int j : neighbors) {
        const sfm::ColmapImage& src_im = model.images[j];
        const sfm::Intrinsics& src_full = intrinsics[src_im.camera_id];
        // Similar sampling in both rectified images: the source at the grid's focal length.
        const double src_scale =
            std::min(1.0, 0.5 * (grid.fx + grid.fy) / (0.5 * (src_full.fx() + src_full.fy())));
        absl::StatusOr<LoadedView> src =
            LoadView(block, *block_images[j], src_full, poses[j], src_scale, inputs.dataset_dir,
                     false, inputs.colour_luts);
        if (!src.ok()) return src.status();
        // Sparse points of both views: they set the rectified disparity range.
        std::vector<int> ids;
        std::set_intersection(points_of[r].begin(), points_of[r].end(), points_of[j].begin(),
                              points_of[j].end(), std::back_inserter(ids));
        std::vector<Eigen::Vector3d> shared;
        // Too few shared points (a geometric-fallback neighbour): the reference's own points
        // bound the depths it sees, so they set the range instead.
        if (static_cast<int>(ids.size()) < options.rectify.min_points) {
          ids = static_cast<int>(points_of[r].size()) >= options.rectify.min_points
                    ? points_of[r]
                    : VisibleFrustumPoints(model, full, poses[r]);
        }
        for (int p : ids) shared.push_back(model.points[p].xyz);
        const Eigen::Vector3d baseline = poses[j].center - poses[r].center;
        const double axis_angle =
            std::acos(
                std::min(1.0, std::abs(poses[r].ViewDirection().dot(baseline.normalized())))) *
            180 / kPi;
        bool sweep = options.matcher == DenseOptions::Matcher::kSweep ||
                     (options.matcher == DenseOptions::Matcher::kAuto &&
                      axis_angle < options.rectify.min_baseline_view_angle_deg);
        absl::StatusOr<PairDepth> pair = absl::UnknownError("not matched");
        if (!sweep) {
          pair = MatchPair(options.rectify, options.sgm, ref->view, ref->grey, ref->mask, src->view,
                           src->grey, src->mask, grid, shared, ground);
          // A pair rectification cannot handle (range beyond the cap, volume too large) may
          // still be matched by the sweep.
          sweep = !pair.ok() && options.matcher == DenseOptions::Matcher::kAuto;
        }
        if (sweep) {
          pair = SweepPair(options.sweep, options.sgm, ref->view, ref->grey, ref->mask, src->view,
                           src->grey, src->mask, grid, shared);
        }
        if (!pair.ok()) {
          is.skipped.push_back(
              absl::StrCat(src_im.name, ": ", std::string(pair.status().message())));
          continue;
        }
        is.neighbors.push_back(src_im.name);
        is.matchers.push_back(sweep ? "sweep" : "rectified");
        is.pair_valid_fractions.push_back(pair->valid_fraction);
        is.pair_ground_fractions.push_back(pair->ground_fraction);
        depths.push_back(std::move(*pair));
      }

      // Merge: per pixel the median of the neighbours' depths and those agreeing with it.
      DepthMap map;
      map.image = ref_im.name;
      map.platform = platforms[r];
      map.width = grid.width;
      map.height = grid.height;
      map.fx = grid.fx;
      map.fy = grid.fy;
      map.cx = grid.cx;
      map.cy = grid.cy;
      map.world_from_cam = poses[r].world_from_cam;
      map.center = poses[r].center;
      map.neighbors = is.neighbors;
      map.depth = cv::Mat(grid.height, grid.width, CV_32F, cv::Scalar(0));
      map.sigma = cv::Mat(grid.height, grid.width, CV_32F, cv::Scalar(0));
      const int required =
          std::min<int>(platforms[r] == api::Platform::kAerial
                            ? options.min_agreeing_views
                            : options.min_agreeing_views_terrestrial,
                        static_cast<int>(depths.size()));
      std::vector<double> gsd;
      if (!depths.empty()) {
        std::vector<std::pair<double, double>> values;  // depth, σ
        for (int i = 0; i < grid.height; ++i) {
          for (int jx = 0; jx < grid.width; ++jx) {
            values.clear();
            for (const PairDepth& d : depths) {
              const float z = d.depth.at<float>(i, jx);
              if (z > 0) values.emplace_back(z, d.sigma.at<float>(i, jx));
            }
            if (static_cast<int>(values.size()) < required) continue;
            std::sort(values.begin(), values.end());
            const double median = values[values.size() / 2].first;
            double wsum = 0, zsum = 0;
            int agree = 0;
            for (const auto& [z, s] : values) {
              const double tol =
                  std::max(options.agreement_sigma * s, options.agreement_relative * median);
              if (std::abs(z - median) > tol) continue;
              ++agree;
              const double w = 1.0 / std::max(1e-12, s * s);
              wsum += w;
              zsum += w * z;
            }
            if (agree < required || wsum <= 0) continue;
            const double z = zsum / wsum;
            map.depth.at<float>(i, jx) = static_cast<float>(z);
            map.sigma.at<float>(i, jx) = static_cast<float>(1.0 / std::sqrt(wsum));
            gsd.push_back(z / grid.fx);
          }
        }
      }
      cv::Mat ux, uy;
      UndistortMaps(ref->view, grid, &ux, &uy);
      cv::remap(ref->color, map.color, ux, uy, cv::INTER_LINEAR, cv::BORDER_CONSTANT,
                cv::Scalar(0, 0, 0));
      map.valid_fraction = double(gsd.size()) / (double(grid.width) * grid.height);
      map.gsd_m = Median(gsd);
      if (absl::Status st = WriteDepthMap(inputs.output_dir, map); !st.ok()) return st;
      is.valid_fraction = map.valid_fraction;
      is.gsd_m = map.gsd_m;
      if (!gsd.empty()) ++summary.images_with_depth;
    } catch (const cv::Exception& e) {
      return absl::InternalError(absl::StrCat(ref_im.name, ": OpenCV: ", e.what()));
    }
    is.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    megapixels += grid.width * double(grid.height) / 1e6;
    summary.per_image.push_back(std::move(is));
  }
  progress.Report(
      1.0, absl::StrCat("dense: ", summary.images_with_depth, "/", summary.images, " depth maps"));
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  summary.seconds_per_megapixel = megapixels > 0 ? summary.seconds / megapixels : 0;
  summary.peak_memory_mb = PeakMemoryMb();
  return summary;
}

}  // namespace citymesh::dense
