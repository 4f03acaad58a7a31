#include "worker/sfm/adjust/georeference.h"

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace citymesh::sfm {
namespace {

Similarity3 Umeyama(const std::vector<Eigen::Vector3d>& from,
                    const std::vector<Eigen::Vector3d>& to, const std::vector<int>& use) {
  Eigen::Matrix3Xd a(3, use.size()), b(3, use.size());
  for (size_t i = 0; i < use.size(); ++i) a.col(i) = from[use[i]], b.col(i) = to[use[i]];
  const Eigen::Matrix4d t = Eigen::umeyama(a, b, true);
  Similarity3 s;
  s.scale = t.block<3, 3>(0, 0).col(0).norm();
  s.rotation = t.block<3, 3>(0, 0) / s.scale;
  s.translation = t.block<3, 1>(0, 3);
  return s;
}

// Triangle area relative to its longest side: near 0 for collinear triplets, whose similarity
// is undetermined (rotation about the line).
bool WellShaped(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const double longest = std::max({(b - a).norm(), (c - a).norm(), (c - b).norm()});
  return longest > 0 && (b - a).cross(c - a).norm() > 1e-3 * longest * longest;
}

std::string WorstList(const std::vector<GeoreferenceGcp>& gcps, bool by_shift) {
  std::vector<const GeoreferenceGcp*> order;
  for (const GeoreferenceGcp& g : gcps) {
    if (g.triangulated) order.push_back(&g);
  }
  std::sort(order.begin(), order.end(), [&](const GeoreferenceGcp* a, const GeoreferenceGcp* b) {
    return by_shift ? a->shift_m > b->shift_m : a->residual_sigmas > b->residual_sigmas;
  });
  std::string out;
  for (size_t i = 0; i < order.size() && i < 5; ++i) {
    absl::StrAppend(&out, i ? ", " : "", order[i]->id, " (",
                    by_shift
                        ? absl::StrFormat("moved %.2f m", order[i]->shift_m)
                        : absl::StrFormat("residual %.3f m = %.1f sigma",
                                          order[i]->residual_m.norm(), order[i]->residual_sigmas),
                    ")");
  }
  return out;
}

}  // namespace

Similarity3 Similarity3::Inverse() const {
  Similarity3 inv;
  inv.scale = 1.0 / scale;
  inv.rotation = rotation.transpose();
  inv.translation = -inv.scale * (inv.rotation * translation);
  return inv;
}

absl::Status GeoreferenceOptions::Check() const {
  if (min_control_points < 3) {
    return absl::InvalidArgumentError("min_control_points: a 3D similarity needs at least 3");
  }
  if (!(model_sigma_m >= 0)) return absl::InvalidArgumentError("model_sigma_m: must be ≥ 0");
  if (!(inlier_sigmas > 0)) return absl::InvalidArgumentError("inlier_sigmas: must be positive");
  if (ransac_iterations < 1) return absl::InvalidArgumentError("ransac_iterations: must be ≥ 1");
  if (!(max_scale_deviation > 0 && max_rotation_deg > 0 && max_shift_m > 0)) {
    return absl::InvalidArgumentError(
        "max_scale_deviation, max_rotation_deg, max_shift_m: must be positive");
  }
  if (absl::Status s = gcp_triangulation.Check(); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("gcp_triangulation.", s.message()));
  }
  return absl::OkStatus();
}

nlohmann::json GeoreferenceSummary::ToJson() const {
  const Similarity3& s = model_to_target;
  nlohmann::json j = {{"scale", s.scale},
                      {"rotation",
                       {{s.rotation(0, 0), s.rotation(0, 1), s.rotation(0, 2)},
                        {s.rotation(1, 0), s.rotation(1, 1), s.rotation(1, 2)},
                        {s.rotation(2, 0), s.rotation(2, 1), s.rotation(2, 2)}}},
                      {"translation_m", {s.translation.x(), s.translation.y(), s.translation.z()}},
                      {"control_points", control_points},
                      {"used", used},
                      {"rmse_m", rmse_m},
                      {"rotation_deg", rotation_deg},
                      {"max_shift_m", max_shift_m}};
  j["gcps"] = nlohmann::json::array();
  for (const GeoreferenceGcp& g : gcps) {
    nlohmann::json e = {{"id", g.id},
                        {"observations", g.observations},
                        {"triangulated", g.triangulated},
                        {"inlier", g.inlier}};
    if (g.triangulated) {
      e["residual_m"] = {g.residual_m.x(), g.residual_m.y(), g.residual_m.z()};
      e["residual_sigmas"] = g.residual_sigmas;
      e["shift_m"] = g.shift_m;
    }
    j["gcps"].push_back(std::move(e));
  }
  return j;
}

absl::StatusOr<GeoreferenceSummary> ComputeGeoreference(const GeoreferenceOptions& options,
                                                        Reconstruction& rec, Progress& progress) {
  if (absl::Status status = options.Check(); !status.ok()) return status;
  progress.Report(0.0, "triangulating control points");
  const std::vector<GcpResidual> triangulated =
      TriangulateGcps(options.gcp_triangulation, rec, api::GcpRole::kControl);
  GeoreferenceSummary summary;
  std::vector<Eigen::Vector3d> model, target;
  std::vector<double> sigma;
  std::vector<int> index;  // into summary.gcps
  std::string missing;
  size_t r = 0;
  for (const ReconGcp& gcp : rec.gcps) {
    if (gcp.role != api::GcpRole::kControl) continue;
    const GcpResidual& t = triangulated[r++];
    GeoreferenceGcp g;
    g.id = gcp.id;
    g.observations = t.observations;
    g.triangulated = t.estimated;
    if (t.estimated) {
      g.model_xyz = *gcp.estimated;
      index.push_back(static_cast<int>(summary.gcps.size()));
      model.push_back(g.model_xyz);
      target.push_back(gcp.xyz);
      sigma.push_back(
          std::sqrt(gcp.sigma_m.squaredNorm() + 3 * options.model_sigma_m * options.model_sigma_m));
    } else {
      absl::StrAppend(&missing, missing.empty() ? "" : ", ", gcp.id, " (", t.observations,
                      " observation(s) in registered images)");
    }
    summary.gcps.push_back(std::move(g));
  }
  summary.control_points = static_cast<int>(summary.gcps.size());
  const int n = static_cast<int>(model.size());
  if (n < options.min_control_points) {
    return absl::FailedPreconditionError(absl::StrCat(
        "georeferencing needs at least ", options.min_control_points,
        " control GCPs triangulable from 2 or more registered images; ", n, " of ",
        summary.control_points, " are", missing.empty() ? "" : absl::StrCat("; not: ", missing)));
  }

  // Candidate triplets: all of them for few GCPs, random ones otherwise.
  std::vector<std::array<int, 3>> triplets;
  if (n <= 12) {
    for (int a = 0; a < n; ++a)
      for (int b = a + 1; b < n; ++b)
        for (int c = b + 1; c < n; ++c) triplets.push_back({a, b, c});
  } else {
    std::mt19937_64 rng(options.seed);
    std::uniform_int_distribution<int> pick(0, n - 1);
    for (int i = 0; i < options.ransac_iterations; ++i) {
      const int a = pick(rng), b = pick(rng), c = pick(rng);
      if (a != b && b != c && a != c) triplets.push_back({a, b, c});
    }
  }
  std::vector<int> best;
  double best_sum = 0;
  auto inliers_of = [&](const Similarity3& s, double* sum) {
    std::vector<int> in;
    *sum = 0;
    for (int i = 0; i < n; ++i) {
      const double e = (s.Apply(model[i]) - target[i]).norm() / sigma[i];
      if (e <= options.inlier_sigmas) in.push_back(i), *sum += e;
    }
    return in;
  };
  for (const auto& t : triplets) {
    if (!WellShaped(model[t[0]], model[t[1]], model[t[2]]) ||
        !WellShaped(target[t[0]], target[t[1]], target[t[2]])) {
      continue;
    }
    double sum;
    std::vector<int> in = inliers_of(Umeyama(model, target, {t[0], t[1], t[2]}), &sum);
    if (in.size() > best.size() || (in.size() == best.size() && sum < best_sum)) {
      best = std::move(in), best_sum = sum;
    }
  }
  if (best.size() < 3) {
    std::vector<int> all(n);
    std::iota(all.begin(), all.end(), 0);
    best = all;  // no consistent triplet: fit all, the checks below then report the worst
  }
  // Refit on the consensus, and again if that brought more GCPs in.
  Similarity3 s = Umeyama(model, target, best);
  for (int round = 0; round < 3; ++round) {
    double sum;
    std::vector<int> in = inliers_of(s, &sum);
    if (in.size() < 3 || in == best) break;
    best = std::move(in);
    s = Umeyama(model, target, best);
  }
  summary.model_to_target = s;
  summary.used = static_cast<int>(best.size());
  summary.rotation_deg = RotationAngleDeg(Eigen::Matrix3d::Identity(), s.rotation);
  double sum_sq = 0;
  std::vector<bool> is_inlier(n, false);
  for (int i : best) is_inlier[i] = true;
  for (int i = 0; i < n; ++i) {
    GeoreferenceGcp& g = summary.gcps[index[i]];
    g.residual_m = s.Apply(model[i]) - target[i];
    g.residual_sigmas = g.residual_m.norm() / sigma[i];
    g.shift_m = (s.Apply(model[i]) - model[i]).norm();
    g.inlier = is_inlier[i];
    summary.max_shift_m = std::max(summary.max_shift_m, g.shift_m);
    if (g.inlier) sum_sq += g.residual_m.squaredNorm();
  }
  summary.rmse_m = std::sqrt(sum_sq / std::max(1, summary.used));

  const std::string frame = "priors in a CRS that does not fit the GCPs: ";
  const bool outliers = summary.used < n;
  if (summary.used < 3 || (outliers && !options.allow_outlier_gcps)) {
    return absl::FailedPreconditionError(
        absl::StrCat(frame, n - summary.used, " of ", n,
                     " control GCPs disagree with the model by more than ", options.inlier_sigmas,
                     " sigma after the best similarity; worst: ", WorstList(summary.gcps, false)));
  }
  if (options.check_prior_frame) {
    const double scale_dev = std::abs(s.scale - 1.0);
    if (scale_dev > options.max_scale_deviation ||
        summary.rotation_deg > options.max_rotation_deg ||
        summary.max_shift_m > options.max_shift_m) {
      return absl::FailedPreconditionError(absl::StrCat(
          frame,
          absl::StrFormat("the model (in the frame of the GNSS/IMU priors) needs scale %.6f, "
                          "rotation %.3f deg and shifts up to %.2f m to reach the control GCPs "
                          "(limits %.4f, %.2f deg, %.1f m); worst: ",
                          s.scale, summary.rotation_deg, summary.max_shift_m,
                          options.max_scale_deviation, options.max_rotation_deg,
                          options.max_shift_m),
          WorstList(summary.gcps, true)));
    }
  }
  progress.Report(1.0, absl::StrFormat("similarity from %d control GCPs, RMSE %.3f m", summary.used,
                                       summary.rmse_m));
  return summary;
}

void ApplySimilarity(const Similarity3& s, Reconstruction& rec) {
  for (ReconImage& image : rec.images) {
    image.pose.center = s.Apply(image.pose.center);
    image.pose.world_from_cam = s.rotation * image.pose.world_from_cam;
  }
  for (Point3D& point : rec.points) point.xyz = s.Apply(point.xyz);
  for (ReconGcp& gcp : rec.gcps) {
    if (gcp.estimated) gcp.estimated = s.Apply(*gcp.estimated);
  }
}

absl::StatusOr<GeoreferenceSummary> RunGeoreference(const GeoreferenceOptions& options,
                                                    Reconstruction& rec, Progress& progress) {
  absl::StatusOr<GeoreferenceSummary> summary = ComputeGeoreference(options, rec, progress);
  if (summary.ok()) ApplySimilarity(summary->model_to_target, rec);
  return summary;
}

}  // namespace citymesh::sfm
