#include "worker/dense/stereo/sweep.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>

#include "absl/strings/str_cat.h"
#include "opencv2/calib3d.hpp"
#include "opencv2/imgproc.hpp"

namespace citymesh::dense {
namespace {

double Percentile(std::vector<double> v, double q) {
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

// The view's image and usable mask resampled onto an undistorted pinhole grid.
void Undistort(const StereoView& view, const cv::Mat& image, const cv::Mat& mask,
               const PinholeGrid& grid, cv::Mat* out, cv::Mat* usable) {
  cv::Mat mx, my;
  UndistortMaps(view, grid, &mx, &my);
  cv::remap(image, *out, mx, my, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  cv::Mat ok = mask.empty() ? cv::Mat(image.size(), CV_8U, cv::Scalar(255)) : (mask == 255);
  cv::remap(ok, *usable, mx, my, cv::INTER_NEAREST, cv::BORDER_CONSTANT, cv::Scalar(0));
  *usable = *usable == 255;
}

}  // namespace

absl::Status SweepOptions::Check() const {
  if (min_labels < 8 || min_labels % 8 != 0) {
    return absl::InvalidArgumentError("min_labels: must be a multiple of 8, >= 8");
  }
  if (max_labels < min_labels || max_labels % 8 != 0 || max_labels > 1016) {
    return absl::InvalidArgumentError("max_labels: must be a multiple of 8 in [min_labels, 1016]");
  }
  if (!(label_step_px > 0.05 && label_step_px <= 8)) {
    return absl::InvalidArgumentError("label_step_px: must be in (0.05, 8]");
  }
  if (!(depth_margin >= 0 && depth_margin < 0.9)) {
    return absl::InvalidArgumentError("depth_margin: must be in [0, 0.9)");
  }
  if (min_points < 1) return absl::InvalidArgumentError("min_points: must be >= 1");
  if (!(max_sigma_gsd > 0)) {
    return absl::InvalidArgumentError("max_sigma_gsd: must be > 0");
  }
  if (!(max_sweep_bytes >= 1e6)) {
    return absl::InvalidArgumentError("max_sweep_bytes: must be >= 1e6");
  }
  return absl::OkStatus();
}

absl::StatusOr<PairDepth> SweepPair(const SweepOptions& options, const SgmOptions& sgm,
                                    const StereoView& ref, const cv::Mat& ref_image,
                                    const cv::Mat& ref_mask, const StereoView& src,
                                    const cv::Mat& src_image, const cv::Mat& src_mask,
                                    const PinholeGrid& grid,
                                    const std::vector<Eigen::Vector3d>& points_world) {
  const auto start = std::chrono::steady_clock::now();
  if (absl::Status st = options.Check(); !st.ok()) return st;
  if (absl::Status st = sgm.Check(); !st.ok()) return st;
  if (ref_image.empty() || ref_image.type() != CV_8UC1 || src_image.empty() ||
      src_image.type() != CV_8UC1) {
    return absl::InvalidArgumentError("ref_image and src_image must be 8-bit grey");
  }
  const int w = grid.width, h = grid.height;
  if (w < sgm.census_width || h < sgm.census_height) {
    return absl::InvalidArgumentError("grid is smaller than the census window");
  }

  // --- depth range from the sparse points inside the reference grid ---
  const Eigen::Matrix3d ref_rot = ref.pose.world_from_cam.transpose();
  std::vector<double> depths;
  for (const Eigen::Vector3d& x : points_world) {
    const Eigen::Vector3d c = ref_rot * (x - ref.pose.center);
    if (c.z() <= 1e-6) continue;
    const double u = grid.fx * c.x() / c.z() + grid.cx, v = grid.fy * c.y() / c.z() + grid.cy;
    if (u < 0 || v < 0 || u >= w || v >= h) continue;
    depths.push_back(c.z());
  }
  if (static_cast<int>(depths.size()) < options.min_points) {
    return absl::FailedPreconditionError(
        absl::StrCat("only ", depths.size(), " sparse points inside the reference view"));
  }
  const double z_lo = Percentile(depths, 0.02), z_hi = Percentile(depths, 0.98);
  const double q_hi = (1.0 + options.depth_margin) / z_lo;  // nearest
  const double q_lo = (1.0 - options.depth_margin) / z_hi;  // farthest

  // --- relative geometry: source pixel p ~ a(x) + q · b with q = 1 / z_ref ---
  const PinholeGrid src_grid = PinholeGridOf(src.intrinsics, 1.0);
  Eigen::Matrix3d ks;
  ks << src_grid.fx, 0, src_grid.cx, 0, src_grid.fy, src_grid.cy, 0, 0, 1;
  const Eigen::Matrix3d src_from_ref =
      src.pose.world_from_cam.transpose() * ref.pose.world_from_cam;
  const Eigen::Vector3d t =
      src.pose.world_from_cam.transpose() * (ref.pose.center - src.pose.center);
  const Eigen::Matrix3d a_mat = ks * src_from_ref;
  const Eigen::Vector3d b = ks * t;
  const double baseline = t.norm();
  if (baseline < 1e-9) return absl::FailedPreconditionError("zero baseline");
  auto ray_a = [&](double j, double i) {
    return Eigen::Vector3d(
        a_mat * Eigen::Vector3d((j + 0.5 - grid.cx) / grid.fx, (i + 0.5 - grid.cy) / grid.fy, 1.0));
  };

  // --- number of labels: largest source motion over the inverse-depth range ---
  double motion = 0;
  const double sw = src_grid.width, sh = src_grid.height;
  for (int gi = 0; gi <= 8; ++gi) {
    for (int gj = 0; gj <= 8; ++gj) {
      const Eigen::Vector3d a = ray_a(gj * (w - 1) / 8.0, gi * (h - 1) / 8.0);
      constexpr int kSteps = 64;
      bool have = false;
      Eigen::Vector2d last;
      for (int s = 0; s <= kSteps; ++s) {
        const double q = q_lo + (q_hi - q_lo) * s / kSteps;
        const Eigen::Vector3d p = a + q * b;
        if (p.z() <= 1e-9) {
          have = false;
          continue;
        }
        const Eigen::Vector2d uv(p.x() / p.z(), p.y() / p.z());
        const bool inside = uv.x() > -sw && uv.x() < 2 * sw && uv.y() > -sh && uv.y() < 2 * sh;
        if (have && inside) motion = std::max(motion, (uv - last).norm() * kSteps);
        have = inside;
        last = uv;
      }
    }
  }
  // motion·… is the motion per unit of the normalised range at the steepest step.
  int labels = static_cast<int>(std::ceil(motion / options.label_step_px));
  labels = (labels + 7) / 8 * 8;
  labels = std::clamp(labels, options.min_labels, options.max_labels);
  const double per_label_bytes = 3.0 * w * h;
  const int memory_cap = static_cast<int>(options.max_sweep_bytes / per_label_bytes) / 8 * 8;
  if (memory_cap < options.min_labels) {
    return absl::ResourceExhaustedError(absl::StrCat(
        "sweep volume of ", w, "x", h, "x", options.min_labels, " exceeds max_sweep_bytes"));
  }
  labels = std::min(labels, memory_cap);
  const double dq = (q_hi - q_lo) / (labels - 1);

  // --- images on undistorted grids, census ---
  cv::Mat ref_u, ref_ok, src_u, src_ok;
  Undistort(ref, ref_image, ref_mask, grid, &ref_u, &ref_ok);
  Undistort(src, src_image, src_mask, src_grid, &src_u, &src_ok);
  cv::Mat ref_f = ref_u, src_f = src_u;
  if (sgm.prefilter_sigma_px > 0) {
    cv::GaussianBlur(ref_u, ref_f, cv::Size(), sgm.prefilter_sigma_px);
    cv::GaussianBlur(src_u, src_f, cv::Size(), sgm.prefilter_sigma_px);
  }
  const cv::Mat census_r = CensusTransform(ref_f, sgm.census_width, sgm.census_height);
  const cv::Mat census_s = CensusTransform(src_f, sgm.census_width, sgm.census_height);
  const int max_cost = std::min(255, sgm.census_width * sgm.census_height - 1);
  const int sw_i = src_grid.width, sh_i = src_grid.height;

  // Source pixel index (row-major) of (ref pixel, label), −1 when behind, outside or masked.
  auto source_index = [&](const Eigen::Vector3d& a, int l) -> int {
    const Eigen::Vector3d p = a + (q_lo + l * dq) * b;
    if (p.z() <= 1e-9) return -1;
    const double u = p.x() / p.z(), v = p.y() / p.z();
    if (!(u >= 0 && v >= 0 && u < sw_i && v < sh_i)) return -1;
    const int c = static_cast<int>(u), r = static_cast<int>(v);
    if (!src_ok.at<uint8_t>(r, c)) return -1;
    return r * sw_i + c;
  };

  std::vector<uint8_t> cost(size_t(w) * h * labels);
  cv::parallel_for_(cv::Range(0, h), [&](const cv::Range& range) {
    for (int i = range.start; i < range.end; ++i) {
      const uint64_t* cr = census_r.ptr<uint64_t>(i);
      const uint64_t* cs = census_s.ptr<uint64_t>(0);
      for (int j = 0; j < w; ++j) {
        uint8_t* c = cost.data() + (size_t(i) * w + j) * labels;
        const Eigen::Vector3d a = ray_a(j, i);
        for (int l = 0; l < labels; ++l) {
          const int s = source_index(a, l);
          c[l] = s < 0 ? static_cast<uint8_t>(max_cost)
                       : static_cast<uint8_t>(__builtin_popcountll(cr[j] ^ cs[s]));
        }
      }
    }
  });

  const std::vector<uint16_t> sum = AggregateSgmCost(sgm, ref_u, cost.data(), labels);
  std::vector<uint8_t>().swap(cost);

  // --- winners ---
  cv::Mat label(h, w, CV_32F, cv::Scalar(-1));
  cv::Mat sigma_label(h, w, CV_32F, cv::Scalar(0));
  cv::Mat best_label(h, w, CV_32S, cv::Scalar(-1));
  cv::parallel_for_(cv::Range(0, h), [&](const cv::Range& range) {
    for (int i = range.start; i < range.end; ++i) {
      for (int j = 0; j < w; ++j) {
        if (!ref_ok.at<uint8_t>(i, j)) continue;
        const uint16_t* s = sum.data() + (size_t(i) * w + j) * labels;
        int best = 0;
        for (int l = 1; l < labels; ++l) {
          if (s[l] < s[best]) best = l;
        }
        if (best == 0 || best == labels - 1) continue;
        if (source_index(ray_a(j, i), best) < 0) continue;
        uint16_t second = 0xFFFF;
        for (int l = 0; l < best - 1; ++l) second = std::min(second, s[l]);
        for (int l = best + 2; l < labels; ++l) second = std::min(second, s[l]);
        if (second < s[best] * (1.0 + sgm.uniqueness_ratio)) continue;
        const int ca = s[best - 1], cb = s[best], cc = s[best + 1];
        const int rise = std::max(ca, cc) - cb;
        const double offset = rise > 0 ? 0.5 * (ca - cc) / rise : 0.0;
        const double per_path = std::max(1.0, double(ca + cc - 2 * cb) / sgm.num_paths);
        best_label.at<int>(i, j) = best;
        label.at<float>(i, j) = static_cast<float>(best + offset);
        sigma_label.at<float>(i, j) =
            static_cast<float>(std::max(sgm.sigma_floor_px, sgm.sigma_scale / std::sqrt(per_path)));
      }
    }
  });

  // --- reverse check: the source pixel's own winner over the reference pixels projecting on it
  if (options.reverse_max_diff_labels >= 0) {
    std::vector<uint32_t> source_best(size_t(sw_i) * sh_i, 0xFFFFFFFFu);
    for (int i = 0; i < h; ++i) {
      for (int j = 0; j < w; ++j) {
        if (!ref_ok.at<uint8_t>(i, j)) continue;
        const uint16_t* s = sum.data() + (size_t(i) * w + j) * labels;
        const Eigen::Vector3d a = ray_a(j, i);
        for (int l = 0; l < labels; ++l) {
          const int k = source_index(a, l);
          if (k < 0) continue;
          source_best[k] = std::min(source_best[k], (uint32_t(s[l]) << 10) | uint32_t(l));
        }
      }
    }
    for (int i = 0; i < h; ++i) {
      for (int j = 0; j < w; ++j) {
        const int best = best_label.at<int>(i, j);
        if (best < 0) continue;
        const int k = source_index(ray_a(j, i), best);
        const int other = k < 0 || source_best[k] == 0xFFFFFFFFu
                              ? -1000
                              : static_cast<int>(source_best[k] & 1023u);
        if (std::abs(other - best) > options.reverse_max_diff_labels) {
          label.at<float>(i, j) = -1;
        }
      }
    }
  }

  if (sgm.speckle_window_px > 0) {
    cv::Mat l16(h, w, CV_16S);
    for (int i = 0; i < h; ++i) {
      for (int j = 0; j < w; ++j) {
        const float l = label.at<float>(i, j);
        l16.at<int16_t>(i, j) = l < 0 ? int16_t(-16) : static_cast<int16_t>(std::lround(l * 16));
      }
    }
    cv::filterSpeckles(l16, -16, sgm.speckle_window_px, sgm.speckle_range_px * 16);
    for (int i = 0; i < h; ++i) {
      for (int j = 0; j < w; ++j) {
        if (l16.at<int16_t>(i, j) < 0) label.at<float>(i, j) = -1;
      }
    }
  }

  PairDepth out;
  out.baseline_m = baseline;
  out.num_disparities = labels;
  out.depth = cv::Mat(h, w, CV_32F, cv::Scalar(0));
  out.sigma = cv::Mat(h, w, CV_32F, cv::Scalar(0));
  out.disparity_sigma_px = cv::Mat(h, w, CV_32F, cv::Scalar(0));
  int usable = 0, valid = 0;
  for (int i = 0; i < h; ++i) {
    for (int j = 0; j < w; ++j) {
      if (!ref_ok.at<uint8_t>(i, j)) continue;
      ++usable;
      const float l = label.at<float>(i, j);
      if (l < 0) continue;
      const double q = q_lo + l * dq;
      if (q <= 0) continue;
      const double z = 1.0 / q;
      // Source motion per label at this pixel (pixels), from the neighbouring labels.
      const Eigen::Vector3d a = ray_a(j, i);
      const int lb = std::clamp(static_cast<int>(std::lround(l)), 1, labels - 2);
      const Eigen::Vector3d p0 = a + (q_lo + (lb - 1) * dq) * b,
                            p1 = a + (q_lo + (lb + 1) * dq) * b;
      if (p0.z() <= 1e-9 || p1.z() <= 1e-9) continue;
      const double motion_px =
          0.5 * std::hypot(p1.x() / p1.z() - p0.x() / p0.z(), p1.y() / p1.z() - p0.y() / p0.z());
      const double sl = std::max<double>(sigma_label.at<float>(i, j),
                                         sgm.sigma_floor_px / std::max(motion_px, 1e-6));
      if (z * dq * sl * grid.fx > options.max_sigma_gsd) continue;  // σ_z / (z / f)
      out.depth.at<float>(i, j) = static_cast<float>(z);
      out.sigma.at<float>(i, j) = static_cast<float>(z * z * dq * sl);
      out.disparity_sigma_px.at<float>(i, j) = static_cast<float>(sl);
      ++valid;
    }
  }
  out.valid_fraction = usable > 0 ? double(valid) / usable : 0.0;
  out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return out;
}

}  // namespace citymesh::dense
