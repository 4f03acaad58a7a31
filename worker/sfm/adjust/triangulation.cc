#include "worker/sfm/adjust/triangulation.h"

#include <Eigen/Dense>
#include <algorithm>
#include <chrono>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace citymesh::sfm {
namespace {

constexpr double kRadToDeg = 180.0 / M_PI;

struct Ray {
  Eigen::Vector3d center, direction;  // world, unit direction
};

// The point minimising the sum of squared distances to the rays. Returns false when the rays are
// (nearly) parallel: the smallest eigenvalue of Σ(I − ddᵀ) is then ~0.
bool IntersectRays(const std::vector<Ray>& rays, Eigen::Vector3d* xyz) {
  Eigen::Matrix3d a = Eigen::Matrix3d::Zero();
  Eigen::Vector3d b = Eigen::Vector3d::Zero();
  for (const Ray& ray : rays) {
    const Eigen::Matrix3d m =
        Eigen::Matrix3d::Identity() - ray.direction * ray.direction.transpose();
    a += m;
    b += m * ray.center;
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eigen(a);
  if (eigen.eigenvalues()[0] < 1e-10 * static_cast<double>(rays.size())) return false;
  *xyz = a.ldlt().solve(b);
  return xyz->allFinite();
}

// Largest angle between two ray directions: the intersection angle of a far point, known before
// intersecting. Checked first, since nearly parallel rays (two cameras of one rig station) put
// the least-squares point anywhere, even behind the cameras.
double MaxRayAngleDeg(const std::vector<Ray>& rays) {
  double min_cos = 1.0;
  const size_t n = std::min<size_t>(rays.size(), 40);
  for (size_t i = 0; i < n; ++i) {
    for (size_t j = i + 1; j < rays.size(); ++j) {
      min_cos = std::min(min_cos, rays[i].direction.dot(rays[j].direction));
    }
  }
  return std::acos(std::clamp(min_cos, -1.0, 1.0)) * kRadToDeg;
}

double MaxAngleDeg(const std::vector<Ray>& rays, const Eigen::Vector3d& xyz) {
  // Angles at the point between the lines of sight; pairs capped so long tracks stay linear-ish.
  std::vector<Eigen::Vector3d> sight;
  for (const Ray& ray : rays) sight.push_back((ray.center - xyz).normalized());
  double min_cos = 1.0;
  const size_t n = std::min<size_t>(sight.size(), 40);
  for (size_t i = 0; i < n; ++i) {
    for (size_t j = i + 1; j < sight.size(); ++j)
      min_cos = std::min(min_cos, sight[i].dot(sight[j]));
  }
  return std::acos(std::clamp(min_cos, -1.0, 1.0)) * kRadToDeg;
}

// Gauss–Newton on the reprojection error with a numerical Jacobian (3 unknowns: cheap, and the
// projection includes the distortion without templating it here).
void Refine(const Reconstruction& rec, const std::vector<Observation>& obs, int iterations,
            Eigen::Vector3d* xyz) {
  for (int it = 0; it < iterations; ++it) {
    Eigen::Matrix3d jtj = Eigen::Matrix3d::Zero();
    Eigen::Vector3d jtr = Eigen::Vector3d::Zero();
    double cost = 0;
    for (const Observation& o : obs) {
      const ReconImage& image = rec.images[o.image];
      const auto r0 = ReprojectionResidual(rec, o.image, o.uv_px, *xyz);
      if (!r0) return;
      const double h = 1e-7 * std::max(1.0, (image.pose.center - *xyz).norm());
      Eigen::Matrix<double, 2, 3> jac;
      for (int axis = 0; axis < 3; ++axis) {
        Eigen::Vector3d xh = *xyz;
        xh[axis] += h;
        const auto rh = ReprojectionResidual(rec, o.image, o.uv_px, xh);
        if (!rh) return;
        jac.col(axis) = (*rh - *r0) / h;
      }
      jtj += jac.transpose() * jac;
      jtr += jac.transpose() * *r0;
      cost += r0->squaredNorm();
    }
    const Eigen::Vector3d step = -jtj.ldlt().solve(jtr);
    if (!step.allFinite()) return;
    *xyz += step;
    if (step.norm() < 1e-9 * std::max(1.0, xyz->norm())) return;
  }
}

}  // namespace

absl::Status TriangulationOptions::Check() const {
  if (!(max_reprojection_error_px > 0)) {
    return absl::InvalidArgumentError("max_reprojection_error_px: must be positive");
  }
  if (!(min_angle_deg >= 0 && min_angle_deg < 90)) {
    return absl::InvalidArgumentError("min_angle_deg: must be in [0, 90)");
  }
  if (!(min_depth_m >= 0)) return absl::InvalidArgumentError("min_depth_m: must not be negative");
  if (refine_iterations < 0) {
    return absl::InvalidArgumentError("refine_iterations: must not be negative");
  }
  return absl::OkStatus();
}

absl::Status FilterOptions::Check() const {
  if (!(max_reprojection_error_px > 0)) {
    return absl::InvalidArgumentError("max_reprojection_error_px: must be positive");
  }
  if (!(min_angle_deg >= 0 && min_angle_deg < 90)) {
    return absl::InvalidArgumentError("min_angle_deg: must be in [0, 90)");
  }
  return absl::OkStatus();
}

const char* TriangulationOutcomeName(TriangulationOutcome outcome) {
  switch (outcome) {
    case TriangulationOutcome::kOk:
      return "ok";
    case TriangulationOutcome::kTooFewViews:
      return "too_few_views";
    case TriangulationOutcome::kDegenerate:
      return "degenerate";
    case TriangulationOutcome::kNegativeDepth:
      return "negative_depth";
    case TriangulationOutcome::kLargeError:
      return "large_error";
    case TriangulationOutcome::kSmallAngle:
      return "small_angle";
  }
  return "unknown";
}

TriangulationOutcome TriangulateObservations(const TriangulationOptions& options,
                                             const Reconstruction& rec,
                                             const std::vector<Observation>& observations,
                                             TriangulatedPoint* point) {
  std::vector<Observation> obs;
  for (const Observation& o : observations) {
    if (o.image >= 0 && o.image < static_cast<int>(rec.images.size()) &&
        rec.images[o.image].registered) {
      obs.push_back(o);
    }
  }
  while (true) {
    if (obs.size() < 2) return TriangulationOutcome::kTooFewViews;
    std::vector<Ray> rays;
    rays.reserve(obs.size());
    for (const Observation& o : obs) {
      const ReconImage& image = rec.images[o.image];
      rays.push_back(
          {image.pose.center, WorldRayFromPixel(rec.IntrinsicsOf(o.image), image.pose, o.uv_px)});
    }
    if (MaxRayAngleDeg(rays) < options.min_angle_deg) {
      return options.min_angle_deg > 0 ? TriangulationOutcome::kSmallAngle
                                       : TriangulationOutcome::kDegenerate;
    }
    Eigen::Vector3d xyz;
    if (!IntersectRays(rays, &xyz)) return TriangulationOutcome::kDegenerate;
    Refine(rec, obs, options.refine_iterations, &xyz);
    if (!xyz.allFinite()) return TriangulationOutcome::kDegenerate;

    // Depth first: a point behind a camera makes its error meaningless.
    size_t worst = 0;
    double worst_error = -1, sum_error = 0;
    bool behind = false;
    for (size_t i = 0; i < obs.size(); ++i) {
      const ReconImage& image = rec.images[obs[i].image];
      const double depth = image.pose.CamFromWorld(xyz).z();
      double error;
      if (!(depth > options.min_depth_m)) {
        behind = true;
        error = 1e9;
      } else {
        error = (*ReprojectionResidual(rec, obs[i].image, obs[i].uv_px, xyz)).norm();
      }
      sum_error += error;
      if (error > worst_error) worst_error = error, worst = i;
    }
    if (worst_error > options.max_reprojection_error_px) {
      if (options.drop_outlier_observations && obs.size() > 2) {
        obs.erase(obs.begin() + static_cast<std::ptrdiff_t>(worst));
        continue;
      }
      return behind ? TriangulationOutcome::kNegativeDepth : TriangulationOutcome::kLargeError;
    }
    const double angle = MaxAngleDeg(rays, xyz);
    if (angle < options.min_angle_deg) return TriangulationOutcome::kSmallAngle;
    point->xyz = xyz;
    point->inliers = std::move(obs);
    point->mean_error_px = sum_error / static_cast<double>(point->inliers.size());
    point->max_angle_deg = angle;
    return TriangulationOutcome::kOk;
  }
}

nlohmann::json TriangulationSummary::ToJson() const {
  return {{"tracks", tracks},
          {"triangulated", triangulated},
          {"rejected",
           {{"too_few_views", too_few_views},
            {"degenerate", degenerate},
            {"negative_depth", negative_depth},
            {"large_error", large_error},
            {"small_angle", small_angle}}},
          {"observations_dropped", observations_dropped},
          {"seconds", seconds}};
}

namespace {

void Count(TriangulationOutcome outcome, TriangulationSummary& s) {
  switch (outcome) {
    case TriangulationOutcome::kOk:
      ++s.triangulated;
      break;
    case TriangulationOutcome::kTooFewViews:
      ++s.too_few_views;
      break;
    case TriangulationOutcome::kDegenerate:
      ++s.degenerate;
      break;
    case TriangulationOutcome::kNegativeDepth:
      ++s.negative_depth;
      break;
    case TriangulationOutcome::kLargeError:
      ++s.large_error;
      break;
    case TriangulationOutcome::kSmallAngle:
      ++s.small_angle;
      break;
  }
}

size_t RegisteredCount(const Reconstruction& rec, const std::vector<Observation>& obs) {
  size_t n = 0;
  for (const Observation& o : obs) {
    if (o.image >= 0 && o.image < static_cast<int>(rec.images.size()) &&
        rec.images[o.image].registered) {
      ++n;
    }
  }
  return n;
}

}  // namespace

absl::StatusOr<TriangulationSummary> TriangulateTracks(
    const TriangulationOptions& options, const std::vector<std::vector<Observation>>& tracks,
    Reconstruction& rec, Progress& progress) {
  if (absl::Status status = options.Check(); !status.ok()) return status;
  const auto start = std::chrono::steady_clock::now();
  TriangulationSummary s;
  s.tracks = tracks.size();
  for (size_t t = 0; t < tracks.size(); ++t) {
    if (t % 4096 == 0) {
      progress.Report(static_cast<double>(t) / std::max<size_t>(1, tracks.size()),
                      absl::StrCat("triangulating tracks ", t, "/", tracks.size()));
    }
    TriangulatedPoint tp;
    const TriangulationOutcome outcome = TriangulateObservations(options, rec, tracks[t], &tp);
    Count(outcome, s);
    if (outcome != TriangulationOutcome::kOk) {
      s.rejected.push_back(t);
      continue;
    }
    s.observations_dropped += RegisteredCount(rec, tracks[t]) - tp.inliers.size();
    Point3D point;
    point.xyz = tp.xyz;
    point.track = std::move(tp.inliers);
    point.error_px = tp.mean_error_px;
    rec.points.push_back(std::move(point));
  }
  progress.Report(1.0, absl::StrCat("triangulated ", s.triangulated, " of ", s.tracks, " tracks"));
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return s;
}

absl::StatusOr<TriangulationSummary> RetriangulatePoints(const TriangulationOptions& options,
                                                         Reconstruction& rec) {
  if (absl::Status status = options.Check(); !status.ok()) return status;
  const auto start = std::chrono::steady_clock::now();
  TriangulationSummary s;
  s.tracks = rec.points.size();
  std::vector<Point3D> kept;
  kept.reserve(rec.points.size());
  for (size_t p = 0; p < rec.points.size(); ++p) {
    Point3D& point = rec.points[p];
    TriangulatedPoint tp;
    const TriangulationOutcome outcome = TriangulateObservations(options, rec, point.track, &tp);
    Count(outcome, s);
    if (outcome != TriangulationOutcome::kOk) {
      s.rejected.push_back(p);
      continue;
    }
    s.observations_dropped += point.track.size() - tp.inliers.size();
    point.xyz = tp.xyz;
    point.track = std::move(tp.inliers);
    point.error_px = tp.mean_error_px;
    kept.push_back(std::move(point));
  }
  rec.points = std::move(kept);
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return s;
}

nlohmann::json FilterSummary::ToJson() const {
  return {{"observations_removed", observations_removed}, {"points_removed", points_removed}};
}

FilterSummary FilterObservations(const FilterOptions& options, Reconstruction& rec) {
  FilterSummary s;
  std::vector<Point3D> kept;
  kept.reserve(rec.points.size());
  for (Point3D& point : rec.points) {
    std::vector<Observation> good;
    std::vector<Ray> rays;
    double sum = 0;
    for (const Observation& o : point.track) {
      if (!rec.images[o.image].registered) {
        ++s.observations_removed;
        continue;
      }
      const auto r = ReprojectionResidual(rec, o.image, o.uv_px, point.xyz);
      if (!r || r->norm() > options.max_reprojection_error_px) {
        ++s.observations_removed;
        continue;
      }
      sum += r->norm();
      good.push_back(o);
      rays.push_back({rec.images[o.image].pose.center, Eigen::Vector3d::UnitZ()});
    }
    if (good.size() < 2 || MaxAngleDeg(rays, point.xyz) < options.min_angle_deg) {
      s.observations_removed += good.size();
      ++s.points_removed;
      continue;
    }
    point.track = std::move(good);
    point.error_px = sum / static_cast<double>(point.track.size());
    kept.push_back(std::move(point));
  }
  rec.points = std::move(kept);
  return s;
}

namespace {

// σ (X Y Z) of a point intersected from `obs` with the cameras held: σ_px²·(JᵀJ)⁻¹, J the
// projections' Jacobian by central differences (1 mm steps). Zero when the geometry is singular.
Eigen::Vector3d IntersectionSigma(const Reconstruction& rec, const std::vector<Observation>& obs,
                                  const Eigen::Vector3d& xyz, double sigma_px) {
  Eigen::Matrix3d normal = Eigen::Matrix3d::Zero();
  constexpr double kStep = 1e-3;
  for (const Observation& o : obs) {
    const Intrinsics& k = rec.IntrinsicsOf(o.image);
    const Pose& pose = rec.images[o.image].pose;
    Eigen::Matrix<double, 2, 3> j;
    bool ok = true;
    for (int axis = 0; axis < 3 && ok; ++axis) {
      Eigen::Vector3d d = Eigen::Vector3d::Zero();
      d[axis] = kStep;
      const auto plus = ProjectWorldPoint(k, pose, xyz + d);
      const auto minus = ProjectWorldPoint(k, pose, xyz - d);
      ok = plus && minus;
      if (ok) j.col(axis) = (*plus - *minus) / (2 * kStep);
    }
    if (ok) normal += j.transpose() * j;
  }
  Eigen::FullPivLU<Eigen::Matrix3d> lu(normal);
  if (!lu.isInvertible()) return Eigen::Vector3d::Zero();
  return (sigma_px * sigma_px * lu.inverse()).diagonal().cwiseMax(0).cwiseSqrt();
}

}  // namespace

std::vector<GcpResidual> TriangulateGcps(const TriangulationOptions& options, Reconstruction& rec,
                                         api::GcpRole role, double measurement_sigma_px) {
  std::vector<GcpResidual> out;
  for (ReconGcp& gcp : rec.gcps) {
    if (gcp.role != role) continue;
    GcpResidual r;
    r.id = gcp.id;
    std::vector<Observation> obs;
    for (const GcpImageObservation& o : gcp.observations) {
      if (!rec.images[o.image].registered) continue;
      obs.push_back({o.image, 0, o.uv_px});
    }
    r.observations = static_cast<int>(obs.size());
    TriangulatedPoint tp;
    if (TriangulateObservations(options, rec, obs, &tp) == TriangulationOutcome::kOk) {
      gcp.estimated = tp.xyz;
      r.estimated = true;
      r.delta_m = tp.xyz - gcp.xyz;
      r.sigma_m = IntersectionSigma(rec, obs, tp.xyz, measurement_sigma_px);
    } else {
      gcp.estimated.reset();
    }
    out.push_back(std::move(r));
  }
  return out;
}

GcpRmse ComputeGcpRmse(const std::vector<GcpResidual>& residuals) {
  GcpRmse rmse;
  double sum3 = 0, sumh = 0, sumv = 0, sum_expected = 0;
  for (const GcpResidual& r : residuals) {
    if (!r.estimated) continue;
    ++rmse.points;
    sum_expected += r.sigma_m.squaredNorm();
    sum3 += r.delta_m.squaredNorm();
    sumh += r.delta_m.head<2>().squaredNorm();
    sumv += r.delta_m.z() * r.delta_m.z();
  }
  if (rmse.points > 0) {
    rmse.rmse_3d_m = std::sqrt(sum3 / rmse.points);
    rmse.rmse_horizontal_m = std::sqrt(sumh / rmse.points);
    rmse.rmse_vertical_m = std::sqrt(sumv / rmse.points);
    rmse.expected_rmse_3d_m = std::sqrt(sum_expected / rmse.points);
  }
  return rmse;
}

}  // namespace citymesh::sfm
