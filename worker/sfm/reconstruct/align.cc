#include "worker/sfm/reconstruct/align.h"

#include <Eigen/Dense>
#include <cmath>
#include <random>

namespace citymesh::sfm {
namespace {

// Component of the point's offset from the ray perpendicular to it.
Eigen::Vector3d RayOffset(const RayLink& link, const Eigen::Vector3d& point) {
  const Eigen::Vector3d& d = link.ray_direction;
  const Eigen::Vector3d v = point - link.ray_origin;
  return v - d * d.dot(v);
}

// Weight of a prior of σ `sigma` against links of σ `ray_sigma` (0 when there is no prior).
double PriorWeight(double sigma, double ray_sigma) {
  return std::isfinite(sigma) && sigma > 0 ? (ray_sigma * ray_sigma) / (sigma * sigma) : 0.0;
}

// Least-squares translation t with (I − ddᵀ)(X + t − o) = 0 over the links (rotation fixed),
// pulled towards 0 by `prior` (per-axis weights, PriorWeight).
bool SolveTranslation(const std::vector<RayLink>& links, const std::vector<int>& use,
                      const Eigen::Vector3d& prior, Eigen::Vector3d* t) {
  Eigen::Matrix3d a = prior.asDiagonal();
  Eigen::Vector3d b = Eigen::Vector3d::Zero();
  for (size_t k = 0; k < use.size(); ++k) {
    const RayLink& link = links[use[k]];
    const Eigen::Matrix3d p =
        Eigen::Matrix3d::Identity() - link.ray_direction * link.ray_direction.transpose();
    a += p;
    b -= p * (link.terrestrial_point - link.ray_origin);
  }
  // a is symmetric positive semi-definite: rays (nearly) parallel and no prior leave the
  // translation along them undetermined, which shows as a tiny eigenvalue.
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eigen(a);
  const Eigen::Vector3d values = eigen.eigenvalues();  // ascending
  if (!(values(0) > 1e-3 * values(2))) return false;
  *t = eigen.eigenvectors() * (eigen.eigenvectors().transpose() * b).cwiseQuotient(values);
  return true;
}

}  // namespace

RayAlignment AlignPointsToRays(const std::vector<RayLink>& links,
                               const RayAlignmentOptions& options) {
  RayAlignment best;
  best.links = static_cast<int>(links.size());
  if (links.size() < 2) return best;
  Eigen::Vector3d pivot = Eigen::Vector3d::Zero();
  for (const RayLink& link : links) pivot += link.terrestrial_point;
  pivot /= static_cast<double>(links.size());
  best.pivot = pivot;
  const double ray_sigma = options.ray_sigma_m;
  const Eigen::Vector3d translation_prior(
      PriorWeight(options.translation_sigma_m.x(), ray_sigma),
      PriorWeight(options.translation_sigma_m.y(), ray_sigma),
      PriorWeight(options.translation_sigma_m.z(), ray_sigma));
  const double heading_prior = PriorWeight(options.heading_sigma_deg * M_PI / 180, ray_sigma);

  auto count_inliers = [&](const Eigen::Matrix3d& r, const Eigen::Vector3d& t,
                           std::vector<int>* inliers) {
    inliers->clear();
    for (size_t i = 0; i < links.size(); ++i) {
      const Eigen::Vector3d p = r * (links[i].terrestrial_point - pivot) + pivot + t;
      if (RayOffset(links[i], p).norm() < options.inlier_distance_m) {
        inliers->push_back(static_cast<int>(i));
      }
    }
  };

  // 1. RANSAC on the translation from pairs of links (the heading error is small).
  std::mt19937 rng(options.seed);
  std::uniform_int_distribution<size_t> pick(0, links.size() - 1);
  std::vector<int> best_inliers, inliers;
  Eigen::Vector3d best_t = Eigen::Vector3d::Zero();
  for (int iteration = 0; iteration < options.ransac_iterations; ++iteration) {
    const int i = static_cast<int>(pick(rng)), j = static_cast<int>(pick(rng));
    if (i == j) continue;
    Eigen::Vector3d t;
    if (!SolveTranslation(links, {i, j}, translation_prior, &t)) continue;
    count_inliers(Eigen::Matrix3d::Identity(), t, &inliers);
    if (inliers.size() > best_inliers.size()) {
      best_inliers = inliers;
      best_t = t;
    }
  }
  if (static_cast<int>(best_inliers.size()) < options.min_inliers) {
    best.inliers = static_cast<int>(best_inliers.size());
    return best;
  }

  // 2. Gauss–Newton on (tx, ty, tz, heading) with Cauchy weights and the prior, re-selecting
  // inliers.
  Eigen::Vector3d t = best_t;
  double heading = 0;
  auto rotation_of = [](double h) {
    return Eigen::AngleAxisd(h, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  };
  const int unknowns = options.estimate_heading ? 4 : 3;
  Eigen::MatrixXd jtj;
  for (int round = 0; round < 10; ++round) {
    count_inliers(rotation_of(heading), t, &inliers);
    if (static_cast<int>(inliers.size()) < options.min_inliers) break;
    jtj = Eigen::MatrixXd::Zero(unknowns, unknowns);
    Eigen::VectorXd jtr = Eigen::VectorXd::Zero(unknowns);
    for (int k = 0; k < 3; ++k) {
      jtj(k, k) += translation_prior(k);
      jtr(k) += translation_prior(k) * t(k);
    }
    if (options.estimate_heading) {
      jtj(3, 3) += heading_prior;
      jtr(3) += heading_prior * heading;
    }
    const Eigen::Matrix3d r = rotation_of(heading);
    const Eigen::Matrix3d dr =
        Eigen::AngleAxisd(heading + M_PI / 2, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    for (int i : inliers) {
      const RayLink& link = links[i];
      const Eigen::Vector3d local = link.terrestrial_point - pivot;
      const Eigen::Vector3d p = r * local + pivot + t;
      const Eigen::Matrix3d proj =
          Eigen::Matrix3d::Identity() - link.ray_direction * link.ray_direction.transpose();
      const Eigen::Vector3d residual = RayOffset(link, p);
      const double w = 1.0 / (1.0 + residual.squaredNorm() / (ray_sigma * ray_sigma));
      Eigen::MatrixXd j(3, unknowns);
      j.leftCols<3>() = proj;
      if (options.estimate_heading) {
        // d(Rz(h)·x)/dh = Rz(h + 90°) restricted to the horizontal part of x.
        Eigen::Vector3d horizontal = local;
        horizontal.z() = 0;
        j.col(3) = proj * (dr * horizontal);
      }
      jtj += w * j.transpose() * j;
      jtr += w * j.transpose() * residual;
    }
    const Eigen::VectorXd step = jtj.ldlt().solve(-jtr);
    if (!step.allFinite()) break;
    t += step.head<3>();
    if (options.estimate_heading) heading += step(3);
    if (step.norm() < 1e-6) break;
  }
  count_inliers(rotation_of(heading), t, &inliers);
  if (static_cast<int>(inliers.size()) < options.min_inliers) {
    best.inliers = static_cast<int>(inliers.size());
    return best;
  }
  double sum_sq = 0;
  for (int i : inliers) {
    const Eigen::Vector3d p =
        rotation_of(heading) * (links[i].terrestrial_point - pivot) + pivot + t;
    sum_sq += RayOffset(links[i], p).squaredNorm();
  }
  best.ok = true;
  best.rotation = rotation_of(heading);
  best.translation = t;
  best.heading_deg = heading * 180 / M_PI;
  best.inliers = static_cast<int>(inliers.size());
  best.rms_distance_m = std::sqrt(sum_sq / inliers.size());
  if (jtj.rows() == unknowns) {
    const Eigen::MatrixXd covariance = jtj.inverse() * (ray_sigma * ray_sigma);
    for (int k = 0; k < 3; ++k) best.translation_sigma_m(k) = std::sqrt(covariance(k, k));
    if (options.estimate_heading) best.heading_sigma_deg = std::sqrt(covariance(3, 3)) * 180 / M_PI;
  }
  return best;
}

}  // namespace citymesh::sfm
