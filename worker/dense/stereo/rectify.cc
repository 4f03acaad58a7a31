#include "worker/dense/stereo/rectify.h"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "opencv2/imgproc.hpp"

namespace citymesh::dense {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Distorted pixel (block convention) of a ray in camera axes; false behind the camera.
bool ProjectRay(const sfm::Intrinsics& k, const Eigen::Vector3d& ray, double* u, double* v) {
  if (ray.z() <= 1e-9) return false;
  double uv[2];
  sfm::ProjectCamPoint(k.params, ray.data(), uv);
  *u = uv[0];
  *v = uv[1];
  return std::isfinite(uv[0]) && std::isfinite(uv[1]);
}

// Remap table of a rectified (or undistorted) pinhole image into a distorted camera image:
// rectified pixel (j, i) has the ray cam_from_out · ((j + 0.5 − cx) / fx, (i + 0.5 − cy) / fy, 1).
void BuildMaps(const sfm::Intrinsics& k, const Eigen::Matrix3d& cam_from_out, cv::Size size,
               double fx, double fy, double cx, double cy, cv::Mat* map_x, cv::Mat* map_y) {
  map_x->create(size, CV_32F);
  map_y->create(size, CV_32F);
  // Rays far outside the distorted image can fold back inside through the distortion
  // polynomial; accept only those whose normalised radius stays within the image's.
  const double max_r2 = [&] {
    const double xs[2] = {(0 - k.cx()) / k.fx(), (k.width - k.cx()) / k.fx()};
    const double ys[2] = {(0 - k.cy()) / k.fy(), (k.height - k.cy()) / k.fy()};
    double m = 0;
    for (double x : xs) {
      for (double y : ys) m = std::max(m, x * x + y * y);
    }
    return 1.5 * m + 0.01;
  }();
  cv::parallel_for_(cv::Range(0, size.height), [&](const cv::Range& range) {
    for (int i = range.start; i < range.end; ++i) {
      float* mx = map_x->ptr<float>(i);
      float* my = map_y->ptr<float>(i);
      for (int j = 0; j < size.width; ++j) {
        const Eigen::Vector3d ray =
            cam_from_out * Eigen::Vector3d((j + 0.5 - cx) / fx, (i + 0.5 - cy) / fy, 1.0);
        double u, v;
        if (ray.z() <= 1e-6 ||
            (ray.x() * ray.x() + ray.y() * ray.y()) / (ray.z() * ray.z()) > max_r2 ||
            !ProjectRay(k, ray, &u, &v)) {
          mx[j] = my[j] = -1e6f;  // outside: BORDER_CONSTANT gives 0
          continue;
        }
        mx[j] = static_cast<float>(u - 0.5);
        my[j] = static_cast<float>(v - 0.5);
      }
    }
  });
}

cv::Mat Usable(const cv::Mat& mask, cv::Size size) {
  if (mask.empty()) return cv::Mat(size, CV_8U, cv::Scalar(255));
  cv::Mat out = mask == 255;
  return out;
}

double Percentile(std::vector<double> v, double q) {
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

}  // namespace

sfm::Intrinsics ScaleIntrinsics(const sfm::Intrinsics& intrinsics, double scale) {
  sfm::Intrinsics out = intrinsics;
  out.width = std::max(1, static_cast<int>(std::lround(intrinsics.width * scale)));
  out.height = std::max(1, static_cast<int>(std::lround(intrinsics.height * scale)));
  const double sx = double(out.width) / intrinsics.width;
  const double sy = double(out.height) / intrinsics.height;
  out.params[0] *= sx;
  out.params[1] *= sy;
  out.params[2] *= sx;
  out.params[3] *= sy;
  return out;
}

PinholeGrid PinholeGridOf(const sfm::Intrinsics& intrinsics, double scale) {
  const sfm::Intrinsics k = ScaleIntrinsics(intrinsics, scale);
  return {k.width, k.height, k.fx(), k.fy(), k.cx(), k.cy()};
}

void UndistortMaps(const StereoView& view, const PinholeGrid& grid, cv::Mat* map_x,
                   cv::Mat* map_y) {
  BuildMaps(view.intrinsics, Eigen::Matrix3d::Identity(), cv::Size(grid.width, grid.height),
            grid.fx, grid.fy, grid.cx, grid.cy, map_x, map_y);
}

absl::Status RectifyOptions::Check() const {
  if (max_disparities < 16 || max_disparities > 1024) {
    return absl::InvalidArgumentError("max_disparities: must be in [16, 1024]");
  }
  if (!(disparity_margin >= 0 && disparity_margin <= 2)) {
    return absl::InvalidArgumentError("disparity_margin: must be in [0, 2]");
  }
  if (min_points < 1) return absl::InvalidArgumentError("min_points: must be >= 1");
  if (!(min_baseline_view_angle_deg >= 0 && min_baseline_view_angle_deg < 90)) {
    return absl::InvalidArgumentError("min_baseline_view_angle_deg: must be in [0, 90)");
  }
  if (!(max_area_factor >= 1)) return absl::InvalidArgumentError("max_area_factor: must be >= 1");
  if (ground_search_px < 8 || ground_search_px > 128) {
    return absl::InvalidArgumentError("ground_search_px: must be in 8..128");
  }
  if (!(max_rectified_half_fov_deg > 10 && max_rectified_half_fov_deg < 85)) {
    return absl::InvalidArgumentError("max_rectified_half_fov_deg: must be in (10, 85)");
  }
  if (!(max_sgm_bytes >= 1e6)) return absl::InvalidArgumentError("max_sgm_bytes: must be >= 1e6");
  return absl::OkStatus();
}

absl::StatusOr<Rectification> ComputeRectification(
    const RectifyOptions& options, const StereoView& ref, const StereoView& src,
    const PinholeGrid& grid, const std::vector<Eigen::Vector3d>& points_world) {
  if (absl::Status st = options.Check(); !st.ok()) return st;
  if (grid.width <= 0 || grid.height <= 0 || !(grid.fx > 0) || !(grid.fy > 0)) {
    return absl::InvalidArgumentError("grid: needs a positive size and focal length");
  }
  const Eigen::Vector3d baseline = src.pose.center - ref.pose.center;
  const double b = baseline.norm();
  if (!(b > 1e-9)) return absl::FailedPreconditionError("the two views share one centre");
  const Eigen::Vector3d e1 = baseline / b;
  const Eigen::Vector3d ref_dir = ref.pose.ViewDirection();
  const double view_angle = std::acos(std::min(1.0, std::abs(ref_dir.dot(e1)))) * 180 / kPi;
  if (view_angle < options.min_baseline_view_angle_deg) {
    return absl::FailedPreconditionError(absl::StrCat("baseline is ", view_angle,
                                                      " deg from the viewing direction (< ",
                                                      options.min_baseline_view_angle_deg, ")"));
  }
  Eigen::Vector3d z = (ref_dir + src.pose.ViewDirection()).normalized();
  z = z - z.dot(e1) * e1;
  if (z.norm() < 1e-6) z = ref_dir - ref_dir.dot(e1) * e1;
  const Eigen::Vector3d e3 = z.normalized();
  const Eigen::Vector3d e2 = e3.cross(e1);
  Eigen::Matrix3d world_from_rect;
  world_from_rect << e1, e2, e3;
  Rectification rect;
  rect.rect_from_ref = world_from_rect.transpose() * ref.pose.world_from_cam;
  rect.rect_from_src = world_from_rect.transpose() * src.pose.world_from_cam;
  rect.f = 0.5 * (grid.fx + grid.fy);
  rect.baseline_m = b;

  // Output window in normalised rectified coordinates (a, b) = (x/z, y/z): the grid's border
  // mapped into the rectified plane, cropped to |a|, |b| ≤ tan(max_rectified_half_fov_deg).
  // Oblique views (baseline 30-60° from the viewing direction, e.g. the front-right camera of a
  // moving MMS) reach the rectified plane's horizon; the crop keeps the part of the reference
  // that rectifies well and leaves the rest to other neighbours.
  const double t_max = std::tan(options.max_rectified_half_fov_deg * kPi / 180);
  double amin = 1e300, amax = -1e300, bmin = 1e300, bmax = -1e300;
  auto include = [&](const Eigen::Vector3d& r) {
    double a, bb;
    if (r.z() > 1e-3 * r.norm()) {
      a = std::clamp(r.x() / r.z(), -t_max, t_max);
      bb = std::clamp(r.y() / r.z(), -t_max, t_max);
    } else {  // beyond the horizon: towards the window's border in the ray's direction
      const double m = std::max({std::abs(r.x()), std::abs(r.y()), 1e-12});
      a = r.x() / m * t_max;
      bb = r.y() / m * t_max;
    }
    amin = std::min(amin, a);
    amax = std::max(amax, a);
    bmin = std::min(bmin, bb);
    bmax = std::max(bmax, bb);
  };
  auto grid_ray = [&](double u, double v) {
    return Eigen::Vector3d(rect.rect_from_ref *
                           Eigen::Vector3d((u - grid.cx) / grid.fx, (v - grid.cy) / grid.fy, 1.0));
  };
  const int steps = 64;
  for (int s = 0; s <= steps; ++s) {
    const double t = double(s) / steps;
    include(grid_ray(t * grid.width, 0));
    include(grid_ray(t * grid.width, grid.height));
    include(grid_ray(0, t * grid.height));
    include(grid_ray(grid.width, t * grid.height));
  }
  // Bound the pixel count (memory) by shrinking the window around the grid's centre ray.
  const double limit = options.max_area_factor * grid.width * grid.height;
  const double area = rect.f * rect.f * (amax - amin) * (bmax - bmin);
  if (area > limit) {
    const Eigen::Vector3d c = grid_ray(grid.width / 2.0, grid.height / 2.0);
    double a0 = 0, b0 = 0;
    if (c.z() > 1e-3) {
      a0 = std::clamp(c.x() / c.z(), amin, amax);
      b0 = std::clamp(c.y() / c.z(), bmin, bmax);
    }
    const double k = std::sqrt(limit / area);
    amin = a0 - k * (a0 - amin);
    amax = a0 + k * (amax - a0);
    bmin = b0 - k * (b0 - bmin);
    bmax = b0 + k * (bmax - b0);
  }
  rect.size = cv::Size(std::max(1, static_cast<int>(std::ceil(rect.f * (amax - amin)))),
                       std::max(1, static_cast<int>(std::ceil(rect.f * (bmax - bmin)))));
  rect.cx_ref = -rect.f * amin;
  rect.cy = -rect.f * bmin;

  // Disparity range from the sparse points in front of both rectified cameras.
  std::vector<double> disparities;
  for (const Eigen::Vector3d& x : points_world) {
    const Eigen::Vector3d p = world_from_rect.transpose() * (x - ref.pose.center);
    if (p.z() <= 1e-6 || src.pose.CamFromWorld(x).z() <= 1e-6 ||
        ref.pose.CamFromWorld(x).z() <= 1e-6) {
      continue;
    }
    // Only points inside the (cropped) window set the range.
    const double a = p.x() / p.z(), bb = p.y() / p.z();
    if (a < amin || a > amax || bb < bmin || bb > bmax) continue;
    disparities.push_back(rect.f * b / p.z());
  }
  if (static_cast<int>(disparities.size()) < options.min_points) {
    return absl::FailedPreconditionError(absl::StrCat("only ", disparities.size(),
                                                      " sparse points in front of both views (< ",
                                                      options.min_points, ")"));
  }
  const double d_lo = Percentile(disparities, 0.02), d_hi = Percentile(disparities, 0.98);
  const double lo = std::max(0.0, d_lo * (1 - options.disparity_margin) - 8);
  const double hi = d_hi * (1 + options.disparity_margin) + 8;
  rect.min_disparity_px = static_cast<int>(std::floor(lo));
  int num = static_cast<int>(std::ceil(hi - rect.min_disparity_px)) + 1;
  num = (num + 7) / 8 * 8;
  if (num > options.max_disparities) {
    // Keep the part of the range around the median point.
    rect.range_clamped = true;
    const double median = Percentile(disparities, 0.5);
    rect.min_disparity_px = std::max(0, static_cast<int>(median) - options.max_disparities / 2);
    num = options.max_disparities;
  }
  rect.num_disparities = num;
  const double sgm_bytes = 3.0 * rect.size.area() * num;
  if (sgm_bytes > options.max_sgm_bytes) {
    return absl::ResourceExhaustedError(absl::StrCat(
        "SGM would need ", static_cast<long>(sgm_bytes / 1e6), " MB (", rect.size.width, "x",
        rect.size.height, "x", num, " disparities) > max_sgm_bytes"));
  }
  rect.cx_src = rect.cx_ref + rect.min_disparity_px;

  BuildMaps(ref.intrinsics, rect.rect_from_ref.transpose(), rect.size, rect.f, rect.f, rect.cx_ref,
            rect.cy, &rect.ref_map_x, &rect.ref_map_y);
  BuildMaps(src.intrinsics, rect.rect_from_src.transpose(), rect.size, rect.f, rect.f, rect.cx_src,
            rect.cy, &rect.src_map_x, &rect.src_map_y);
  return rect;
}

namespace {

// The ground pass of MatchPair (RectifyOptions::ground_search_px). In SGM coordinates (the
// first pass's disparities d, rectified source x = x_ref − d), the plane's disparity at a
// reference pixel is g(x, y). The source is resampled so that S'(x, y) = S(x − g(x, y) + h, y),
// h = ground_search_px, and SGM searches d' ∈ [0, 2h) on (reference, S'): a pixel on the plane
// matches at d' = h wherever its row is. The match x − d' in S' is x − d' − g(x − d') + h in S,
// so d = d' + g(x − d') − h. Pixels the first pass left invalid take the ground pass's
// disparity; `from_ground` marks them.
absl::Status GroundPass(const RectifyOptions& options, const SgmOptions& first,
                        const Rectification& rect, const StereoView& ref, const StereoView& src,
                        const cv::Mat& src_image, const cv::Mat& src_mask,
                        const cv::Mat& ref_rect, const cv::Mat& ref_ok,
                        const Eigen::Vector4d& plane, cv::Mat* disp, cv::Mat* sig,
                        cv::Mat* from_ground) {
  const int w = rect.size.width, h = rect.size.height, half = options.ground_search_px;
  const Eigen::Matrix3d world_from_rect =
      ref.pose.world_from_cam * rect.rect_from_ref.transpose();
  const Eigen::Vector3d n = plane.head<3>();
  const double side = n.dot(ref.pose.center) + plane[3];  // the camera's signed height
  const double fb = rect.f * rect.baseline_m;
  cv::Mat g(h, w, CV_32F, cv::Scalar(-1e9f));  // plane disparity; −1e9 = the ray misses it
  cv::Mat map_x(h, w, CV_32F), map_y(h, w, CV_32F);
  cv::Mat ok = ref_ok.clone();
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const Eigen::Vector3d ray = world_from_rect * Eigen::Vector3d((x + 0.5 - rect.cx_ref) / rect.f,
                                                                    (y + 0.5 - rect.cy) / rect.f, 1);
      const double t = -side / n.dot(ray);  // rectified depth: the ray's z is 1
      map_y.at<float>(y, x) = static_cast<float>(y);
      // Only the plane in front, and not so far that its disparity is below one pixel.
      if (!(t > 0) || fb / t < 1) {
        map_x.at<float>(y, x) = -1;
        ok.at<uint8_t>(y, x) = 0;
        continue;
      }
      const double d = fb / t - rect.min_disparity_px;
      g.at<float>(y, x) = static_cast<float>(d);
      map_x.at<float>(y, x) = static_cast<float>(x - d + half);
    }
  }
  // S' through the composed maps (source image → rectified source → warped), one resampling.
  cv::Mat warp_x, warp_y, src_warped, src_ok;
  cv::remap(rect.src_map_x, warp_x, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT,
            cv::Scalar(-1));
  cv::remap(rect.src_map_y, warp_y, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT,
            cv::Scalar(-1));
  cv::remap(src_image, src_warped, warp_x, warp_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT,
            cv::Scalar(0));
  cv::remap(Usable(src_mask, src_image.size()), src_ok, warp_x, warp_y, cv::INTER_LINEAR,
            cv::BORDER_CONSTANT, cv::Scalar(0));
  src_ok = src_ok == 255;
  SgmOptions sgm = first;
  sgm.min_disparity_px = 0;
  sgm.num_disparities = 2 * half;
  absl::StatusOr<SgmResult> second = ComputeSgm(sgm, ref_rect, src_warped, ok, src_ok);
  if (!second.ok()) return second.status();
  for (int y = 0; y < h; ++y) {
    const float* gr = g.ptr<float>(y);
    for (int x = 0; x < w; ++x) {
      if (disp->at<float>(y, x) >= 0) continue;  // the first pass has it
      const float dp = second->disparity.at<float>(y, x);
      if (dp < 0) continue;
      // g at the matched position x − d' (linear between its neighbours), and its slope.
      const float xs = static_cast<float>(x) - dp;
      const int x0 = static_cast<int>(std::floor(xs));
      if (x0 < 1 || x0 + 1 >= w || gr[x0] < -1e8f || gr[x0 + 1] < -1e8f || gr[x0 - 1] < -1e8f) {
        continue;
      }
      const float a = xs - x0;
      const float gx = (1 - a) * gr[x0] + a * gr[x0 + 1];
      const float slope = gr[x0 + 1] - gr[x0];
      const float d = dp + gx - half;
      if (!(d >= 0)) continue;
      disp->at<float>(y, x) = d;
      sig->at<float>(y, x) = second->sigma_px.at<float>(y, x) * std::abs(1 - slope);
      from_ground->at<uint8_t>(y, x) = 1;
    }
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<PairDepth> MatchPair(const RectifyOptions& rectify_options,
                                    const SgmOptions& sgm_options, const StereoView& ref,
                                    const cv::Mat& ref_image, const cv::Mat& ref_mask,
                                    const StereoView& src, const cv::Mat& src_image,
                                    const cv::Mat& src_mask, const PinholeGrid& grid,
                                    const std::vector<Eigen::Vector3d>& points_world,
                                    const std::optional<Eigen::Vector4d>& ground_plane) {
  const auto start = std::chrono::steady_clock::now();
  for (const auto& [view, image, mask, name] :
       {std::tuple{&ref, &ref_image, &ref_mask, "reference"},
        std::tuple{&src, &src_image, &src_mask, "source"}}) {
    if (image->empty() || image->type() != CV_8UC1 || image->cols != view->intrinsics.width ||
        image->rows != view->intrinsics.height) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " image must be 8-bit grey of the intrinsics' size ",
                       view->intrinsics.width, "x", view->intrinsics.height));
    }
    if (!mask->empty() && (mask->type() != CV_8UC1 || mask->size() != image->size())) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " mask must be 8-bit single channel of the image size"));
    }
  }
  absl::StatusOr<Rectification> rect =
      ComputeRectification(rectify_options, ref, src, grid, points_world);
  if (!rect.ok()) return rect.status();

  cv::Mat ref_rect, src_rect, ref_ok, src_ok;
  cv::remap(ref_image, ref_rect, rect->ref_map_x, rect->ref_map_y, cv::INTER_LINEAR,
            cv::BORDER_CONSTANT, cv::Scalar(0));
  cv::remap(src_image, src_rect, rect->src_map_x, rect->src_map_y, cv::INTER_LINEAR,
            cv::BORDER_CONSTANT, cv::Scalar(0));
  // Masks: a rectified pixel is usable only when every source pixel of its bilinear footprint
  // is (linear remap of 0/255, kept where it stays 255), so masked pixels never leak in.
  cv::remap(Usable(ref_mask, ref_image.size()), ref_ok, rect->ref_map_x, rect->ref_map_y,
            cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  cv::remap(Usable(src_mask, src_image.size()), src_ok, rect->src_map_x, rect->src_map_y,
            cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  ref_ok = ref_ok == 255;
  src_ok = src_ok == 255;

  SgmOptions sgm = sgm_options;
  sgm.min_disparity_px = 0;
  sgm.num_disparities = rect->num_disparities;
  sgm.fill_holes = false;  // filled values are guesses, not measurements
  absl::StatusOr<SgmResult> match = ComputeSgm(sgm, ref_rect, src_rect, ref_ok, src_ok);
  if (!match.ok()) return match.status();
  cv::Mat disp = match->disparity, sig = match->sigma_px;
  cv::Mat from_ground(disp.size(), CV_8U, cv::Scalar(0));
  if (ground_plane) {
    absl::Status s = GroundPass(rectify_options, sgm, *rect, ref, src, src_image, src_mask,
                                ref_rect, ref_ok, *ground_plane, &disp, &sig, &from_ground);
    if (!s.ok()) return s;
  }

  // Grid pixels whose reference pixel is masked (or outside the image) get no depth.
  cv::Mat ux, uy, grid_ok;
  UndistortMaps(ref, grid, &ux, &uy);
  cv::remap(Usable(ref_mask, ref_image.size()), grid_ok, ux, uy, cv::INTER_LINEAR,
            cv::BORDER_CONSTANT, cv::Scalar(0));

  PairDepth out;
  out.baseline_m = rect->baseline_m;
  out.num_disparities = rect->num_disparities;
  out.depth = cv::Mat(grid.height, grid.width, CV_32F, cv::Scalar(0));
  out.sigma = cv::Mat(grid.height, grid.width, CV_32F, cv::Scalar(0));
  out.disparity_sigma_px = cv::Mat(grid.height, grid.width, CV_32F, cv::Scalar(0));
  const double f = rect->f, fb = rect->f * rect->baseline_m;
  int usable = 0, valid = 0, ground = 0;
  cv::Mat grid_from_ground(grid.height, grid.width, CV_8U, cv::Scalar(0));
  cv::parallel_for_(cv::Range(0, grid.height), [&](const cv::Range& range) {
    for (int i = range.start; i < range.end; ++i) {
      for (int j = 0; j < grid.width; ++j) {
        if (grid_ok.at<uint8_t>(i, j) != 255) continue;
        const Eigen::Vector3d r =
            rect->rect_from_ref *
            Eigen::Vector3d((j + 0.5 - grid.cx) / grid.fx, (i + 0.5 - grid.cy) / grid.fy, 1.0);
        if (r.z() <= 1e-6) continue;
        // OpenCV coordinates in the rectified image.
        const double x = f * r.x() / r.z() + rect->cx_ref - 0.5;
        const double y = f * r.y() / r.z() + rect->cy - 0.5;
        const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
        if (x0 < 0 || y0 < 0 || x0 + 1 >= disp.cols || y0 + 1 >= disp.rows) continue;
        const float d4[4] = {disp.at<float>(y0, x0), disp.at<float>(y0, x0 + 1),
                             disp.at<float>(y0 + 1, x0), disp.at<float>(y0 + 1, x0 + 1)};
        const double ax = x - x0, ay = y - y0;
        double d = -1, sd = 0;
        const bool all_valid = d4[0] >= 0 && d4[1] >= 0 && d4[2] >= 0 && d4[3] >= 0;
        if (all_valid && *std::max_element(d4, d4 + 4) - *std::min_element(d4, d4 + 4) <= 1.0f) {
          d = (1 - ay) * ((1 - ax) * d4[0] + ax * d4[1]) + ay * ((1 - ax) * d4[2] + ax * d4[3]);
          sd = sig.at<float>(y0 + (ay > 0.5), x0 + (ax > 0.5));
        } else {
          const int xn = static_cast<int>(std::lround(x)), yn = static_cast<int>(std::lround(y));
          d = disp.at<float>(yn, xn);
          sd = sig.at<float>(yn, xn);
        }
        if (d < 0 || sd <= 0) continue;
        const double d_true = d + rect->min_disparity_px;
        if (d_true <= 0.5) continue;
        const double z_rect = fb / d_true;
        const double depth = z_rect / r.z();
        out.depth.at<float>(i, j) = static_cast<float>(depth);
        out.sigma.at<float>(i, j) = static_cast<float>(z_rect * z_rect / fb * sd / r.z());
        out.disparity_sigma_px.at<float>(i, j) = static_cast<float>(sd);
        grid_from_ground.at<uint8_t>(i, j) =
            from_ground.at<uint8_t>(std::lround(y), std::lround(x));
      }
    }
  });
  for (int i = 0; i < grid.height; ++i) {
    for (int j = 0; j < grid.width; ++j) {
      if (grid_ok.at<uint8_t>(i, j) != 255) continue;
      ++usable;
      if (out.depth.at<float>(i, j) > 0) {
        ++valid;
        ground += grid_from_ground.at<uint8_t>(i, j) != 0;
      }
    }
  }
  out.valid_fraction = usable > 0 ? double(valid) / usable : 0.0;
  out.ground_fraction = usable > 0 ? double(ground) / usable : 0.0;
  out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return out;
}

}  // namespace citymesh::dense
