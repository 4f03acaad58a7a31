#include "worker/sfm/matching/match.h"

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "worker/core/task_dir.h"
#include "worker/sfm/model/camera.h"

namespace citymesh::sfm {
namespace fs = std::filesystem;

absl::Status MatchOptions::Check() const {
  if (absl::Status st = pairs.Check(); !st.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("pairs.", std::string(st.message())));
  }
  if (absl::Status st = matching.Check(); !st.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("matching.", std::string(st.message())));
  }
  if (max_parallel_pairs < 0) {
    return absl::InvalidArgumentError("max_parallel_pairs: must be >= 0 (0 = automatic)");
  }
  if (!(prior_sigmas > 0)) return absl::InvalidArgumentError("prior_sigmas: must be positive");
  if (!(prior_min_rotation_deg > 0)) {
    return absl::InvalidArgumentError("prior_min_rotation_deg: must be positive");
  }
  if (!(prior_min_direction_deg >= 0)) {
    return absl::InvalidArgumentError("prior_min_direction_deg: must be >= 0");
  }
  if (max_listed_images < 0) return absl::InvalidArgumentError("max_listed_images: must be >= 0");
  return absl::OkStatus();
}

nlohmann::json MatchSummary::ToJson() const {
  nlohmann::json kinds = nlohmann::json::object();
  for (const auto& [name, k] : per_kind) {
    kinds[name] = {{"candidate_pairs", k.candidate_pairs},
                   {"matched_pairs", k.matched_pairs},
                   {"verified_pairs", k.verified_pairs},
                   {"rotation_pairs", k.rotation_pairs},
                   {"prior_rejected_pairs", k.prior_rejected_pairs},
                   {"inliers_median", k.inliers_median},
                   {"inliers", k.inliers},
                   {"dropped_by_reason", k.dropped_by_reason}};
  }
  return {{"images", images},
          {"per_kind", kinds},
          {"images_without_pair", images_without_pair},
          {"images_without_pair_files", images_without_pair_files},
          {"seconds", seconds}};
}

absl::StatusOr<MatchSummary> RunMatch(const MatchOptions& options, const MatchInputs& inputs,
                                      Progress& progress) {
  const auto start = std::chrono::steady_clock::now();
  if (absl::Status st = options.Check(); !st.ok()) return st;
  if (inputs.block == nullptr) return absl::InvalidArgumentError("inputs.block is null");
  const api::Block& block = *inputs.block;
  const int n = static_cast<int>(block.images.size());

  progress.Report(0, "selecting pairs");
  const std::vector<CandidatePair> candidates = SelectPairs(block, options.pairs);
  std::vector<CandidatePair> to_match;
  for (const CandidatePair& c : candidates) {
    if (c.kind != PairKind::kCross || options.try_cross_pairs) to_match.push_back(c);
  }

  // Features of the images that take part. All are held in memory (~1.2 MB per 8000-keypoint
  // image); a block of tens of thousands of images would need a cache here.
  std::vector<char> needed(n, 0);
  for (const CandidatePair& c : to_match) needed[c.image_a] = needed[c.image_b] = 1;
  std::vector<ImageFeatures> features(n);
  std::vector<Intrinsics> intrinsics(n);
  std::vector<absl::Status> read_errors(n);
  for (int i = 0; i < n; ++i) {
    const api::Sensor* sensor = api::FindSensor(block, block.images[i].sensor);
    if (sensor == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat(block.images[i].file, ": unknown sensor '", block.images[i].sensor, "'"));
    }
    intrinsics[i] = Intrinsics::FromSensor(*sensor);
  }
  tbb::parallel_for(0, n, [&](int i) {
    if (!needed[i]) return;
    absl::StatusOr<ImageFeatures> read =
        ReadFeatures(inputs.features_dir / FeaturesArtifactName(block.images[i].file));
    if (!read.ok()) {
      read_errors[i] = absl::InvalidArgumentError(
          absl::StrCat(block.images[i].file, ": ", std::string(read.status().message())));
      return;
    }
    features[i] = *std::move(read);
  });
  for (int i = 0; i < n; ++i) {
    if (!read_errors[i].ok()) return read_errors[i];
    if (needed[i] &&
        (features[i].width != intrinsics[i].width || features[i].height != intrinsics[i].height)) {
      return absl::InvalidArgumentError(absl::StrCat(
          block.images[i].file, ": features are for a ", features[i].width, "x", features[i].height,
          " image, the sensor is ", intrinsics[i].width, "x", intrinsics[i].height));
    }
  }
  progress.Report(0.05, absl::StrCat(to_match.size(), " pairs to match"));

  std::vector<PairMatches> results(to_match.size());
  std::vector<PairModel> models(to_match.size(), PairModel::kNone);
  std::vector<char> prior_rejected(to_match.size(), 0);
  std::vector<std::string> dropped(to_match.size());
  std::atomic<int> done{0};
  const int total = static_cast<int>(to_match.size());
  const int concurrency = options.max_parallel_pairs > 0 ? options.max_parallel_pairs
                                                         : tbb::this_task_arena::max_concurrency();
  tbb::task_arena arena(concurrency);
  arena.execute([&] {
    tbb::parallel_for(0, total, [&](int k) {
      const CandidatePair& c = to_match[k];
      PairMatchReport report;
      const api::Image& ia = block.images[c.image_a];
      const api::Image& ib = block.images[c.image_b];
      RelativePosePrior prior;
      prior.rotation = ib.world_from_cam.transpose() * ia.world_from_cam;
      prior.translation = ib.world_from_cam.transpose() * (ia.center - ib.center);
      const double rotation_sigma_deg = std::hypot(ia.rotation_sigma_deg, ib.rotation_sigma_deg);
      prior.max_rotation_error_deg =
          std::max(options.prior_min_rotation_deg, options.prior_sigmas * rotation_sigma_deg);
      const double center_sigma_m = std::hypot(ia.center_sigma_m.norm(), ib.center_sigma_m.norm());
      const double baseline_m = (ia.center - ib.center).norm();
      if (baseline_m > options.prior_sigmas * center_sigma_m) {
        prior.max_direction_error_deg =
            std::atan(options.prior_sigmas * center_sigma_m / baseline_m) * 180.0 / M_PI +
            options.prior_min_direction_deg;
      }
      results[k] = MatchPair(options.matching, features[c.image_a], features[c.image_b],
                             intrinsics[c.image_a], intrinsics[c.image_b], &report,
                             options.use_pose_prior ? &prior : nullptr);
      prior_rejected[k] = report.rejected_models > 0 && results[k].matches.empty();
      results[k].image_a = c.image_a;
      results[k].image_b = c.image_b;
      results[k].kind = c.kind;
      models[k] = report.model;
      if (results[k].matches.empty()) dropped[k] = report.dropped;
      const int finished = ++done;
      if (finished % 16 == 0 || finished == total) {
        progress.Report(0.05 + 0.9 * finished / std::max(total, 1),
                        absl::StrCat("matched ", finished, "/", total, " pairs"));
      }
    });
  });

  MatchSummary summary;
  summary.images = n;
  for (PairKind kind : {PairKind::kAerial, PairKind::kTerrestrial, PairKind::kCross}) {
    summary.per_kind[std::string(PairKindName(kind))] = {};
  }
  for (const CandidatePair& c : candidates) {
    ++summary.per_kind[std::string(PairKindName(c.kind))].candidate_pairs;
  }
  std::map<std::string, std::vector<int>> inliers_by_kind;
  std::vector<char> has_pair(n, 0);
  std::vector<PairMatches> written;
  for (size_t k = 0; k < results.size(); ++k) {
    PairMatches& r = results[k];
    KindSummary& ks = summary.per_kind[std::string(PairKindName(r.kind))];
    ++ks.matched_pairs;
    ks.prior_rejected_pairs += prior_rejected[k];
    if (r.matches.empty()) {
      ++ks.dropped_by_reason[dropped[k].empty() ? "no matches" : dropped[k]];
      continue;
    }
    ++ks.verified_pairs;
    ks.rotation_pairs += models[k] == PairModel::kRotation;
    ks.inliers += r.matches.size();
    inliers_by_kind[std::string(PairKindName(r.kind))].push_back(int(r.matches.size()));
    if (r.kind != PairKind::kCross) has_pair[r.image_a] = has_pair[r.image_b] = 1;
    if (r.kind != PairKind::kCross || options.keep_cross_matches) written.push_back(std::move(r));
  }
  for (auto& [name, values] : inliers_by_kind) {
    std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
    summary.per_kind[name].inliers_median = values[values.size() / 2];
  }
  for (int i = 0; i < n; ++i) {
    if (has_pair[i]) continue;
    ++summary.images_without_pair;
    if (int(summary.images_without_pair_files.size()) < options.max_listed_images) {
      summary.images_without_pair_files.push_back(block.images[i].file);
    }
  }

  std::error_code ec;
  fs::create_directories(inputs.output_dir, ec);
  if (ec) {
    return absl::InternalError(
        absl::StrCat("cannot create ", inputs.output_dir.string(), ": ", ec.message()));
  }
  if (absl::Status st = WriteMatches(inputs.output_dir / "matches.bin", written); !st.ok()) {
    return st;
  }
  nlohmann::json pairs_json = nlohmann::json::array();
  for (const CandidatePair& c : candidates) {
    pairs_json.push_back({{"image_a", block.images[c.image_a].file},
                          {"image_b", block.images[c.image_b].file},
                          {"kind", std::string(PairKindName(c.kind))},
                          {"overlap", c.overlap}});
  }
  if (absl::Status st =
          core::WriteFileAtomically(inputs.output_dir / "match_pairs.json", pairs_json.dump(1));
      !st.ok()) {
    return st;
  }
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  progress.Report(1, "matching done");
  return summary;
}

}  // namespace citymesh::sfm
