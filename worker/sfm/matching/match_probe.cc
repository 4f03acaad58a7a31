// sfm-match-probe: development measurement of the features and match stages (not a test, not
// shipped). Two modes:
//   sfm-match-probe block BLOCK_DIR OUT_DIR   features + match on a simulator block, verified
//       matches scored with truth/cameras.json (epipolar distance under the true cameras);
//       bad_pairs lists pairs under 90 % correct, or every verified pair with PROBE_ALL_PAIRS set
//   sfm-match-probe strecha SCENE_DIR         SIFT time per image and matches per adjacent pair
//       on a Strecha scene (images/, gt_dense_cameras/), scored with the true poses
// Prints JSON.
#include <chrono>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "CLI/CLI.hpp"
#include "worker/core/task_dir.h"
#include "worker/sfm/features/features.h"
#include "worker/sfm/matching/match.h"

namespace citymesh::sfm {
namespace {
namespace fs = std::filesystem;

class QuietProgress final : public Progress {
 public:
  void Report(double, std::string_view) override {}
};

Pose PoseOf(const api::Image& image) {
  Pose p;
  p.world_from_cam = image.world_from_cam;
  p.center = image.center;
  return p;
}

int ProbeBlock(const fs::path& block_dir, const fs::path& out_dir, int max_size_px,
               const MatchOptions& match_options_in, bool skip_features, bool no_cross) {
  absl::StatusOr<std::string> text = core::ReadFileToString(block_dir / "block.json");
  if (!text.ok()) return std::cerr << text.status() << "\n", 1;
  absl::StatusOr<api::Block> block = api::ParseBlockText(*text);
  if (!block.ok()) return std::cerr << block.status() << "\n", 1;
  absl::StatusOr<nlohmann::json> truth_json = core::ReadJsonFile(block_dir / "truth/cameras.json");
  if (!truth_json.ok()) return std::cerr << truth_json.status() << "\n", 1;
  absl::StatusOr<api::Block> truth = api::ParseTruthCameras(*truth_json);
  if (!truth.ok()) return std::cerr << truth.status() << "\n", 1;

  QuietProgress progress;
  FeaturesOptions features_options;
  if (max_size_px > 0) features_options.max_image_size_px = max_size_px;
  absl::StatusOr<FeaturesSummary> features = FeaturesSummary{};
  if (!skip_features)
    features = RunFeatures(features_options, {&*block, block_dir, out_dir}, progress);
  if (!features.ok()) return std::cerr << features.status() << "\n", 1;

  MatchOptions match_options = match_options_in;
  match_options.try_cross_pairs = !no_cross;
  match_options.keep_cross_matches = true;  // so they can be scored here
  absl::StatusOr<MatchSummary> match =
      RunMatch(match_options, {&*block, out_dir, out_dir}, progress);
  if (!match.ok()) return std::cerr << match.status() << "\n", 1;

  absl::StatusOr<std::vector<PairMatches>> pairs = ReadMatches(out_dir / "matches.bin");
  if (!pairs.ok()) return std::cerr << pairs.status() << "\n", 1;
  std::map<std::string, std::array<int64_t, 3>> score;  // kind → {matches, < 2 px, < 1 px}
  std::map<std::string, std::vector<double>> pair_fraction;
  std::map<int, ImageFeatures> cache;
  nlohmann::json bad_pairs = nlohmann::json::array();
  auto feats = [&](int i) -> const ImageFeatures& {
    auto it = cache.find(i);
    if (it == cache.end()) {
      it = cache.emplace(i, *ReadFeatures(out_dir / FeaturesArtifactName(block->images[i].file)))
               .first;
    }
    return it->second;
  };
  for (const PairMatches& p : *pairs) {
    const api::Image& ia = block->images[p.image_a];
    const api::Image& ib = block->images[p.image_b];
    const api::Image* ta = api::FindImage(*truth, ia.file);
    const api::Image* tb = api::FindImage(*truth, ib.file);
    const Intrinsics ka = Intrinsics::FromSensor(*api::FindSensor(*truth, ta->sensor));
    const Intrinsics kb = Intrinsics::FromSensor(*api::FindSensor(*truth, tb->sensor));
    const Pose pa = PoseOf(*ta), pb = PoseOf(*tb);
    const Eigen::Matrix3d R = pb.world_from_cam.transpose() * pa.world_from_cam;
    const Eigen::Vector3d t = pb.world_from_cam.transpose() * (pa.center - pb.center);
    auto& s = score[std::string(PairKindName(p.kind))];
    int good = 0;
    for (const FeatureMatch& m : p.matches) {
      const double e = EpipolarErrorPx(ka, kb, R, t, feats(p.image_a).xy(m.feature_a),
                                       feats(p.image_b).xy(m.feature_b));
      ++s[0];
      s[1] += e < 2.0;
      s[2] += e < 1.0;
      good += e < 2.0;
    }
    pair_fraction[std::string(PairKindName(p.kind))].push_back(double(good) / p.matches.size());
    if (std::getenv("PROBE_ALL_PAIRS") || good < 0.9 * p.matches.size()) {
      bad_pairs.push_back({{"a", ia.file},
                           {"b", ib.file},
                           {"matches", p.matches.size()},
                           {"putative", p.putative},
                           {"fraction_lt_2px", double(good) / p.matches.size()},
                           {"baseline_m", (pa.center - pb.center).norm()}});
    }
  }
  nlohmann::json scored = nlohmann::json::object();
  for (auto& [kind, s] : score) {
    auto& f = pair_fraction[kind];
    std::sort(f.begin(), f.end());
    scored[kind] = {{"matches", s[0]},
                    {"fraction_epipolar_lt_2px", double(s[1]) / std::max<int64_t>(1, s[0])},
                    {"fraction_epipolar_lt_1px", double(s[2]) / std::max<int64_t>(1, s[0])},
                    {"pairs", f.size()},
                    {"pairs_below_90pct_correct",
                     std::count_if(f.begin(), f.end(), [](double x) { return x < 0.9; })},
                    {"worst_pair_fraction", f.empty() ? 1.0 : f.front()}};
  }
  nlohmann::json out = {{"features", features->ToJson()},
                        {"match", match->ToJson()},
                        {"truth_score", scored},
                        {"bad_pairs", bad_pairs}};
  std::cout << out.dump(1) << "\n";
  return 0;
}

int ProbeStrecha(const fs::path& dir, int max_size_px) {
  std::vector<fs::path> images;
  for (const auto& entry : fs::directory_iterator(dir / "images")) {
    if (entry.path().extension() == ".jpg") images.push_back(entry.path());
  }
  std::sort(images.begin(), images.end());
  FeaturesOptions options;
  if (max_size_px > 0) options.max_image_size_px = max_size_px;
  std::vector<ImageFeatures> features;
  std::vector<Intrinsics> ks;
  std::vector<Pose> poses;
  nlohmann::json per_image = nlohmann::json::array();
  for (const fs::path& path : images) {
    std::ifstream in(dir / "gt_dense_cameras" / (path.filename().string() + ".camera"));
    Eigen::Matrix3d K, R;
    Eigen::Vector3d d, t;
    for (int r = 0; r < 3; ++r) in >> K(r, 0) >> K(r, 1) >> K(r, 2);
    in >> d.x() >> d.y() >> d.z();
    for (int r = 0; r < 3; ++r) in >> R(r, 0) >> R(r, 1) >> R(r, 2);
    in >> t.x() >> t.y() >> t.z();
    Intrinsics k;
    in >> k.width >> k.height;
    k.params[0] = K(0, 0);
    k.params[1] = K(1, 1);
    k.params[2] = K(0, 2) + 0.5;
    k.params[3] = K(1, 2) + 0.5;
    ks.push_back(k);
    Pose pose;
    pose.world_from_cam = R;
    pose.center = t;
    poses.push_back(pose);
    cv::Mat image = cv::imread(path.string(), cv::IMREAD_GRAYSCALE);
    cv::setNumThreads(1);  // as RunFeatures does per image
    const auto start = std::chrono::steady_clock::now();
    absl::StatusOr<ImageFeatures> f = ExtractFeatures(options, image, cv::Mat());
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (!f.ok()) return std::cerr << f.status() << "\n", 1;
    per_image.push_back(
        {{"image", path.filename().string()}, {"keypoints", f->size()}, {"sift_seconds", seconds}});
    features.push_back(*std::move(f));
  }
  nlohmann::json pairs = nlohmann::json::array();
  for (size_t i = 0; i + 1 < images.size(); ++i) {
    const auto start = std::chrono::steady_clock::now();
    PairMatchReport report;
    const PairMatches m = MatchPair({}, features[i], features[i + 1], ks[i], ks[i + 1], &report);
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    const Eigen::Matrix3d R = poses[i + 1].world_from_cam.transpose() * poses[i].world_from_cam;
    const Eigen::Vector3d t =
        poses[i + 1].world_from_cam.transpose() * (poses[i].center - poses[i + 1].center);
    int good = 0;
    for (const FeatureMatch& fm : m.matches) {
      good += EpipolarErrorPx(ks[i], ks[i + 1], R, t, features[i].xy(fm.feature_a),
                              features[i + 1].xy(fm.feature_b)) < 2.0;
    }
    pairs.push_back(
        {{"pair", std::to_string(i) + "-" + std::to_string(i + 1)},
         {"putative", report.putative},
         {"ransac_inliers", report.ransac_inliers},
         {"verified", m.matches.size()},
         {"fraction_epipolar_lt_2px", m.matches.empty() ? 0.0 : double(good) / m.matches.size()},
         {"match_seconds", seconds}});
  }
  std::cout << nlohmann::json({{"images", per_image}, {"adjacent_pairs", pairs}}).dump(1) << "\n";
  return 0;
}

}  // namespace
}  // namespace citymesh::sfm

int main(int argc, char** argv) {
  CLI::App app{"features + match measurements (development)"};
  std::string block_dir, out_dir, strecha_dir;
  int max_size_px = 0;
  bool skip_features = false;
  citymesh::sfm::MatchOptions match_options;
  app.add_flag("--skip-features", skip_features, "reuse OUT_DIR/features");
  bool no_cross = false;
  app.add_flag("--no-cross", no_cross, "do not try plain matching on aerial-terrestrial pairs");
  app.add_option("--guided", match_options.matching.guided_matching);
  app.add_option("--min-inliers", match_options.matching.min_inliers);
  app.add_option("--min-inlier-ratio", match_options.matching.min_inlier_ratio);
  app.add_option("--max-ratio", match_options.matching.max_ratio);
  app.add_option("--guided-max-ratio", match_options.matching.guided_max_ratio);
  app.add_option("--max-error-px", match_options.matching.max_error_px);
  app.add_option("--guided-max-error-px", match_options.matching.guided_max_error_px);
  app.add_option("--prior", match_options.use_pose_prior);
  app.add_option("--prior-min-rotation-deg", match_options.prior_min_rotation_deg);
  app.add_option("--prior-min-direction-deg", match_options.prior_min_direction_deg);
  app.add_option("--guided-min-inliers", match_options.matching.guided_min_inliers);
  app.add_option("--guided-depth-factor", match_options.matching.guided_depth_factor);
  auto* block = app.add_subcommand("block", "simulator block scored with truth/");
  block->add_option("BLOCK_DIR", block_dir)->required();
  block->add_option("OUT_DIR", out_dir)->required();
  auto* strecha = app.add_subcommand("strecha", "Strecha scene");
  strecha->add_option("SCENE_DIR", strecha_dir)->required();
  app.add_option("--max-size", max_size_px, "FeaturesOptions::max_image_size_px (0 = default)");
  app.require_subcommand(1);
  CLI11_PARSE(app, argc, argv);
  if (block->parsed())
    return citymesh::sfm::ProbeBlock(block_dir, out_dir, max_size_px, match_options, skip_features,
                                     no_cross);
  return citymesh::sfm::ProbeStrecha(strecha_dir, max_size_px);
}
