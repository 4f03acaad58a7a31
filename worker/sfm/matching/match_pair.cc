#include "worker/sfm/matching/match_pair.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>
#include <vector>

namespace citymesh::sfm {

absl::Status PairMatchingOptions::Check() const {
  if (!(max_ratio > 0 && max_ratio <= 1)) {
    return absl::InvalidArgumentError("max_ratio: must be in (0, 1]");
  }
  if (!(max_descriptor_distance > 0)) {
    return absl::InvalidArgumentError("max_descriptor_distance: must be positive");
  }
  if (!(max_error_px > 0)) return absl::InvalidArgumentError("max_error_px: must be positive");
  if (!(confidence > 0 && confidence < 1)) {
    return absl::InvalidArgumentError("confidence: must be in (0, 1)");
  }
  if (max_ransac_iterations < 1) {
    return absl::InvalidArgumentError("max_ransac_iterations: must be at least 1");
  }
  if (!(guided_max_error_px > 0)) {
    return absl::InvalidArgumentError("guided_max_error_px: must be positive");
  }
  if (guided_min_inliers < 5) {
    return absl::InvalidArgumentError("guided_min_inliers: must be at least 5");
  }
  if (!(guided_depth_factor >= 1)) {
    return absl::InvalidArgumentError("guided_depth_factor: must be >= 1");
  }
  if (!(guided_max_ratio > 0 && guided_max_ratio <= 1)) {
    return absl::InvalidArgumentError("guided_max_ratio: must be in (0, 1]");
  }
  if (min_inliers < 5) return absl::InvalidArgumentError("min_inliers: must be at least 5");
  if (!(min_inlier_ratio >= 0 && min_inlier_ratio < 1)) {
    return absl::InvalidArgumentError("min_inlier_ratio: must be in [0, 1)");
  }
  if (!(max_h_inlier_ratio > 0)) {
    return absl::InvalidArgumentError("max_h_inlier_ratio: must be positive");
  }
  if (!(min_triangulation_angle_deg >= 0)) {
    return absl::InvalidArgumentError("min_triangulation_angle_deg: must be >= 0");
  }
  return absl::OkStatus();
}

namespace {

using RowMatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Descriptors in unit-norm space (the stored ×512 scale removed) and their squared norms.
RowMatrixXf UnitDescriptors(const ImageFeatures& f, Eigen::VectorXf* squared_norms) {
  const int n = static_cast<int>(f.size());
  RowMatrixXf out(n, ImageFeatures::kDescriptorDim);
  for (int i = 0; i < n; ++i) {
    const uint8_t* d = f.descriptor(i);
    for (int k = 0; k < ImageFeatures::kDescriptorDim; ++k) out(i, k) = d[k] * (1.0f / 512.0f);
  }
  *squared_norms = out.rowwise().squaredNorm();
  return out;
}

struct Best2 {
  float d1 = std::numeric_limits<float>::infinity();
  float d2 = std::numeric_limits<float>::infinity();
  int index = -1;
  void Offer(float d, int i) {
    if (d < d1) {
      d2 = d1;
      d1 = d;
      index = i;
    } else if (d < d2) {
      d2 = d;
    }
  }
  // Squared distances, so the ratio is squared too.
  bool Passes(float max_ratio, float max_distance) const {
    return index >= 0 && d1 <= max_distance * max_distance &&
           (!std::isfinite(d2) || d1 < max_ratio * max_ratio * d2);
  }
};

// Descriptors that are all zero (added by guided cross-platform matching) never match here.
constexpr float kMinSquaredNorm = 0.25f;

// Nearest neighbours both ways by blocked GEMM: ‖a−b‖² = ‖a‖² + ‖b‖² − 2 a·b.
std::vector<FeatureMatch> PutativeMatches(const PairMatchingOptions& options,
                                          const RowMatrixXf& desc_a, const Eigen::VectorXf& norm_a,
                                          const RowMatrixXf& desc_b,
                                          const Eigen::VectorXf& norm_b) {
  const int na = static_cast<int>(desc_a.rows()), nb = static_cast<int>(desc_b.rows());
  std::vector<Best2> row_best(na), col_best(nb);
  constexpr int kBlock = 1024;  // rows per GEMM block: 1024 × nb floats at a time
  Eigen::MatrixXf dots;
  for (int r0 = 0; r0 < na; r0 += kBlock) {
    const int rows = std::min(kBlock, na - r0);
    dots.noalias() = desc_a.middleRows(r0, rows) * desc_b.transpose();
    for (int r = 0; r < rows; ++r) {
      const int i = r0 + r;
      if (norm_a[i] < kMinSquaredNorm) continue;
      for (int j = 0; j < nb; ++j) {
        if (norm_b[j] < kMinSquaredNorm) continue;
        const float d = std::max(0.0f, norm_a[i] + norm_b[j] - 2.0f * dots(r, j));
        row_best[i].Offer(d, j);
        col_best[j].Offer(d, i);
      }
    }
  }
  const float ratio = static_cast<float>(options.max_ratio);
  const float max_d = static_cast<float>(options.max_descriptor_distance);
  std::vector<FeatureMatch> matches;
  for (int i = 0; i < na; ++i) {
    if (!row_best[i].Passes(ratio, max_d)) continue;
    const int j = row_best[i].index;
    if (options.cross_check && (col_best[j].index != i || !col_best[j].Passes(ratio, max_d))) {
      continue;
    }
    matches.push_back({static_cast<uint32_t>(i), static_cast<uint32_t>(j)});
  }
  return matches;
}

std::vector<Eigen::Vector2d> Normalized(const ImageFeatures& f, const Intrinsics& k) {
  std::vector<Eigen::Vector2d> out(f.size());
  for (size_t i = 0; i < f.size(); ++i) out[i] = NormalizedFromPixel(k, f.xy(i));
  return out;
}

double MeanFocal(const Intrinsics& k) { return 0.5 * (k.fx() + k.fy()); }

// Depths (λa, λb) with λb·x_b ≈ λa·R·x_a + t (least squares); false when the rays are parallel.
bool Depths(const Eigen::Matrix3d& R, const Eigen::Vector3d& t, const Eigen::Vector3d& xa,
            const Eigen::Vector3d& xb, double* la, double* lb) {
  const Eigen::Vector3d u = R * xa;
  // Minimise ‖λa·u − λb·xb + t‖².
  const double uu = u.dot(u), ub = u.dot(xb), bb = xb.dot(xb);
  const double ut = u.dot(t), bt = xb.dot(t);
  const double det = uu * bb - ub * ub;
  if (std::abs(det) < 1e-12 * uu * bb) return false;
  *la = (-ut * bb + ub * bt) / det;
  *lb = (uu * bt - ub * ut) / det;
  return true;
}

double TriangulationAngleDeg(const Eigen::Matrix3d& R, const Eigen::Vector3d& xa,
                             const Eigen::Vector3d& xb) {
  // Both rays in A's axes: from A's centre along xa, from B's centre along Rᵀ·xb.
  const Eigen::Vector3d ra = xa.normalized(), rb = (R.transpose() * xb).normalized();
  return std::acos(std::clamp(ra.dot(rb), -1.0, 1.0)) * 180.0 / std::numbers::pi;
}

struct Model {
  PairModel kind = PairModel::kNone;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();  // essential: x_b ~ R x_a + t
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  Eigen::Matrix3d H = Eigen::Matrix3d::Identity();  // rotation: x_b ~ H x_a
  std::vector<FeatureMatch> inliers;
  double median_angle_deg = 0;
  // Essential: range of the inliers' depths in A (units of the unit baseline).
  double min_depth = 0, max_depth = std::numeric_limits<double>::infinity();
};

// Estimates the essential matrix (with cheirality by recoverPose) and the homography on `matches`,
// and picks the model as described at PairMatchingOptions.
Model Verify(const PairMatchingOptions& options, const std::vector<FeatureMatch>& matches,
             const std::vector<Eigen::Vector2d>& na, const std::vector<Eigen::Vector2d>& nb,
             double threshold_norm) {
  Model model;
  if (matches.size() < 5) return model;
  std::vector<cv::Point2d> pa, pb;
  for (const FeatureMatch& m : matches) {
    pa.emplace_back(na[m.feature_a].x(), na[m.feature_a].y());
    pb.emplace_back(nb[m.feature_b].x(), nb[m.feature_b].y());
  }
  const cv::Mat identity = cv::Mat::eye(3, 3, CV_64F);
  cv::Mat mask_e;
  cv::Mat E = cv::findEssentialMat(pa, pb, identity, cv::RANSAC, options.confidence, threshold_norm,
                                   options.max_ransac_iterations, mask_e);
  std::vector<FeatureMatch> e_inliers;
  std::vector<double> angles;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  if (E.rows >= 3 && E.cols == 3) {
    cv::Mat R_cv, t_cv;
    // Several solutions may be stacked; the first is RANSAC's best.
    cv::recoverPose(E.rowRange(0, 3), pa, pb, identity, R_cv, t_cv, mask_e);
    cv::cv2eigen(R_cv, R);
    cv::cv2eigen(t_cv, t);
    for (size_t k = 0; k < matches.size(); ++k) {
      if (!mask_e.at<uint8_t>(int(k))) continue;
      e_inliers.push_back(matches[k]);
      const Eigen::Vector3d xa = na[matches[k].feature_a].homogeneous();
      const Eigen::Vector3d xb = nb[matches[k].feature_b].homogeneous();
      angles.push_back(TriangulationAngleDeg(R, xa, xb));
    }
  }
  double median_angle = 0;
  if (!angles.empty()) {
    std::nth_element(angles.begin(), angles.begin() + angles.size() / 2, angles.end());
    median_angle = angles[angles.size() / 2];
  }
  std::vector<FeatureMatch> h_inliers;
  Eigen::Matrix3d H = Eigen::Matrix3d::Identity();
  if (matches.size() >= 4) {
    cv::Mat mask_h;
    cv::Mat H_cv = cv::findHomography(pa, pb, cv::RANSAC, threshold_norm, mask_h,
                                      options.max_ransac_iterations, options.confidence);
    if (!H_cv.empty()) {
      cv::cv2eigen(H_cv, H);
      for (size_t k = 0; k < matches.size(); ++k) {
        if (mask_h.at<uint8_t>(int(k))) h_inliers.push_back(matches[k]);
      }
    }
  }
  const double ne = e_inliers.size(), nh = h_inliers.size();
  model.median_angle_deg = median_angle;
  if (nh >= options.min_inliers &&
      (ne < options.min_inliers || (nh >= options.max_h_inlier_ratio * ne &&
                                    median_angle < options.min_triangulation_angle_deg))) {
    model.kind = PairModel::kRotation;
    model.H = H;
    model.inliers = std::move(h_inliers);
  } else if (ne >= 5) {
    model.kind = PairModel::kEssential;
    model.R = R;
    model.t = t;
    std::vector<double> depths;
    for (const FeatureMatch& m : e_inliers) {
      double la, lb;
      if (Depths(R, t, na[m.feature_a].homogeneous(), nb[m.feature_b].homogeneous(), &la, &lb) &&
          la > 0) {
        depths.push_back(la);
      }
    }
    if (depths.size() >= 5) {
      std::sort(depths.begin(), depths.end());
      model.min_depth = depths[depths.size() / 20] / options.guided_depth_factor;
      model.max_depth =
          depths[depths.size() - 1 - depths.size() / 20] * options.guided_depth_factor;
    }
    model.inliers = std::move(e_inliers);
  }
  return model;
}

// All mutual best matches among the feature pairs consistent with `model` (see
// PairMatchingOptions::guided_*).
std::vector<FeatureMatch> GuidedMatches(const PairMatchingOptions& options, const Model& model,
                                        const std::vector<Eigen::Vector2d>& na,
                                        const std::vector<Eigen::Vector2d>& nb, double focal_a,
                                        double focal_b, const RowMatrixXf& desc_a,
                                        const Eigen::VectorXf& norm_a, const RowMatrixXf& desc_b,
                                        const Eigen::VectorXf& norm_b) {
  const int a_count = static_cast<int>(na.size()), b_count = static_cast<int>(nb.size());
  const double thr_a = options.guided_max_error_px / focal_a;
  const double thr_b = options.guided_max_error_px / focal_b;
  std::vector<Best2> row_best(a_count), col_best(b_count);
  auto offer = [&](int i, int j) {
    const float d = std::max(0.0f, norm_a[i] + norm_b[j] - 2.0f * desc_a.row(i).dot(desc_b.row(j)));
    row_best[i].Offer(d, j);
    col_best[j].Offer(d, i);
  };
  if (model.kind == PairModel::kEssential) {
    Eigen::Matrix3d tx;
    tx << 0, -model.t.z(), model.t.y(), model.t.z(), 0, -model.t.x(), -model.t.y(), model.t.x(), 0;
    const Eigen::Matrix3d E = tx * model.R;
    // Epipolar lines, scaled so a dot product is the point-line distance (normalised units).
    std::vector<Eigen::Vector3d> lines_b(a_count), lines_a(b_count);
    for (int i = 0; i < a_count; ++i) {
      const Eigen::Vector3d l = E * na[i].homogeneous();
      lines_b[i] = l / std::max(1e-12, l.head<2>().norm());
    }
    for (int j = 0; j < b_count; ++j) {
      const Eigen::Vector3d l = E.transpose() * nb[j].homogeneous();
      lines_a[j] = l / std::max(1e-12, l.head<2>().norm());
    }
    for (int i = 0; i < a_count; ++i) {
      if (norm_a[i] < kMinSquaredNorm) continue;
      const Eigen::Vector3d xa = na[i].homogeneous();
      for (int j = 0; j < b_count; ++j) {
        const Eigen::Vector3d xb = nb[j].homogeneous();
        if (std::abs(lines_b[i].dot(xb)) > thr_b || std::abs(lines_a[j].dot(xa)) > thr_a) continue;
        if (norm_b[j] < kMinSquaredNorm) continue;
        double la, lb;
        if (!Depths(model.R, model.t, xa, xb, &la, &lb) || la <= 0 || lb <= 0) continue;
        if (la < model.min_depth || la > model.max_depth) continue;
        offer(i, j);
      }
    }
  } else if (model.kind == PairModel::kRotation) {
    const Eigen::Matrix3d H_inv = model.H.inverse();
    std::vector<Eigen::Vector2d> a_in_b(a_count), b_in_a(b_count);
    std::vector<char> a_ok(a_count), b_ok(b_count);
    for (int i = 0; i < a_count; ++i) {
      const Eigen::Vector3d p = model.H * na[i].homogeneous();
      a_ok[i] = p.z() > 1e-9;
      a_in_b[i] = p.hnormalized();
    }
    for (int j = 0; j < b_count; ++j) {
      const Eigen::Vector3d p = H_inv * nb[j].homogeneous();
      b_ok[j] = p.z() > 1e-9;
      b_in_a[j] = p.hnormalized();
    }
    for (int i = 0; i < a_count; ++i) {
      if (!a_ok[i] || norm_a[i] < kMinSquaredNorm) continue;
      for (int j = 0; j < b_count; ++j) {
        if (!b_ok[j] || norm_b[j] < kMinSquaredNorm) continue;
        if ((a_in_b[i] - nb[j]).squaredNorm() > thr_b * thr_b ||
            (b_in_a[j] - na[i]).squaredNorm() > thr_a * thr_a) {
          continue;
        }
        offer(i, j);
      }
    }
  }
  const float ratio = static_cast<float>(options.guided_max_ratio);
  const float max_d = static_cast<float>(options.max_descriptor_distance);
  std::vector<FeatureMatch> matches;
  for (int i = 0; i < a_count; ++i) {
    if (!row_best[i].Passes(ratio, max_d)) continue;
    const int j = row_best[i].index;
    if (col_best[j].index != i || !col_best[j].Passes(ratio, max_d)) continue;
    matches.push_back({static_cast<uint32_t>(i), static_cast<uint32_t>(j)});
  }
  return matches;
}

// Angles (degrees) between a model and the prior: rotation, baseline direction.
std::pair<double, double> PriorErrors(const Model& model, const RelativePosePrior& prior) {
  Eigen::Matrix3d R = model.R;
  if (model.kind == PairModel::kRotation) {
    // A homography between normalised coordinates of a pure rotation is a scaled rotation.
    Eigen::JacobiSVD<Eigen::Matrix3d> svd(model.H, Eigen::ComputeFullU | Eigen::ComputeFullV);
    R = svd.matrixU() * svd.matrixV().transpose();
    if (R.determinant() < 0) R = -R;
  }
  const double rotation_deg = RotationAngleDeg(prior.rotation, R);
  double direction_deg = 0;
  if (model.kind == PairModel::kEssential && prior.translation.norm() > 0) {
    const double c = model.t.normalized().dot(prior.translation.normalized());
    direction_deg = std::acos(std::clamp(c, -1.0, 1.0)) * 180.0 / std::numbers::pi;
  }
  return {rotation_deg, direction_deg};
}

bool AgreesWithPrior(const Model& model, const RelativePosePrior& prior, double* rotation_deg) {
  const auto [r, d] = PriorErrors(model, prior);
  *rotation_deg = r;
  if (r > prior.max_rotation_error_deg) return false;
  return prior.max_direction_error_deg <= 0 || d <= prior.max_direction_error_deg;
}

}  // namespace

PairMatches MatchPair(const PairMatchingOptions& options, const ImageFeatures& features_a,
                      const ImageFeatures& features_b, const Intrinsics& intrinsics_a,
                      const Intrinsics& intrinsics_b, PairMatchReport* report,
                      const RelativePosePrior* prior) {
  PairMatchReport local;
  PairMatchReport& rep = report ? *report : local;
  rep = {};
  PairMatches result;
  if (absl::Status st = options.Check(); !st.ok()) {
    rep.dropped = std::string(st.message());
    return result;
  }
  try {
    Eigen::VectorXf norm_a, norm_b;
    const RowMatrixXf desc_a = UnitDescriptors(features_a, &norm_a);
    const RowMatrixXf desc_b = UnitDescriptors(features_b, &norm_b);
    const std::vector<FeatureMatch> putative =
        PutativeMatches(options, desc_a, norm_a, desc_b, norm_b);
    result.putative = static_cast<uint32_t>(putative.size());
    rep.putative = static_cast<int>(putative.size());
    if (rep.putative < options.min_inliers) {
      rep.dropped = "too few putative matches";
      return result;
    }
    const std::vector<Eigen::Vector2d> na = Normalized(features_a, intrinsics_a);
    const std::vector<Eigen::Vector2d> nb = Normalized(features_b, intrinsics_b);
    const double focal_a = MeanFocal(intrinsics_a), focal_b = MeanFocal(intrinsics_b);
    const double threshold_norm = options.max_error_px / (0.5 * (focal_a + focal_b));

    Model model = Verify(options, putative, na, nb, threshold_norm);
    if (prior && model.kind != PairModel::kNone &&
        !AgreesWithPrior(model, *prior, &rep.rotation_error_deg)) {
      ++rep.rejected_models;
      // Once more without the matches of the rejected model.
      std::vector<FeatureMatch> rest;
      std::vector<FeatureMatch> rejected = model.inliers;
      std::sort(rejected.begin(), rejected.end(), [](const FeatureMatch& x, const FeatureMatch& y) {
        return std::pair(x.feature_a, x.feature_b) < std::pair(y.feature_a, y.feature_b);
      });
      for (const FeatureMatch& m : putative) {
        if (!std::binary_search(rejected.begin(), rejected.end(), m,
                                [](const FeatureMatch& x, const FeatureMatch& y) {
                                  return std::pair(x.feature_a, x.feature_b) <
                                         std::pair(y.feature_a, y.feature_b);
                                })) {
          rest.push_back(m);
        }
      }
      model = Verify(options, rest, na, nb, threshold_norm);
      if (model.kind != PairModel::kNone &&
          !AgreesWithPrior(model, *prior, &rep.rotation_error_deg)) {
        ++rep.rejected_models;
        rep.dropped = "verified model disagrees with the initial orientation";
        return result;
      }
    }
    rep.model = model.kind;
    rep.ransac_inliers = static_cast<int>(model.inliers.size());
    rep.median_triangulation_angle_deg = model.median_angle_deg;
    if (model.kind == PairModel::kNone || rep.ransac_inliers < options.min_inliers) {
      rep.dropped = "too few geometrically verified matches";
      rep.model = PairModel::kNone;
      return result;
    }
    if (rep.ransac_inliers < options.min_inlier_ratio * rep.putative) {
      rep.dropped = "inlier ratio below min_inlier_ratio";
      rep.model = PairModel::kNone;
      return result;
    }
    std::vector<FeatureMatch> final_matches = model.inliers;
    if (options.guided_matching && rep.ransac_inliers >= options.guided_min_inliers) {
      std::vector<FeatureMatch> guided =
          GuidedMatches(options, model, na, nb, focal_a, focal_b, desc_a, norm_a, desc_b, norm_b);
      rep.guided = static_cast<int>(guided.size());
      // Re-estimate on the enlarged set so every returned match fits one refined model; keep the
      // first model's inliers if the re-estimation lost matches (it should not).
      if (guided.size() > final_matches.size()) {
        Model refined = Verify(options, guided, na, nb, threshold_norm);
        double ignored;
        if (refined.kind == model.kind && refined.inliers.size() >= final_matches.size() &&
            (!prior || AgreesWithPrior(refined, *prior, &ignored))) {
          final_matches = std::move(refined.inliers);
        }
      }
    }
    if (static_cast<int>(final_matches.size()) < options.min_inliers) {
      rep.dropped = "too few geometrically verified matches";
      rep.model = PairModel::kNone;
      return result;
    }
    std::sort(final_matches.begin(), final_matches.end(),
              [](const FeatureMatch& x, const FeatureMatch& y) {
                return std::pair(x.feature_a, x.feature_b) < std::pair(y.feature_a, y.feature_b);
              });
    result.matches = std::move(final_matches);
  } catch (const cv::Exception& e) {
    rep.dropped = std::string("OpenCV: ") + e.what();
    rep.model = PairModel::kNone;
    result.matches.clear();
  }
  return result;
}

double EpipolarErrorPx(const Intrinsics& intrinsics_a, const Intrinsics& intrinsics_b,
                       const Eigen::Matrix3d& R, const Eigen::Vector3d& t,
                       const Eigen::Vector2d& pixel_a, const Eigen::Vector2d& pixel_b) {
  Eigen::Matrix3d tx;
  tx << 0, -t.z(), t.y(), t.z(), 0, -t.x(), -t.y(), t.x(), 0;
  const Eigen::Matrix3d E = tx * R;
  const Eigen::Vector3d xa = NormalizedFromPixel(intrinsics_a, pixel_a).homogeneous();
  const Eigen::Vector3d xb = NormalizedFromPixel(intrinsics_b, pixel_b).homogeneous();
  const Eigen::Vector3d lb = E * xa, la = E.transpose() * xb;
  const double db = std::abs(lb.dot(xb)) / std::max(1e-15, lb.head<2>().norm());
  const double da = std::abs(la.dot(xa)) / std::max(1e-15, la.head<2>().norm());
  return std::max(db * MeanFocal(intrinsics_b), da * MeanFocal(intrinsics_a));
}

}  // namespace citymesh::sfm
