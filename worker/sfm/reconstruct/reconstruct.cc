#include "worker/sfm/reconstruct/reconstruct.h"

#include <Eigen/Dense>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <iostream>
#include <numeric>
#include <set>
#include <unordered_map>

#include "absl/strings/str_cat.h"
#include "worker/core/task_dir.h"
#include "worker/sfm/adjust/colmap_model.h"
#include "worker/sfm/adjust/georeference.h"
#include "worker/sfm/adjust/reconstruction.h"
#include "worker/sfm/model/camera.h"
#include "worker/sfm/model/features_io.h"
#include "worker/sfm/model/matches_io.h"

namespace citymesh::sfm {
namespace {

using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

bool IsTerrestrial(api::Platform p) { return p != api::Platform::kAerial; }

nlohmann::json Vec(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }
nlohmann::json Mat(const Eigen::Matrix3d& m) {
  nlohmann::json rows = nlohmann::json::array();
  for (int r = 0; r < 3; ++r) rows.push_back({m(r, 0), m(r, 1), m(r, 2)});
  return rows;
}

// Sets `registered` to false for images outside `subset` while alive, and swaps the points out,
// so that an adjustment of one block sees only that block; restores both on destruction (the
// subset's images keep what the step decided).
class SubsetScope {
 public:
  SubsetScope(Reconstruction& rec, const std::vector<bool>& subset) : rec_(rec), subset_(subset) {
    saved_registered_.resize(rec.images.size());
    for (size_t i = 0; i < rec.images.size(); ++i) {
      saved_registered_[i] = rec.images[i].registered;
      if (!subset[i]) rec.images[i].registered = false;
    }
    saved_points_.swap(rec.points);
  }
  ~SubsetScope() {
    for (size_t i = 0; i < rec_.images.size(); ++i) {
      if (!subset_[i]) rec_.images[i].registered = saved_registered_[i];
    }
    // The step's points are kept by the caller through TakePoints(); the others come back.
    rec_.points.swap(saved_points_);
  }
  // The points of this step (moves them out; the scope restores the earlier ones).
  std::vector<Point3D> TakePoints() { return std::move(rec_.points); }

 private:
  Reconstruction& rec_;
  std::vector<bool> subset_;
  std::vector<bool> saved_registered_;
  std::vector<Point3D> saved_points_;
};

// Tracks → triangulation → adjustment → re-triangulation of what failed → adjustment, over the
// images of `subset` and the pairs given.
absl::StatusOr<SfmStepSummary> AdjustStep(const SfmOptions& options, const std::string& name,
                                          Reconstruction& rec,
                                          const std::vector<PairMatches>& pairs,
                                          const std::vector<ImageFeatures>& features,
                                          Progress& progress) {
  SfmStepSummary step;
  step.name = name;
  for (const ReconImage& image : rec.images) step.images += image.registered;
  SubProgress track_progress(progress, 0.0, 0.1);
  absl::StatusOr<std::vector<Track>> tracks =
      BuildTracks(options.tracks, pairs, static_cast<int>(rec.images.size()), &step.tracks);
  if (!tracks.ok()) return tracks.status();
  absl::StatusOr<std::vector<std::vector<Observation>>> observations =
      ObservationsFromTracks(*tracks, features);
  if (!observations.ok()) return observations.status();
  absl::StatusOr<TriangulationSummary> triangulated =
      TriangulateTracks(options.initial_triangulation, *observations, rec, track_progress);
  if (!triangulated.ok()) return triangulated.status();
  step.initial_triangulation = *triangulated;
  if (rec.points.empty()) {
    return absl::FailedPreconditionError(
        absl::StrCat(name, " step: no tie point could be triangulated from ", step.tracks.tracks,
                     " tracks (", step.initial_triangulation.ToJson().dump(), ")"));
  }
  SubProgress first_progress(progress, 0.1, 0.6);
  absl::StatusOr<BundleSummary> first = RunBundleAdjustment(options.bundle, rec, first_progress);
  if (!first.ok()) return first.status();

  // Every track again, from the adjusted poses. From the GNSS poses (metres, degrees off) the
  // first triangulation rejects most tracks and drops the observations of the others that
  // disagree with those poses; re-triangulating only the rejected tracks kept those losses (on
  // fountain-P11, 36.8 k of the 51.8 k track elements reached the final adjustment).
  // Repeated while it gains (SfmOptions::retriangulation_rounds): each round's poses let the
  // next re-triangulation accept tracks the last one rejected.
  absl::StatusOr<BundleSummary> last;  // the last round's solve
  const int rounds = options.retriangulation_rounds;
  std::vector<Point3D> adjusted;  // the last round's points, kept when the next gains too little
  for (int round = 0; round < rounds; ++round) {
    const double from = 0.6 + 0.4 * round / rounds, to = 0.6 + 0.4 * (round + 1) / rounds;
    if (round > 0) adjusted = std::move(rec.points);
    rec.points.clear();
    SubProgress retry_progress(progress, from, from + 0.05 * (to - from));
    absl::StatusOr<TriangulationSummary> retriangulated =
        TriangulateTracks(options.retriangulation, *observations, rec, retry_progress);
    if (!retriangulated.ok()) return retriangulated.status();
    if (rec.points.empty()) {
      return absl::FailedPreconditionError(
          absl::StrCat(name, " step: no tie point could be triangulated from the adjusted poses (",
                       retriangulated->ToJson().dump(), ")"));
    }
    if (round == 0) {
      step.triangulation = *retriangulated;
    } else {
      // Decided before solving again: fewer new observations than the gain asks for, and the
      // last round's adjusted points stay.
      int64_t triangulated_observations = 0;
      for (const Point3D& p : rec.points) triangulated_observations += std::ssize(p.track);
      if (static_cast<double>(triangulated_observations) <
          (1.0 + options.retriangulation_min_gain) *
              static_cast<double>(step.round_observations.back())) {
        rec.points = std::move(adjusted);
        break;
      }
    }
    SubProgress round_progress(progress, from + 0.05 * (to - from), to);
    last = RunBundleAdjustment(options.bundle, rec, round_progress);
    if (!last.ok()) return last.status();
    step.round_observations.push_back(static_cast<int64_t>(last->after.observations));
  }
  step.bundle = *last;
  step.bundle.before = first->before;  // the step's "before" is the GNSS start
  // The adjustment ends with a solve, not a filter: what the last solve left outlying (or
  // behind a camera) goes now, so the model and its statistics hold only consistent points.
  FilterSummary last_filter =
      FilterObservations({.max_reprojection_error_px = options.bundle.filter_max_error_px,
                          .min_angle_deg = options.retriangulation.min_angle_deg},
                         rec);
  step.bundle.filtered.observations_removed += last_filter.observations_removed;
  step.bundle.filtered.points_removed += last_filter.points_removed;
  step.bundle.after = ComputeReprojectionStats(rec);
  return step;
}

// Rig cameras that saw too little to register on their own (a side camera of a backpack 1.5 m
// from an alley wall overlaps no other station) take their pose from a registered camera of the
// same rig station: adjusted sibling pose ∘ their calibrated relative pose (the relative pose of
// their priors, which the rig calibration gives). Counted as registered "by rig".
int RegisterByRig(const SfmOptions& options, Reconstruction& rec, const std::vector<bool>& subset) {
  if (!options.bundle.rig_constraint) return 0;
  std::map<std::pair<std::string, std::string>, std::vector<int>> stations;
  for (size_t i = 0; i < rec.images.size(); ++i) {
    const ReconImage& image = rec.images[i];
    if (subset[i] && !image.rig.empty() && !image.time.empty()) {
      stations[{image.rig, image.time}].push_back(static_cast<int>(i));
    }
  }
  // An anchor is a camera of the station registered by its own tie points.
  std::vector<int> observations(rec.images.size(), 0);
  for (const Point3D& p : rec.points) {
    for (const Observation& o : p.track) ++observations[o.image];
  }
  int added = 0;
  for (const auto& [key, members] : stations) {
    int anchor = -1, station_observations = 0;
    for (int i : members) {
      station_observations += observations[i];
      if (rec.images[i].registered && observations[i] > 0 &&
          (anchor < 0 || observations[i] > observations[anchor])) {
        anchor = i;
      }
    }
    if (station_observations < options.min_image_observations) anchor = -1;
    if (anchor < 0) continue;
    const ReconImage& a = rec.images[anchor];
    for (int i : members) {
      ReconImage& image = rec.images[i];
      if (image.registered) continue;
      // Relative pose of the priors: anchor camera → this camera.
      const Eigen::Matrix3d anchor_from_cam =
          a.prior_world_from_cam.transpose() * image.prior_world_from_cam;
      const Eigen::Vector3d center_in_anchor =
          a.prior_world_from_cam.transpose() * (image.prior_center - a.prior_center);
      image.pose.world_from_cam = a.pose.world_from_cam * anchor_from_cam;
      image.pose.center = a.pose.center + a.pose.world_from_cam * center_in_anchor;
      image.registered = true;
      const std::string prefix = "registered by rig: ";
      if (image.reason.rfind(prefix, 0) != 0) image.reason = prefix + image.reason;
      ++added;
    }
  }
  return added;
}

// Images of the subset with too few observations after a step lose their registration.
void DropWeakImages(const SfmOptions& options, Reconstruction& rec, const std::vector<bool>& subset,
                    const std::string& step) {
  std::vector<int> counts(rec.images.size(), 0);
  for (const Point3D& p : rec.points) {
    for (const Observation& o : p.track) ++counts[o.image];
  }
  // With the rig constraint a station's cameras share one pose: what counts is the tie points
  // of the whole station, not of each camera.
  std::map<std::pair<std::string, std::string>, int> station_counts;
  auto station_of = [&](size_t i) { return std::make_pair(rec.images[i].rig, rec.images[i].time); };
  const bool rigs = options.bundle.rig_constraint;
  if (rigs) {
    for (size_t i = 0; i < rec.images.size(); ++i) {
      if (!rec.images[i].rig.empty() && !rec.images[i].time.empty()) {
        station_counts[station_of(i)] += counts[i];
      }
    }
  }
  std::set<int> dropped;
  for (size_t i = 0; i < rec.images.size(); ++i) {
    if (!subset[i] || !rec.images[i].registered) continue;
    if (rec.images[i].reason.rfind("registered by rig", 0) == 0) continue;
    const auto station = station_counts.find(station_of(i));
    if (station != station_counts.end() && station->second >= options.min_image_observations) {
      continue;
    }
    if (counts[i] < options.min_image_observations) {
      rec.images[i].registered = false;
      rec.images[i].reason = absl::StrCat("too few tie points after the ", step, " adjustment (",
                                          counts[i], " < ", options.min_image_observations, ")");
      dropped.insert(static_cast<int>(i));
    }
  }
  if (dropped.empty()) return;
  for (Point3D& p : rec.points) {
    std::erase_if(p.track, [&](const Observation& o) { return dropped.count(o.image) > 0; });
  }
  std::erase_if(rec.points, [](const Point3D& p) { return p.track.size() < 2; });
}

// Connected parts of the terrestrial block by its verified pairs (union-find).
std::vector<int> TerrestrialComponents(const Reconstruction& rec,
                                       const std::vector<PairMatches>& pairs) {
  std::vector<int> parent(rec.images.size());
  std::iota(parent.begin(), parent.end(), 0);
  std::function<int(int)> find = [&](int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  for (const PairMatches& p : pairs) {
    if (p.kind == PairKind::kTerrestrial && !p.matches.empty()) {
      parent[find(p.image_a)] = find(p.image_b);
    }
  }
  std::vector<int> component(rec.images.size());
  for (size_t i = 0; i < rec.images.size(); ++i) component[i] = find(static_cast<int>(i));
  return component;
}

// Moves each connected terrestrial part onto the aerial rays its cross links observe.
std::vector<nlohmann::json> AlignTerrestrialParts(const SfmOptions& options, Reconstruction& rec,
                                                  const std::vector<Point3D>& terrestrial_points,
                                                  const std::vector<PairMatches>& intra_pairs,
                                                  const std::vector<PairMatches>& cross_pairs,
                                                  const std::vector<ImageFeatures>& features) {
  // (image, feature) → terrestrial point
  std::unordered_map<uint64_t, int> point_of;
  auto key = [](int image, uint32_t feature) {
    return (static_cast<uint64_t>(image) << 32) | feature;
  };
  for (size_t p = 0; p < terrestrial_points.size(); ++p) {
    for (const Observation& o : terrestrial_points[p].track) {
      point_of[key(o.image, o.feature)] = static_cast<int>(p);
    }
  }
  const std::vector<int> component = TerrestrialComponents(rec, intra_pairs);
  std::map<int, std::vector<RayLink>> links_of_component;
  for (const PairMatches& pair : cross_pairs) {
    const int t = pair.image_a, a = pair.image_b;
    if (!rec.images[t].registered || !rec.images[a].registered) continue;
    for (const FeatureMatch& m : pair.matches) {
      auto it = point_of.find(key(t, m.feature_a));
      if (it == point_of.end() || m.feature_b >= features[a].size()) continue;
      RayLink link;
      link.terrestrial_point = terrestrial_points[it->second].xyz;
      link.ray_origin = rec.images[a].pose.center;
      link.ray_direction =
          WorldRayFromPixel(rec.IntrinsicsOf(a), rec.images[a].pose, features[a].xy(m.feature_b));
      links_of_component[component[t]].push_back(link);
    }
  }
  std::vector<nlohmann::json> reports;
  for (const auto& [part, links] : links_of_component) {
    // The move's prior: the RMS of the part's GNSS/IMU σ (its errors are correlated along a
    // street, so the whole part is about that far off, not σ/√n).
    int images = 0;
    Eigen::Vector3d center_variance = Eigen::Vector3d::Zero();
    double heading_variance = 0;
    for (size_t i = 0; i < rec.images.size(); ++i) {
      const ReconImage& image = rec.images[i];
      if (component[i] != part || !IsTerrestrial(image.platform) || !image.registered) continue;
      ++images;
      center_variance += image.prior_center_sigma_m.cwiseProduct(image.prior_center_sigma_m);
      heading_variance += image.prior_rotation_sigma_deg * image.prior_rotation_sigma_deg;
    }
    nlohmann::json report = {{"images", images}, {"links", links.size()}};
    if (static_cast<int>(links.size()) < options.min_alignment_links) {
      report["moved"] = false;
      report["reason"] = "too few links with a terrestrial tie point";
      reports.push_back(report);
      continue;
    }
    RayAlignmentOptions alignment_options = options.alignment;
    if (images > 0) {
      alignment_options.translation_sigma_m = (center_variance / images).cwiseSqrt();
      alignment_options.heading_sigma_deg = std::sqrt(heading_variance / images);
    }
    RayAlignment alignment = AlignPointsToRays(links, alignment_options);
    report["inliers"] = alignment.inliers;
    report["moved"] = alignment.ok;
    if (!alignment.ok) {
      report["reason"] = "no consistent rigid motion";
      reports.push_back(report);
      continue;
    }
    report["translation_m"] = Vec(alignment.translation);
    report["heading_deg"] = alignment.heading_deg;
    report["rms_distance_m"] = alignment.rms_distance_m;
    report["prior_sigma_m"] = Vec(alignment_options.translation_sigma_m);
    report["prior_heading_sigma_deg"] = alignment_options.heading_sigma_deg;
    report["translation_sigma_m"] = Vec(alignment.translation_sigma_m);
    report["heading_sigma_deg"] = alignment.heading_sigma_deg;
    for (size_t i = 0; i < rec.images.size(); ++i) {
      if (component[i] != part || !IsTerrestrial(rec.images[i].platform)) continue;
      Pose& pose = rec.images[i].pose;
      pose.center = alignment.Apply(pose.center);
      pose.world_from_cam = alignment.rotation * pose.world_from_cam;
    }
    reports.push_back(report);
  }
  return reports;
}

// Approximate a-posteriori σ of each registered image's pose: the inverse of its own 6×6 normal
// matrix (reprojection of its tie points with the points held, plus its priors), scaled by the
// a-posteriori reprojection RMSE. It ignores the correlation with the points and other images, so
// it is optimistic for weakly connected images; it ranks images reliably.
nlohmann::json ImageSigmas(const Reconstruction& rec, double sigma0_px) {
  std::vector<std::vector<std::pair<Eigen::Vector3d, Eigen::Vector2d>>> obs(rec.images.size());
  for (const Point3D& p : rec.points) {
    for (const Observation& o : p.track) obs[o.image].push_back({p.xyz, o.uv_px});
  }
  nlohmann::json images = nlohmann::json::array();
  for (size_t i = 0; i < rec.images.size(); ++i) {
    const ReconImage& image = rec.images[i];
    if (!image.registered) continue;
    const Intrinsics& in = rec.IntrinsicsOf(static_cast<int>(i));
    Eigen::Matrix<double, 6, 6> normal = Eigen::Matrix<double, 6, 6>::Zero();
    const double h = 1e-6;
    for (const auto& [xyz, uv] : obs[i]) {
      auto project = [&](const Eigen::Matrix<double, 6, 1>& delta) -> Eigen::Vector2d {
        Pose pose = image.pose;
        pose.center += delta.head<3>();
        const Eigen::Vector3d w = delta.tail<3>();
        if (w.norm() > 0)
          pose.world_from_cam = Eigen::AngleAxisd(w.norm(), w.normalized()) * pose.world_from_cam;
        return ProjectWorldPoint(in, pose, xyz).value_or(Eigen::Vector2d::Zero());
      };
      const Eigen::Vector2d base = project(Eigen::Matrix<double, 6, 1>::Zero());
      Eigen::Matrix<double, 2, 6> j;
      for (int k = 0; k < 6; ++k) {
        Eigen::Matrix<double, 6, 1> delta = Eigen::Matrix<double, 6, 1>::Zero();
        delta(k) = h;
        j.col(k) = (project(delta) - base) / h;
      }
      normal += j.transpose() * j / (sigma0_px * sigma0_px);
    }
    for (int k = 0; k < 3; ++k) {
      const double s = image.prior_center_sigma_m[k];
      if (std::isfinite(s) && s > 0) normal(k, k) += 1.0 / (s * s);
    }
    const double rs = image.prior_rotation_sigma_deg * M_PI / 180;
    if (std::isfinite(rs) && rs > 0) {
      for (int k = 3; k < 6; ++k) normal(k, k) += 1.0 / (rs * rs);
    }
    const Eigen::Matrix<double, 6, 6> covariance = normal.inverse();
    images.push_back(
        {{"file", image.file},
         {"center_sigma_m",
          {std::sqrt(covariance(0, 0)), std::sqrt(covariance(1, 1)), std::sqrt(covariance(2, 2))}},
         {"rotation_sigma_deg",
          {std::sqrt(covariance(3, 3)) * 180 / M_PI, std::sqrt(covariance(4, 4)) * 180 / M_PI,
           std::sqrt(covariance(5, 5)) * 180 / M_PI}},
         {"observations", obs[i].size()}});
  }
  return {{"sigma0_px", sigma0_px}, {"images", images}};
}

// The poses of every image in block coordinates, for ablations (sfm/steps/<step>.json).
nlohmann::json StepPoses(const Reconstruction& rec, const std::string& step) {
  nlohmann::json images = nlohmann::json::array();
  for (const ReconImage& image : rec.images) {
    images.push_back({{"file", image.file},
                      {"platform", std::string(api::PlatformName(image.platform))},
                      {"registered", image.registered},
                      {"center", Vec(image.pose.center + rec.origin)},
                      {"world_from_cam", Mat(image.pose.world_from_cam)}});
  }
  return {{"format", "citymesh-sfm-step/1"}, {"step", step}, {"crs", rec.crs}, {"images", images}};
}

absl::Status WriteJson(const std::filesystem::path& dir, const std::string& name,
                       const nlohmann::json& json) {
  const std::filesystem::path path = dir / name;
  std::error_code ec;
  std::filesystem::create_directories(path.parent_path(), ec);
  return core::WriteFileAtomically(path, json.dump(1));
}

// The similarity of the first adjusted block to the control GCPs it sees: near the identity
// when the priors and the GCPs share a CRS (then applying it only removes the GNSS datum
// offset), a clear error otherwise. Skipped with a warning below min_control_points.
absl::Status Georeference(const SfmOptions& options, Reconstruction& rec, SfmSummary& summary,
                          Progress& progress) {
  int usable = 0;
  for (const ReconGcp& gcp : rec.gcps) {
    if (gcp.role != api::GcpRole::kControl) continue;
    int seen = 0;
    for (const GcpImageObservation& o : gcp.observations) seen += rec.images[o.image].registered;
    usable += seen >= 2;
  }
  if (usable < options.georeference.min_control_points) {
    summary.warnings.push_back(absl::StrCat("no georeferencing by GCPs: ", usable,
                                            " control GCPs are seen in two or more images of "
                                            "the first adjusted block (",
                                            options.georeference.min_control_points,
                                            " needed); the "
                                            "model stays in the frame of the image priors"));
    return absl::OkStatus();
  }
  absl::StatusOr<GeoreferenceSummary> geo =
      ComputeGeoreference(options.georeference, rec, progress);
  if (!geo.ok()) return geo.status();
  summary.georeference = geo->ToJson();
  // With GNSS centre priors the adjustment (which holds the GCPs as weighted observations) is
  // already georeferenced, better than a similarity fitted to a few triangulated GCPs would make
  // it; the similarity is then only the test of the CRS above. Without priors it is the datum.
  int center_priors = 0;
  for (const ReconImage& image : rec.images) {
    center_priors += image.registered && image.prior_center_sigma_m.allFinite() &&
                     image.prior_center_sigma_m.minCoeff() > 0;
  }
  summary.georeference["applied"] = center_priors < 3;
  if (center_priors < 3) ApplySimilarity(geo->model_to_target, rec);
  return absl::OkStatus();
}

// sfm.json after each step, so that a stage that fails later still shows how far it got.
void WritePartialSummary(const SfmInputs& inputs, const SfmSummary& summary) {
  nlohmann::json json = summary.ToJson();
  json["partial"] = true;
  WriteJson(inputs.output_dir, "sfm.json", json).IgnoreError();
}

}  // namespace

absl::Status SfmOptions::Check() const {
  if (min_features < 8) return absl::InvalidArgumentError("min_features: must be at least 8");
  if (min_image_observations < 6) {
    return absl::InvalidArgumentError("min_image_observations: must be at least 6");
  }
  if (!(min_registered_fraction >= 0 && min_registered_fraction <= 1)) {
    return absl::InvalidArgumentError("min_registered_fraction: must be within 0..1");
  }
  if (retriangulation_rounds < 1) {
    return absl::InvalidArgumentError("retriangulation_rounds: must be at least 1");
  }
  if (!(retriangulation_min_gain >= 0)) {
    return absl::InvalidArgumentError("retriangulation_min_gain: must be >= 0");
  }
  if (min_alignment_links < 3) {
    return absl::InvalidArgumentError("min_alignment_links: must be at least 3");
  }
  if (!(alignment.inlier_distance_m > 0)) {
    return absl::InvalidArgumentError("alignment.inlier_distance_m: must be > 0");
  }
  if (!(alignment.ray_sigma_m > 0)) {
    return absl::InvalidArgumentError("alignment.ray_sigma_m: must be > 0");
  }
  for (auto [name, status] : {std::pair<const char*, absl::Status>{"tracks", tracks.Check()},
                              {"initial_triangulation", initial_triangulation.Check()},
                              {"retriangulation", retriangulation.Check()},
                              {"bundle", bundle.Check()},
                              {"aerial_surface", aerial_surface.Check()},
                              {"cross", cross.Check()},
                              {"georeference", georeference.Check()}}) {
    if (!status.ok()) {
      return absl::InvalidArgumentError(absl::StrCat(name, ".", std::string(status.message())));
    }
  }
  return absl::OkStatus();
}

nlohmann::json SfmStepSummary::ToJson() const {
  return {{"name", name},
          {"images", images},
          {"tracks", tracks.ToJson()},
          {"initial_triangulation", initial_triangulation.ToJson()},
          {"triangulation", triangulation.ToJson()},
          {"round_observations", round_observations},
          {"bundle", bundle.ToJson()}};
}

nlohmann::json SfmSummary::ToJson() const {
  nlohmann::json unregistered_json = nlohmann::json::array();
  for (const UnregisteredImage& u : unregistered) {
    unregistered_json.push_back({{"file", u.file}, {"platform", u.platform}, {"reason", u.reason}});
  }
  nlohmann::json steps_json = nlohmann::json::array();
  for (const SfmStepSummary& s : steps) steps_json.push_back(s.ToJson());
  nlohmann::json checks = nlohmann::json::array();
  for (const GcpResidual& r : check_residuals) {
    nlohmann::json check = {{"id", r.id},
                            {"observations", r.observations},
                            {"estimated", r.estimated},
                            {"d_xyz_m", Vec(r.delta_m)}};
    if (r.estimated) check["sigma_m"] = Vec(r.sigma_m);  // the intersection's own σ
    checks.push_back(std::move(check));
  }
  auto rmse = [](const GcpRmse& r) {
    return nlohmann::json{{"points", r.points},
                          {"rmse_3d_m", r.rmse_3d_m},
                          {"rmse_horizontal_m", r.rmse_horizontal_m},
                          {"rmse_vertical_m", r.rmse_vertical_m},
                          {"expected_rmse_3d_m", r.expected_rmse_3d_m}};
  };
  return {{"images", images},
          {"images_by_platform", images_by_platform},
          {"registered_by_platform", registered_by_platform},
          {"unregistered", unregistered_json},
          {"points", points},
          {"observations", observations},
          {"reprojection_rmse_px", reprojection_rmse_px},
          {"reprojection_rmse_px_by_platform", reprojection_rmse_px_by_platform},
          {"registered_by_rig", registered_by_rig},
          {"cross_links", cross_links},
          {"terrestrial_images_linked", terrestrial_images_linked},
          {"terrestrial_images_with_15_aerial_ties", terrestrial_images_with_15},
          {"aerial_surface", aerial_surface},
          {"cross", cross},
          {"alignments", alignments},
          {"steps", steps_json},
          {"georeference", georeference},
          {"check_points", checks},
          {"check", rmse(check)},
          {"control", rmse(control)},
          {"warnings", warnings},
          {"seconds", seconds}};
}

absl::StatusOr<SfmSummary> RunSfm(const SfmOptions& options, const SfmInputs& inputs,
                                  Progress& progress) {
  const Clock::time_point start = Clock::now();
  if (absl::Status s = options.Check(); !s.ok()) return s;
  if (inputs.block == nullptr) return absl::InvalidArgumentError("no block given");
  const api::Block& block = *inputs.block;
  SfmSummary summary;
  summary.images = static_cast<int>(block.images.size());

  absl::StatusOr<Reconstruction> initial = ReconstructionFromBlock(block, ChooseLocalOrigin(block));
  if (!initial.ok()) return initial.status();
  Reconstruction rec = std::move(*initial);
  const size_t n = rec.images.size();

  // Features and matches of the earlier stages.
  progress.Report(0.0, "reading features and matches");
  std::vector<ImageFeatures> features(n);
  for (size_t i = 0; i < n; ++i) {
    absl::StatusOr<ImageFeatures> f =
        ReadFeatures(inputs.features_dir / FeaturesArtifactName(rec.images[i].file));
    if (!f.ok()) return f.status();
    features[i] = std::move(*f);
    if (static_cast<int>(features[i].size()) < options.min_features) {
      rec.images[i].registered = false;
      rec.images[i].reason =
          absl::StrCat("too few features (", features[i].size(), " < ", options.min_features, ")");
    }
  }
  absl::StatusOr<std::vector<PairMatches>> all_pairs = ReadMatches(inputs.matches_file);
  if (!all_pairs.ok()) return all_pairs.status();
  std::vector<PairMatches> aerial_pairs, terrestrial_pairs;
  std::vector<int> verified_pairs(n, 0);
  for (PairMatches& p : *all_pairs) {
    if (p.image_a >= static_cast<int>(n) || p.image_b >= static_cast<int>(n)) {
      return absl::InvalidArgumentError(absl::StrCat(inputs.matches_file.string(), ": pair (",
                                                     p.image_a, ", ", p.image_b,
                                                     ") names an image the block does not have"));
    }
    if (p.matches.empty()) continue;
    ++verified_pairs[p.image_a];
    ++verified_pairs[p.image_b];
    if (p.kind == PairKind::kAerial) aerial_pairs.push_back(std::move(p));
    if (p.kind == PairKind::kTerrestrial) terrestrial_pairs.push_back(std::move(p));
  }
  for (size_t i = 0; i < n; ++i) {
    if (rec.images[i].registered && verified_pairs[i] == 0) {
      rec.images[i].registered = false;
      rec.images[i].reason = "no verified pair with another image of its block";
    }
  }
  std::vector<bool> aerial(n), terrestrial(n);
  for (size_t i = 0; i < n; ++i) {
    aerial[i] = rec.images[i].platform == api::Platform::kAerial;
    terrestrial[i] = !aerial[i];
  }
  const bool has_aerial = std::count(aerial.begin(), aerial.end(), true) > 0;
  const bool has_terrestrial = std::count(terrestrial.begin(), terrestrial.end(), true) > 0;

  auto save_step = [&](const std::string& name) {
    return WriteJson(inputs.output_dir, "sfm/steps/" + name + ".json", StepPoses(rec, name));
  };
  if (absl::Status s = save_step("initial"); !s.ok()) return s;

  // Steps 1 and 2: one block alone (images of `subset`, its own pairs), georeferenced by the GCPs
  // when asked; returns the block's tie points.
  auto adjust_block = [&](const std::string& name, const std::vector<bool>& subset,
                          const std::vector<PairMatches>& pairs, double begin, double end,
                          bool georeference) -> absl::StatusOr<std::vector<Point3D>> {
    SubProgress step_progress(progress, begin, end);
    step_progress.Report(0, "adjusting the " + name + " block");
    SubsetScope scope(rec, subset);
    absl::StatusOr<SfmStepSummary> step =
        AdjustStep(options, name, rec, pairs, features, step_progress);
    if (!step.ok()) return step.status();
    DropWeakImages(options, rec, subset, name);
    summary.registered_by_rig += RegisterByRig(options, rec, subset);
    summary.steps.push_back(std::move(*step));
    WritePartialSummary(inputs, summary);
    if (georeference) {
      if (absl::Status s = Georeference(options, rec, summary, step_progress); !s.ok()) return s;
    }
    return scope.TakePoints();
  };

  // 1. Aerial block alone.
  std::vector<Point3D> aerial_points;
  if (has_aerial) {
    absl::StatusOr<std::vector<Point3D>> points =
        adjust_block("aerial", aerial, aerial_pairs, 0.02, 0.25, /*georeference=*/true);
    if (!points.ok()) return points.status();
    aerial_points = std::move(*points);
  }
  if (absl::Status s = save_step("aerial"); !s.ok()) return s;

  // 2. Terrestrial block alone; georeferenced here only when there is no aerial block.
  std::vector<Point3D> terrestrial_points;
  if (has_terrestrial) {
    absl::StatusOr<std::vector<Point3D>> points = adjust_block(
        "terrestrial", terrestrial, terrestrial_pairs, 0.25, 0.5, /*georeference=*/!has_aerial);
    if (!points.ok()) return points.status();
    terrestrial_points = std::move(*points);
  }
  if (absl::Status s = save_step("terrestrial"); !s.ok()) return s;

  // 3. Aerial ↔ terrestrial links and the rigid move of the terrestrial parts.
  std::vector<PairMatches> cross_pairs;
  const bool joint = has_aerial && has_terrestrial;
  if (joint && options.cross_platform) {
    SubProgress cross_progress(progress, 0.5, 0.7);
    cross_progress.Report(0, "dense aerial surface for the cross-platform matching");
    cross::CrossMatchInputs cross_inputs{.block = block,
                                         .dataset_dir = inputs.dataset_dir,
                                         .intrinsics = {},
                                         .poses = {},
                                         .usable = {},
                                         .origin = Eigen::Vector3d::Zero(),
                                         .aerial_points = {},
                                         .terrestrial_points = {},
                                         .tracked_keypoints = {},
                                         .candidates = {}};
    for (const ReconSensor& s : rec.sensors) cross_inputs.intrinsics.push_back(s.intrinsics);
    for (const ReconImage& image : rec.images) {
      cross_inputs.poses.push_back(image.pose);
      cross_inputs.usable.push_back(image.registered);
    }
    cross_inputs.origin = rec.origin;
    for (const Point3D& p : aerial_points) cross_inputs.aerial_points.push_back(p.xyz);
    {
      SubProgress surface_progress(cross_progress, 0.0, 0.3);
      AerialSurfaceSummary surface;
      std::vector<Eigen::Vector3d> toward_camera;
      std::vector<Eigen::Vector3d> dense_points =
          DenseAerialSurface(options.aerial_surface, block, inputs.dataset_dir, rec, aerial,
                             aerial_points, surface, surface_progress, &toward_camera);
      // Kept for the select stage's façade planes. The aerial block moves by millimetres in
      // the joint adjustment; the planes are fitted on a 1 m resampling of this.
      if (!dense_points.empty()) {
        if (absl::Status s = WriteAerialSurface(inputs.output_dir / "sfm" / "aerial_surface.ply",
                                                dense_points, toward_camera,
                                                options.aerial_surface.export_spacing_m);
            !s.ok()) {
          return s;
        }
      }
      cross_inputs.aerial_points.insert(cross_inputs.aerial_points.end(), dense_points.begin(),
                                        dense_points.end());
      summary.aerial_surface = surface.ToJson();
    }
    // The terrestrial tie points: the streets' ground for the DSM.
    for (const Point3D& p : terrestrial_points) cross_inputs.terrestrial_points.push_back(p.xyz);
    // Their keypoints: links there join the terrestrial tracks (CrossMatchInputs).
    cross_inputs.tracked_keypoints.resize(n);
    for (const Point3D& p : terrestrial_points) {
      for (const Observation& o : p.track) cross_inputs.tracked_keypoints[o.image].push_back(o.feature);
    }
    SubProgress match_progress(cross_progress, 0.3, 1.0);
    absl::StatusOr<cross::CrossMatchSummary> cross_summary =
        cross::RunCrossMatch(options.cross, cross_inputs, features, cross_pairs, match_progress);
    if (!cross_summary.ok()) return cross_summary.status();
    summary.cross = cross_summary->ToJson();
    summary.terrestrial_images_linked = cross_summary->linked_images;
    summary.alignments = AlignTerrestrialParts(options, rec, terrestrial_points, terrestrial_pairs,
                                               cross_pairs, features);
    if (absl::Status s = save_step("aligned"); !s.ok()) return s;
  }

  // 4. Joint adjustment (or the single block's result).
  if (joint) {
    SubProgress step_progress(progress, 0.7, 0.97);
    step_progress.Report(0, "joint adjustment of all platforms");
    std::vector<PairMatches> pairs = aerial_pairs;
    pairs.insert(pairs.end(), terrestrial_pairs.begin(), terrestrial_pairs.end());
    pairs.insert(pairs.end(), cross_pairs.begin(), cross_pairs.end());
    std::vector<bool> everything(n, true);
    SubsetScope scope(rec, everything);
    // The joint adjustment must not lose what the separate blocks achieved: when it fails, the
    // result is the separately adjusted blocks, with a warning.
    std::vector<ReconImage> before_joint = rec.images;
    std::vector<ReconSensor> sensors_before_joint = rec.sensors;
    absl::StatusOr<SfmStepSummary> step =
        AdjustStep(options, "joint", rec, pairs, features, step_progress);
    if (step.ok()) {
      DropWeakImages(options, rec, everything, "joint");
      summary.registered_by_rig += RegisterByRig(options, rec, everything);
      summary.steps.push_back(std::move(*step));
      WritePartialSummary(inputs, summary);
      std::vector<Point3D> points = scope.TakePoints();
      aerial_points.clear();
      terrestrial_points.clear();
      aerial_points = std::move(points);  // restored below as the model's points
    } else {
      summary.warnings.push_back(
          absl::StrCat("the joint adjustment failed (", std::string(step.status().message()),
                       "); the result is the separately adjusted aerial and terrestrial blocks"));
      rec.images = std::move(before_joint);
      rec.sensors = std::move(sensors_before_joint);
      aerial_points.insert(aerial_points.end(), terrestrial_points.begin(),
                           terrestrial_points.end());
    }
  } else {
    aerial_points.insert(aerial_points.end(), terrestrial_points.begin(), terrestrial_points.end());
  }
  rec.points = std::move(aerial_points);
  UpdatePointErrors(rec);
  if (absl::Status s = save_step("final"); !s.ok()) return s;

  // Cross links that survived the joint adjustment, per terrestrial image.
  if (joint) {
    std::vector<int> ties(n, 0);
    for (const Point3D& p : rec.points) {
      bool sees_aerial = false;
      for (const Observation& o : p.track) sees_aerial |= aerial[o.image];
      if (!sees_aerial) continue;
      for (const Observation& o : p.track) {
        if (terrestrial[o.image]) ++ties[o.image];
      }
    }
    for (size_t i = 0; i < n; ++i) {
      if (terrestrial[i] && rec.images[i].registered) {
        summary.cross_links += ties[i];
        summary.terrestrial_images_with_15 += ties[i] >= 15;
      }
    }
  }

  // 5. Check points and the fit to the control GCPs.
  const BundleSummary* last = summary.steps.empty() ? nullptr : &summary.steps.back().bundle;
  if (last != nullptr) {
    summary.check_residuals = last->check_residuals;
    summary.check = last->check;
    summary.control = last->control;
  }
  for (const ReconGcp& gcp : rec.gcps) {
    int registered_observations = 0;
    for (const GcpImageObservation& o : gcp.observations) {
      registered_observations += rec.images[o.image].registered;
    }
    // A control point measured once was meant to be used and cannot be: an error the surveyor
    // must fix. Unmeasured GCPs, and check points seen once, only lose their residual.
    if (gcp.observations.empty()) {
      summary.warnings.push_back(absl::StrCat("GCP ", gcp.id, " is observed in no image"));
    } else if (registered_observations < 2 && gcp.role == api::GcpRole::kCheck) {
      summary.warnings.push_back(absl::StrCat("check point ", gcp.id, " is observed in ",
                                              registered_observations,
                                              " registered image(s): no residual"));
    } else if (registered_observations < 2) {
      return absl::InvalidArgumentError(
          absl::StrCat("GCP ", gcp.id, " is observed in ", registered_observations,
                       " registered image(s); it needs at least 2 to be used"));
    }
  }

  // Registration per platform, and the failure when a platform mostly did not register.
  std::string failing;
  for (const ReconImage& image : rec.images) {
    const std::string platform(api::PlatformName(image.platform));
    ++summary.images_by_platform[platform];
    summary.registered_by_platform[platform] += image.registered;
    if (!image.registered) summary.unregistered.push_back({image.file, platform, image.reason});
  }
  for (const auto& [platform, count] : summary.images_by_platform) {
    const int registered = summary.registered_by_platform[platform];
    if (registered < options.min_registered_fraction * count) {
      failing += absl::StrCat(failing.empty() ? "" : "; ", platform, ": ", registered, " of ",
                              count, " images registered");
    }
  }
  const ReprojectionStats stats = ComputeReprojectionStats(rec);
  summary.points = static_cast<int>(rec.points.size());
  summary.observations = stats.observations;
  summary.reprojection_rmse_px = stats.rmse_px;
  summary.reprojection_rmse_px_by_platform = stats.rmse_px_by_platform;

  // Outputs, also when failing below, so the user can see what did register.
  progress.Report(0.98, "writing the model");
  if (absl::Status s = WriteColmapText(rec, inputs.output_dir / "sfm",
                                       {.features = &features, .write_origin_json = true});
      !s.ok()) {
    return s;
  }
  const double sigma0 = std::max(stats.rmse_px, 0.1);
  if (absl::Status s =
          WriteJson(inputs.output_dir, "sfm/image_sigma.json", ImageSigmas(rec, sigma0));
      !s.ok()) {
    return s;
  }
  summary.seconds = SecondsSince(start);
  if (!failing.empty()) {
    std::string listed;
    int shown = 0;
    for (const UnregisteredImage& u : summary.unregistered) {
      if (shown++ == 10) {
        listed += "; ...";
        break;
      }
      listed += absl::StrCat(shown == 1 ? "" : "; ", u.file, ": ", u.reason);
    }
    return absl::FailedPreconditionError(
        absl::StrCat("fewer than ", options.min_registered_fraction * 100,
                     " % of the images registered (", failing, "). Unregistered: ", listed));
  }
  progress.Report(1.0, "model adjusted");
  return summary;
}

}  // namespace citymesh::sfm
