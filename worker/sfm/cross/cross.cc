#include "worker/sfm/cross/cross.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <unordered_map>

#include "absl/strings/str_cat.h"
#include "worker/sfm/cross/dsm.h"
#include "worker/sfm/cross/ncc_peak.h"

namespace citymesh::sfm::cross {
namespace {

// Grey image and its validity mask (255 = usable; all valid when the block gives no mask).
struct LoadedImage {
  cv::Mat gray;  // CV_8U
  cv::Mat mask;  // CV_8U, same size
  std::string error;
};

LoadedImage LoadImage(const CrossMatchInputs& in, int image_index, const api::Sensor& sensor) {
  LoadedImage out;
  const api::Image& image = in.block.images[image_index];
  const auto path = in.dataset_dir / image.file;
  out.gray = cv::imread(path.string(), cv::IMREAD_GRAYSCALE);
  if (out.gray.empty()) {
    out.error = absl::StrCat("cannot read ", path.string());
    return out;
  }
  const std::optional<std::string>& mask_file = image.mask ? image.mask : sensor.mask;
  if (mask_file) {
    out.mask = cv::imread((in.dataset_dir / *mask_file).string(), cv::IMREAD_GRAYSCALE);
    if (out.mask.size() != out.gray.size()) out.mask.release();
  }
  if (out.mask.empty()) {
    out.mask = cv::Mat(out.gray.size(), CV_8U, cv::Scalar(255));
  } else {
    cv::threshold(out.mask, out.mask, 127, 255, cv::THRESH_BINARY);
  }
  return out;
}

bool MaskValid(const cv::Mat& mask, const Eigen::Vector2d& pixel) {
  const int x = static_cast<int>(std::floor(pixel.x())),
            y = static_cast<int>(std::floor(pixel.y()));
  return x >= 0 && y >= 0 && x < mask.cols && y < mask.rows && mask.at<uint8_t>(y, x) != 0;
}

// A terrestrial pixel with the surface point its ray hits.
struct SurfaceSample {
  Eigen::Vector2d pixel;
  Eigen::Vector3d point_m;
};

struct SyntheticView {
  double scale = 1;      // synthetic px per full-resolution terrestrial px
  cv::Mat image;         // CV_8U
  cv::Mat valid;         // CV_8U, 255 where the pixel shows the aerial image
  cv::Mat map_x, map_y;  // CV_32F, aerial OpenCV coordinates of each synthetic pixel, −1 = none
};

// Aerial pixel (block convention) at a synthetic OpenCV position by bilinear interpolation of
// the warp map; nullopt near invalid pixels or across a surface step (where the map jumps).
std::optional<Eigen::Vector2d> MapAt(const SyntheticView& view, double x, double y,
                                     double max_jump_px) {
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  if (x0 < 0 || y0 < 0 || x0 + 1 >= view.map_x.cols || y0 + 1 >= view.map_x.rows) {
    return std::nullopt;
  }
  const double wx = x - x0, wy = y - y0;
  Eigen::Vector2d corners[4];
  for (int k = 0; k < 4; ++k) {
    const int xx = x0 + (k & 1), yy = y0 + (k >> 1);
    const float mx = view.map_x.at<float>(yy, xx), my = view.map_y.at<float>(yy, xx);
    if (mx < 0 || my < 0) return std::nullopt;
    corners[k] = {mx, my};
  }
  for (int k = 1; k < 4; ++k) {
    if ((corners[k] - corners[0]).norm() > max_jump_px) return std::nullopt;
  }
  const Eigen::Vector2d top = (1 - wx) * corners[0] + wx * corners[1];
  const Eigen::Vector2d bottom = (1 - wx) * corners[2] + wx * corners[3];
  return Eigen::Vector2d((1 - wy) * top + wy * bottom) + Eigen::Vector2d(0.5, 0.5);
}

// Sub-pixel offset of a 1D peak from three samples (parabola through them).
struct Link {
  Eigen::Vector2d terrestrial_px;  // block convention, full resolution
  int terrestrial_keypoint = -1;   // snapped keypoint, −1 = append
  Eigen::Vector2d aerial_px;       // refined
  double ncc = 0;
};

class CrossMatcher {
 public:
  CrossMatcher(const CrossMatchOptions& options, const CrossMatchInputs& in, const Dsm& dsm,
               std::vector<ImageFeatures>& features)
      : options_(options), in_(in), dsm_(dsm), features_(features) {
    for (size_t s = 0; s < in.block.sensors.size(); ++s) sensor_index_[in.block.sensors[s].id] = s;
    sift_ =
        cv::SIFT::create(options.sift_max_features, 3, options.sift_contrast_threshold, 10, 1.6);
  }

  int SensorOf(int image) const { return sensor_index_.at(in_.block.images[image].sensor); }
  const Intrinsics& IntrinsicsOf(int image) const { return in_.intrinsics[SensorOf(image)]; }
  bool IsAerialImage(int image) const {
    return in_.block.sensors[SensorOf(image)].platform == api::Platform::kAerial;
  }

  const LoadedImage& Aerial(int image) {
    auto it = aerial_cache_.find(image);
    if (it == aerial_cache_.end()) {
      it = aerial_cache_.emplace(image, LoadImage(in_, image, in_.block.sensors[SensorOf(image)]))
               .first;
    }
    return it->second;
  }

  // Where the ray of a terrestrial pixel meets the surface.
  std::optional<Eigen::Vector3d> TerrestrialHit(int terrestrial, const Eigen::Vector2d& px) const {
    const Pose& pose = in_.poses[terrestrial];
    return dsm_.CastRay(pose.center, WorldRayFromPixel(IntrinsicsOf(terrestrial), pose, px),
                        options_.max_range_m);
  }

  // Rays of a coarse pixel grid onto the surface.
  std::vector<SurfaceSample> SampleSurface(int image, const cv::Mat& mask) const {
    const Intrinsics& k = IntrinsicsOf(image);
    std::vector<SurfaceSample> samples;
    constexpr int kCols = 16, kRows = 12;
    for (int r = 0; r < kRows; ++r) {
      for (int c = 0; c < kCols; ++c) {
        const Eigen::Vector2d px((c + 0.5) * k.width / kCols, (r + 0.5) * k.height / kRows);
        if (!MaskValid(mask, px)) continue;
        const auto hit = TerrestrialHit(image, px);
        if (hit) samples.push_back({px, *hit});
      }
    }
    return samples;
  }

  // Whether an aerial image sees a surface point: in front, inside, unmasked and unoccluded.
  std::optional<Eigen::Vector2d> SeenBy(int aerial, const Eigen::Vector3d& point_m,
                                        const cv::Mat& mask) const {
    const Intrinsics& k = IntrinsicsOf(aerial);
    const Pose& pose = in_.poses[aerial];
    const auto px = ProjectWorldPoint(k, pose, point_m);
    if (!px || px->x() < 1 || px->y() < 1 || px->x() > k.width - 1 || px->y() > k.height - 1) {
      return std::nullopt;
    }
    if (!mask.empty() && !MaskValid(mask, *px)) return std::nullopt;
    if (!dsm_.Visible(point_m, pose.center)) return std::nullopt;
    return px;
  }

  // Aerial images ranked by how close their rays to the samples are to the terrestrial rays.
  std::vector<int> ChooseAerial(int terrestrial, const std::vector<SurfaceSample>& samples) const {
    std::vector<std::pair<double, int>> scored;
    const Eigen::Vector3d c_t = in_.poses[terrestrial].center;
    for (size_t a = 0; a < in_.block.images.size(); ++a) {
      if (!in_.usable[a] || !IsAerialImage(static_cast<int>(a))) continue;
      int seen = 0;
      double cos_sum = 0;
      for (const auto& s : samples) {
        if (!SeenBy(static_cast<int>(a), s.point_m, cv::Mat())) continue;
        ++seen;
        cos_sum +=
            (c_t - s.point_m).normalized().dot((in_.poses[a].center - s.point_m).normalized());
      }
      if (seen == 0 || seen < options_.min_coverage * samples.size()) continue;
      scored.push_back({-cos_sum / seen, static_cast<int>(a)});
    }
    std::sort(scored.begin(), scored.end());
    std::vector<int> out;
    for (const auto& [score, a] : scored) {
      if (static_cast<int>(out.size()) >= options_.max_aerial_per_image) break;
      out.push_back(a);
    }
    return out;
  }

  // Aerial px per terrestrial px on the surface seen by both (median of local Jacobians).
  std::optional<double> AerialPxPerTerrestrialPx(int terrestrial, int aerial,
                                                 const std::vector<SurfaceSample>& samples) const {
    std::vector<double> scales;
    constexpr double kStepPx = 3.0;
    for (const auto& s : samples) {
      const auto a0 = SeenBy(aerial, s.point_m, cv::Mat());
      if (!a0) continue;
      Eigen::Vector2d da[2];
      bool ok = true;
      for (int axis = 0; axis < 2 && ok; ++axis) {
        Eigen::Vector2d px = s.pixel;
        px[axis] += kStepPx;
        const auto hit = TerrestrialHit(terrestrial, px);
        if (!hit || (*hit - s.point_m).norm() > 2 * dsm_.cell_m()) {
          ok = false;
          break;
        }
        const auto a1 = ProjectWorldPoint(IntrinsicsOf(aerial), in_.poses[aerial], *hit);
        if (!a1) ok = false;
        if (ok) da[axis] = (*a1 - *a0) / kStepPx;
      }
      if (!ok) continue;
      const double det = std::abs(da[0].x() * da[1].y() - da[0].y() * da[1].x());
      if (det > 0) scales.push_back(std::sqrt(det));
    }
    if (scales.size() < 3) return std::nullopt;
    std::nth_element(scales.begin(), scales.begin() + scales.size() / 2, scales.end());
    return scales[scales.size() / 2];
  }

  SyntheticView Render(int terrestrial, int aerial, double scale) {
    const Intrinsics& k = IntrinsicsOf(terrestrial);
    const LoadedImage& a = Aerial(aerial);
    SyntheticView view;
    view.scale = scale;
    const int w = std::max(1, static_cast<int>(std::lround(k.width * scale)));
    const int h = std::max(1, static_cast<int>(std::lround(k.height * scale)));
    view.map_x = cv::Mat(h, w, CV_32F, cv::Scalar(-1));
    view.map_y = cv::Mat(h, w, CV_32F, cv::Scalar(-1));
    view.valid = cv::Mat(h, w, CV_8U, cv::Scalar(0));
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        const Eigen::Vector2d px((x + 0.5) / scale, (y + 0.5) / scale);
        const auto hit = TerrestrialHit(terrestrial, px);
        if (!hit) continue;
        const auto apx = SeenBy(aerial, *hit, a.mask);
        if (!apx) continue;
        view.map_x.at<float>(y, x) = static_cast<float>(apx->x() - 0.5);
        view.map_y.at<float>(y, x) = static_cast<float>(apx->y() - 0.5);
        view.valid.at<uint8_t>(y, x) = 255;
      }
    }
    cv::remap(a.gray, view.image, view.map_x, view.map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT,
              cv::Scalar(0));
    return view;
  }

  // NCC refinement of the aerial point: the terrestrial patch around t, resampled into the
  // aerial geometry through the local affine `terrestrial_from_aerial` (terrestrial px per aerial
  // px), searched on the aerial image around a.
  std::optional<std::pair<Eigen::Vector2d, double>> Refine(
      const cv::Mat& terrestrial_blurred, const cv::Mat& terrestrial_mask,
      const Eigen::Vector2d& t_px, const Eigen::Matrix2d& terrestrial_from_aerial,
      const cv::Mat& aerial_gray, const Eigen::Vector2d& a_px) const {
    const int r = options_.ncc_radius_px, search = options_.ncc_search_px;
    const int n = 2 * r + 1;
    cv::Mat map_x(n, n, CV_32F), map_y(n, n, CV_32F);
    for (int dy = -r; dy <= r; ++dy) {
      for (int dx = -r; dx <= r; ++dx) {
        const Eigen::Vector2d p = t_px + terrestrial_from_aerial * Eigen::Vector2d(dx, dy);
        if (!MaskValid(terrestrial_mask, p)) return std::nullopt;
        map_x.at<float>(dy + r, dx + r) = static_cast<float>(p.x() - 0.5);
        map_y.at<float>(dy + r, dx + r) = static_cast<float>(p.y() - 0.5);
      }
    }
    cv::Mat templ;
    cv::remap(terrestrial_blurred, templ, map_x, map_y, cv::INTER_LINEAR);
    cv::Scalar mean, stddev;
    cv::meanStdDev(templ, mean, stddev);
    if (stddev[0] < 1.0) return std::nullopt;  // no texture: NCC is noise
    const int m = n + 2 * search;
    const Eigen::Vector2f a_cv = OpenCvFromPixel(a_px);
    if (a_px.x() - m < 0 || a_px.y() - m < 0 || a_px.x() + m > aerial_gray.cols ||
        a_px.y() + m > aerial_gray.rows) {
      return std::nullopt;
    }
    cv::Mat region;
    cv::getRectSubPix(aerial_gray, cv::Size(m, m), cv::Point2f(a_cv.x(), a_cv.y()), region, CV_32F);
    cv::Mat score;
    cv::matchTemplate(region, templ, score, cv::TM_CCOEFF_NORMED);
    double best;
    cv::Point loc;
    cv::minMaxLoc(score, nullptr, &best, nullptr, &loc);
    if (loc.x == 0 || loc.y == 0 || loc.x == score.cols - 1 || loc.y == score.rows - 1) {
      return std::nullopt;  // peak outside the search window
    }
    if (best < options_.min_ncc) return std::nullopt;
    const double sx =
        ParabolaOffset(score.at<float>(loc.y, loc.x - 1), best, score.at<float>(loc.y, loc.x + 1));
    const double sy =
        ParabolaOffset(score.at<float>(loc.y - 1, loc.x), best, score.at<float>(loc.y + 1, loc.x));
    const Eigen::Vector2d offset(loc.x - search + sx, loc.y - search + sy);
    return std::make_pair(a_px + offset, best);
  }

  int Snap(int image, const Eigen::Vector2d& px) const {
    const ImageFeatures& f = features_[image];
    int best = -1;
    double best_d2 = options_.snap_radius_px * options_.snap_radius_px;
    for (size_t i = 0; i < f.keypoints.size(); ++i) {
      const double dx = f.keypoints[i].x - px.x(), dy = f.keypoints[i].y - px.y();
      const double d2 = dx * dx + dy * dy;
      if (d2 <= best_d2) {
        best_d2 = d2;
        best = static_cast<int>(i);
      }
    }
    return best;
  }

  // NCC template matching of corners of the real (scaled) image in the synthetic view, around
  // the position `predict` gives; a match must be strong and unique in its window.
  // The corners, then the terrestrial image's tracked keypoints (at their exact position in the
  // scaled image, so the link snaps back to the keypoint) unless a corner lies within a pixel.
  void GuidedMatches(int terrestrial, double scale, const cv::Mat& real, const cv::Mat& real_mask,
                     const SyntheticView& view, const cv::Mat& synth_mask, const cv::Mat& predict,
                     int search, std::vector<cv::Point2f>& pts_real,
                     std::vector<cv::Point2f>& pts_synth) const {
    const int r = options_.guided_radius_px;
    std::vector<cv::Point2f> corners;
    cv::goodFeaturesToTrack(real, corners, options_.guided_max_corners, 0.005, 3, real_mask);
    if (options_.seed_tracked_keypoints &&
        static_cast<size_t>(terrestrial) < in_.tracked_keypoints.size()) {
      const size_t n_corners = corners.size();
      for (uint32_t k : in_.tracked_keypoints[terrestrial]) {
        if (k >= features_[terrestrial].size()) continue;
        // Inverse of the link's PixelFromOpenCv(c) / scale below.
        const Eigen::Vector2d px = features_[terrestrial].xy(k) * scale;
        const cv::Point2f c(static_cast<float>(px.x() - 0.5), static_cast<float>(px.y() - 0.5));
        if (c.x < 0 || c.y < 0 || c.x >= real.cols || c.y >= real.rows) continue;
        if (!real_mask.at<uint8_t>(static_cast<int>(c.y), static_cast<int>(c.x))) continue;
        bool near_corner = false;
        for (size_t i = 0; i < n_corners && !near_corner; ++i) {
          const cv::Point2f d = corners[i] - c;
          near_corner = d.dot(d) < 1.0f;
        }
        if (!near_corner) corners.push_back(c);
      }
    }
    if (corners.empty()) return;
    std::vector<cv::Point2f> predicted;
    cv::perspectiveTransform(corners, predicted, predict);
    cv::Mat real_f, synth_f, valid_f;
    real.convertTo(real_f, CV_32F);
    view.image.convertTo(synth_f, CV_32F);
    const bool recall = options_.guided_recall_mode;
    if (recall) view.valid.convertTo(valid_f, CV_32F, 1.0 / 255);  // footprints, recall mode only
    const cv::Mat footprint_ones = cv::Mat::ones(2 * r + 1, 2 * r + 1, CV_32F);
    const NccPeakOptions peak_options{.min_ncc = options_.guided_min_ncc,
                                      .uniqueness = options_.guided_uniqueness,
                                      .rivals_are_local_maxima = recall};
    const int n = 2 * r + 1, m = n + 2 * search;
    for (size_t i = 0; i < corners.size(); ++i) {
      const cv::Point2f c = corners[i], q0 = predicted[i];
      if (c.x < r || c.y < r || c.x >= real.cols - r - 1 || c.y >= real.rows - r - 1) continue;
      // The search window. In recall mode it is clipped to the synthetic view (the views are
      // small, ~100 aerial px, and many corners lie within a window's width of the border) and
      // needs only one template's worth of aerial pixels; otherwise it must fit whole and be
      // ≥ 90 % on the aerial image.
      const int qx = static_cast<int>(std::lround(q0.x)), qy = static_cast<int>(std::lround(q0.y));
      if (!recall && (qx - m / 2 < 0 || qy - m / 2 < 0 || qx + m / 2 + 1 > view.image.cols ||
                      qy + m / 2 + 1 > view.image.rows)) {
        continue;
      }
      const int x0 = std::max(0, qx - m / 2), y0 = std::max(0, qy - m / 2);
      const int x1 = std::min(view.image.cols, qx + m / 2 + 1);
      const int y1 = std::min(view.image.rows, qy + m / 2 + 1);
      if (x1 - x0 < n + 2 || y1 - y0 < n + 2) continue;
      const cv::Rect window(x0, y0, x1 - x0, y1 - y0);
      const int shown = cv::countNonZero(view.valid(window));
      if (shown < (recall ? n * n : static_cast<int>(0.9 * window.area()))) continue;
      cv::Mat templ, score, footprint;
      cv::getRectSubPix(real_f, cv::Size(n, n), c, templ);
      cv::Scalar mean, stddev;
      cv::meanStdDev(templ, mean, stddev);
      if (stddev[0] < 3.0) continue;
      cv::matchTemplate(synth_f(window), templ, score, cv::TM_CCOEFF_NORMED);
      // Recall mode: only positions whose template footprint lies on what the aerial image shows
      // are scored (the black of the rest would correlate with any edge), instead of the window
      // test above, which drops most corners near an occlusion.
      if (recall) {
        cv::matchTemplate(valid_f(window), footprint_ones, footprint, cv::TM_CCORR);
        score.setTo(kNotScored, footprint < 0.9f * n * n);
      }
      const auto peak = FindNccPeak(score, peak_options);
      if (!peak) continue;
      // Score (x, y) is the template centred on window pixel (x + r, y + r).
      const cv::Point2f q(static_cast<float>(x0 + r + peak->position.x),
                          static_cast<float>(y0 + r + peak->position.y));
      if (!synth_mask.at<uint8_t>(static_cast<int>(q.y), static_cast<int>(q.x))) continue;
      pts_real.push_back(c);
      pts_synth.push_back(q);
    }
  }

  // The pose and surface errors bend the synthetic view smoothly, so a match whose displacement
  // differs from the median of its nearest neighbours' is a mismatch (a repeated lane mark or
  // window the epipolar test cannot reject when the camera looks along the street).
  void SmoothnessFilter(const cv::Mat& predict, std::vector<cv::Point2f>& pts_real,
                        std::vector<cv::Point2f>& pts_synth) const {
    const size_t n = pts_real.size();
    if (n < 4) return;
    std::vector<cv::Point2f> predicted;
    cv::perspectiveTransform(pts_real, predicted, predict);
    std::vector<cv::Point2f> d(n);
    for (size_t i = 0; i < n; ++i) d[i] = pts_synth[i] - predicted[i];
    std::vector<bool> keep(n, true);
    constexpr int kNeighbours = 6;
    for (size_t i = 0; i < n; ++i) {
      std::vector<std::pair<float, size_t>> near;
      for (size_t j = 0; j < n; ++j) {
        if (j == i) continue;
        const cv::Point2f e = pts_real[j] - pts_real[i];
        near.push_back({e.dot(e), j});
      }
      const size_t k = std::min<size_t>(kNeighbours, near.size());
      std::partial_sort(near.begin(), near.begin() + k, near.end());
      std::vector<float> dx, dy;
      for (size_t m = 0; m < k; ++m) {
        // Neighbours at the same spot are likely the same feature twice; skip them.
        if (near[m].first < 1.0f) continue;
        dx.push_back(d[near[m].second].x);
        dy.push_back(d[near[m].second].y);
      }
      if (dx.size() < 3) continue;
      std::nth_element(dx.begin(), dx.begin() + dx.size() / 2, dx.end());
      std::nth_element(dy.begin(), dy.begin() + dy.size() / 2, dy.end());
      const cv::Point2f r = d[i] - cv::Point2f(dx[dx.size() / 2], dy[dy.size() / 2]);
      if (std::sqrt(r.dot(r)) > options_.smoothness_px) keep[i] = false;
    }
    size_t w = 0;
    for (size_t i = 0; i < n; ++i) {
      if (!keep[i]) continue;
      pts_real[w] = pts_real[i];
      pts_synth[w] = pts_synth[i];
      ++w;
    }
    pts_real.resize(w);
    pts_synth.resize(w);
  }

  // Links of one (terrestrial, aerial) pair; `putative` gets the ratio-test matches.
  std::vector<Link> MatchPair(int terrestrial, int aerial, const LoadedImage& t_img,
                              const std::vector<SurfaceSample>& samples, uint32_t& putative,
                              bool& rendered) {
    putative = 0;
    rendered = false;
    const LoadedImage& a_img = Aerial(aerial);
    if (!a_img.error.empty()) return {};
    const auto s = AerialPxPerTerrestrialPx(terrestrial, aerial, samples);
    if (!s) return {};
    const double scale = std::min(1.0, options_.synthetic_px_per_aerial_px * *s);
    if (scale * t_img.gray.cols < 32 || scale * t_img.gray.rows < 24) return {};
    SyntheticView view = Render(terrestrial, aerial, scale);
    rendered = true;
    if (cv::countNonZero(view.valid) < 0.05 * view.valid.total()) return {};

    // The real image at the aerial pixel size, then resampled to the synthetic one, so that both
    // carry the same detail (SIFT then sees the same blobs at the same scales).
    cv::Mat real, real_mask, real_aerial_px;
    const double aerial_scale = scale / options_.synthetic_px_per_aerial_px;
    cv::resize(t_img.gray, real_aerial_px,
               cv::Size(std::max(8, static_cast<int>(std::lround(t_img.gray.cols * aerial_scale))),
                        std::max(8, static_cast<int>(std::lround(t_img.gray.rows * aerial_scale)))),
               0, 0, cv::INTER_AREA);
    cv::resize(real_aerial_px, real, view.image.size(), 0, 0, cv::INTER_LINEAR);
    cv::resize(t_img.mask, real_mask, view.image.size(), 0, 0, cv::INTER_NEAREST);
    const cv::Mat kernel = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(5, 5));
    cv::erode(real_mask, real_mask, kernel);
    cv::Mat synth_mask;
    cv::erode(view.valid, synth_mask, kernel);

    if (!options_.debug_dir.empty()) {
      cv::Mat both;
      cv::Mat blend;
      cv::addWeighted(real, 0.5, view.image, 0.5, 0, blend);
      cv::hconcat(std::vector<cv::Mat>{real, view.image, blend}, both);
      cv::resize(both, both, cv::Size(), 3, 3, cv::INTER_NEAREST);
      cv::imwrite(
          (options_.debug_dir / absl::StrCat("pair_", terrestrial, "_", aerial, ".png")).string(),
          both);
    }
    std::vector<cv::KeyPoint> kp_real, kp_synth;
    cv::Mat desc_real, desc_synth;
    sift_->detectAndCompute(real, real_mask, kp_real, desc_real);
    sift_->detectAndCompute(view.image, synth_mask, kp_synth, desc_synth);
    if (kp_real.size() < 8 || kp_synth.size() < 8) return {};

    cv::BFMatcher matcher(cv::NORM_L2);
    std::vector<std::vector<cv::DMatch>> forward, backward;
    matcher.knnMatch(desc_real, desc_synth, forward, 2);
    matcher.knnMatch(desc_synth, desc_real, backward, 1);
    std::vector<cv::Point2f> pts_real, pts_synth;
    for (const auto& m : forward) {
      if (m.size() < 2 || m[0].distance > options_.ratio * m[1].distance) continue;
      if (backward[m[0].trainIdx].empty() || backward[m[0].trainIdx][0].trainIdx != m[0].queryIdx)
        continue;
      pts_real.push_back(kp_real[m[0].queryIdx].pt);
      pts_synth.push_back(kp_synth[m[0].trainIdx].pt);
    }
    // SIFT matches alone are few at this resolution; they fix the coarse alignment of the two
    // views (a homography, or none), and guided NCC matching at corners of the real image then
    // finds the bulk of the correspondences within a small search window.
    cv::Mat predict = cv::Mat::eye(3, 3, CV_64F);
    int search = options_.guided_search_px;
    if (pts_real.size() >= 8) {
      std::vector<uchar> h_inlier;
      cv::Mat h = cv::findHomography(pts_real, pts_synth, cv::RANSAC, 4.0, h_inlier);
      if (!h.empty() && cv::countNonZero(h_inlier) >= 8) {
        predict = h;
        search = std::max(3, search / 2);
      }
    }
    GuidedMatches(terrestrial, scale, real, real_mask, view, synth_mask, predict, search, pts_real,
                  pts_synth);
    putative = static_cast<uint32_t>(pts_real.size());
    SmoothnessFilter(predict, pts_real, pts_synth);
    if (pts_real.size() < static_cast<size_t>(std::max(8, options_.min_pair_links))) return {};
    std::vector<uchar> inlier;
    const cv::Mat fundamental = cv::findFundamentalMat(
        pts_real, pts_synth, cv::FM_RANSAC, options_.fundamental_threshold_px, 0.999, 2000, inlier);
    if (fundamental.empty()) return {};

    // Terrestrial image blurred to the aerial resolution for the NCC templates.
    cv::Mat t_blurred;
    t_img.gray.convertTo(t_blurred, CV_32F);
    cv::GaussianBlur(t_blurred, t_blurred, cv::Size(), std::max(0.3, 0.4 / *s));
    cv::Mat a_float;
    a_img.gray.convertTo(a_float, CV_32F);

    // Neighbouring synthetic pixels further apart than this on the aerial image straddle a
    // surface step (roof edge, façade foot): no reliable aerial position there.
    constexpr double jump_px = 3.0;
    std::vector<Link> links;
    for (size_t i = 0; i < pts_real.size(); ++i) {
      if (!inlier[i]) continue;
      const double sx = pts_synth[i].x, sy = pts_synth[i].y;
      const auto a = MapAt(view, sx, sy, jump_px);
      if (!a) {
        continue;
      }
      // Local Jacobian of the warp, central differences where both sides are on the same
      // surface, else one-sided.
      Eigen::Matrix2d aerial_from_synth;
      bool jacobian_ok = true;
      for (int axis = 0; axis < 2; ++axis) {
        const double ex = axis == 0 ? 1 : 0, ey = axis == 0 ? 0 : 1;
        const auto plus = MapAt(view, sx + ex, sy + ey, jump_px);
        const auto minus = MapAt(view, sx - ex, sy - ey, jump_px);
        if (plus && minus) {
          aerial_from_synth.col(axis) = 0.5 * (*plus - *minus);
        } else if (plus || minus) {
          aerial_from_synth.col(axis) =
              plus ? Eigen::Vector2d(*plus - *a) : Eigen::Vector2d(*a - *minus);
        } else {
          jacobian_ok = false;
        }
      }
      if (!jacobian_ok) {
        continue;
      }
      if (std::abs(aerial_from_synth.determinant()) < 1e-6) continue;
      const Eigen::Matrix2d terrestrial_from_aerial = aerial_from_synth.inverse() / scale;

      Link link;
      link.terrestrial_px = PixelFromOpenCv(pts_real[i].x, pts_real[i].y) / scale;
      link.terrestrial_keypoint = Snap(terrestrial, link.terrestrial_px);
      if (link.terrestrial_keypoint >= 0) {
        link.terrestrial_px = features_[terrestrial].xy(link.terrestrial_keypoint);
      }
      if (!MaskValid(t_img.mask, link.terrestrial_px)) {
        continue;
      }
      const auto refined =
          Refine(t_blurred, t_img.mask, link.terrestrial_px, terrestrial_from_aerial, a_float, *a);
      if (refined) {
        link.aerial_px = refined->first;
        link.ncc = refined->second;
      } else if (options_.keep_unrefined) {
        link.aerial_px = *a;
        link.ncc = 0;
      } else {
        continue;
      }
      if (!MaskValid(a_img.mask, link.aerial_px)) continue;
      links.push_back(link);
    }
    if (links.size() < static_cast<size_t>(std::max(5, options_.min_pair_links))) return {};

    // The two cameras' epipolar geometry, on rays: robust to what the warp hid.
    std::vector<cv::Point2d> n_t, n_a;
    for (const auto& l : links) {
      const Eigen::Vector2d nt = NormalizedFromPixel(IntrinsicsOf(terrestrial), l.terrestrial_px);
      const Eigen::Vector2d na = NormalizedFromPixel(IntrinsicsOf(aerial), l.aerial_px);
      n_t.emplace_back(nt.x(), nt.y());
      n_a.emplace_back(na.x(), na.y());
    }
    std::vector<uchar> e_inlier;
    const cv::Mat essential =
        cv::findEssentialMat(n_t, n_a, cv::Mat::eye(3, 3, CV_64F), cv::RANSAC, 0.999,
                             options_.essential_threshold_px / IntrinsicsOf(aerial).fx(), e_inlier);
    if (essential.empty() || essential.rows != 3) return {};
    std::vector<Link> kept;
    for (size_t i = 0; i < links.size(); ++i) {
      if (e_inlier[i]) kept.push_back(links[i]);
    }
    return kept;
  }

  // All links of one terrestrial image must agree with ONE pose of it: each aerial ray is put on
  // the DSM (accurate for the ground, within a cell for façades) and a RANSAC resection rejects
  // links that no pose explains (a lane mark matched to its neighbour passes every per-pair
  // test when the camera looks along the street). Fewer than 6 links: left as they are.
  template <typename PairLinks>
  void PoseFilter(int terrestrial, std::vector<PairLinks>& pairs) const {
    std::vector<cv::Point3d> object;
    std::vector<cv::Point2d> image;
    std::vector<std::pair<size_t, size_t>> where;
    for (size_t p = 0; p < pairs.size(); ++p) {
      const int a = pairs[p].aerial;
      for (size_t i = 0; i < pairs[p].used.size(); ++i) {
        const auto& [tp, ap] = pairs[p].used[i];
        const Pose& pose = in_.poses[a];
        const auto x = dsm_.CastRay(pose.center, WorldRayFromPixel(IntrinsicsOf(a), pose, ap), 1e4);
        const Eigen::Vector2d n = NormalizedFromPixel(IntrinsicsOf(terrestrial), tp);
        if (!x) continue;
        object.emplace_back(x->x(), x->y(), x->z());
        image.emplace_back(n.x(), n.y());
        where.push_back({p, i});
      }
    }
    if (object.size() < 6) return;
    // Around the current pose, so RANSAC samples are small numbers.
    const Eigen::Vector3d c = in_.poses[terrestrial].center;
    for (auto& o : object) o -= cv::Point3d(c.x(), c.y(), c.z());
    cv::Mat rvec, tvec;
    std::vector<int> inliers;
    const bool ok = cv::solvePnPRansac(
        object, image, cv::Mat::eye(3, 3, CV_64F), cv::Mat(), rvec, tvec, false, 500,
        static_cast<float>(options_.pose_threshold_px / IntrinsicsOf(terrestrial).fx()), 0.999,
        inliers, cv::SOLVEPNP_EPNP);
    if (!ok || inliers.size() < 6) return;
    std::vector<std::vector<bool>> keep(pairs.size());
    for (size_t p = 0; p < pairs.size(); ++p) keep[p].assign(pairs[p].used.size(), false);
    for (int i : inliers) keep[where[i].first][where[i].second] = true;
    for (size_t p = 0; p < pairs.size(); ++p) {
      size_t w = 0;
      for (size_t i = 0; i < pairs[p].used.size(); ++i) {
        if (keep[p][i]) pairs[p].used[w++] = pairs[p].used[i];
      }
      pairs[p].used.resize(w);
    }
  }

  // Index of the aerial keypoint for `px`, sharing one appended within aerial_merge_px.
  uint32_t AerialKeypoint(int aerial, const Eigen::Vector2d& px) {
    auto& grid = aerial_grid_[aerial];
    const int gx = static_cast<int>(std::floor(px.x())), gy = static_cast<int>(std::floor(px.y()));
    ImageFeatures& f = features_[aerial];
    for (int dy = -1; dy <= 1; ++dy) {
      for (int dx = -1; dx <= 1; ++dx) {
        const auto it = grid.find(Key(gx + dx, gy + dy));
        if (it == grid.end()) continue;
        for (uint32_t idx : it->second) {
          if ((f.xy(idx) - px).norm() <= options_.aerial_merge_px) return idx;
        }
      }
    }
    const uint32_t idx = Append(aerial, px);
    grid[Key(gx, gy)].push_back(idx);
    return idx;
  }

  uint32_t Append(int image, const Eigen::Vector2d& px) {
    ImageFeatures& f = features_[image];
    if (f.width == 0) {
      f.width = IntrinsicsOf(image).width;
      f.height = IntrinsicsOf(image).height;
    }
    f.keypoints.push_back({static_cast<float>(px.x()), static_cast<float>(px.y()), 1.0f, 0.0f});
    f.descriptors.resize(f.descriptors.size() + ImageFeatures::kDescriptorDim, 0);
    return static_cast<uint32_t>(f.keypoints.size() - 1);
  }

 private:
  static int64_t Key(int x, int y) { return (static_cast<int64_t>(x) << 32) ^ (y & 0xffffffff); }

  const CrossMatchOptions& options_;
  const CrossMatchInputs& in_;
  const Dsm& dsm_;
  std::vector<ImageFeatures>& features_;
  std::unordered_map<std::string, int> sensor_index_;
  std::map<int, LoadedImage> aerial_cache_;
  std::map<int, std::unordered_map<int64_t, std::vector<uint32_t>>> aerial_grid_;
  cv::Ptr<cv::SIFT> sift_;
};

}  // namespace

absl::Status CrossMatchOptions::Check() const {
  auto bad = [](std::string_view field, std::string_view rule) {
    return absl::InvalidArgumentError(
        absl::StrCat("CrossMatchOptions.", std::string(field), ": ", std::string(rule)));
  };
  if (!(dsm_cell_m > 0)) return bad("dsm_cell_m", "must be > 0");
  if (!(dsm_percentile >= 0 && dsm_percentile <= 1)) return bad("dsm_percentile", "must be 0..1");
  if (!(max_range_m > 0)) return bad("max_range_m", "must be > 0");
  if (max_aerial_per_image < 1) return bad("max_aerial_per_image", "must be >= 1");
  if (!(min_coverage >= 0 && min_coverage <= 1)) return bad("min_coverage", "must be 0..1");
  if (!(synthetic_px_per_aerial_px >= 0.5 && synthetic_px_per_aerial_px <= 4)) {
    return bad("synthetic_px_per_aerial_px", "must be 0.5..4");
  }
  if (!(sift_contrast_threshold > 0)) return bad("sift_contrast_threshold", "must be > 0");
  if (sift_max_features < 0) return bad("sift_max_features", "must be >= 0 (0 = no limit)");
  if (!(ratio > 0 && ratio <= 1)) return bad("ratio", "must be in (0, 1]");
  if (!(fundamental_threshold_px > 0)) return bad("fundamental_threshold_px", "must be > 0");
  if (ncc_radius_px < 2) return bad("ncc_radius_px", "must be >= 2");
  if (ncc_search_px < 1) return bad("ncc_search_px", "must be >= 1");
  if (!(min_ncc >= -1 && min_ncc <= 1)) return bad("min_ncc", "must be -1..1");
  if (!(essential_threshold_px > 0)) return bad("essential_threshold_px", "must be > 0");
  if (!(pose_threshold_px > 0)) return bad("pose_threshold_px", "must be > 0");
  if (!(snap_radius_px >= 0)) return bad("snap_radius_px", "must be >= 0");
  if (!(aerial_merge_px >= 0)) return bad("aerial_merge_px", "must be >= 0");
  if (min_pair_links < 5) return bad("min_pair_links", "must be >= 5 (essential matrix)");
  if (min_links < 1) return bad("min_links", "must be >= 1");
  if (!(dsm_repair.spike_m >= 0)) return bad("dsm_repair.spike_m", "must be >= 0 (0 = off)");
  if (!(dsm_repair.ground_cell_m > 0)) return bad("dsm_repair.ground_cell_m", "must be > 0");
  if (!(dsm_repair.ground_percentile >= 0 && dsm_repair.ground_percentile <= 1)) {
    return bad("dsm_repair.ground_percentile", "must be 0..1");
  }
  return absl::OkStatus();
}

nlohmann::json CrossMatchSummary::ToJson() const {
  nlohmann::json per_image = nlohmann::json::array();
  for (const auto& i : images) {
    nlohmann::json j = {{"image", i.image},
                        {"links", i.links},
                        {"aerial_images", i.aerial_images},
                        {"synthetic_views", i.synthetic_views}};
    if (!i.reason.empty()) j["reason"] = i.reason;
    per_image.push_back(std::move(j));
  }
  return {{"terrestrial_images", terrestrial_images},
          {"linked_images", linked_images},
          {"synthetic_views", synthetic_views},
          {"median_links", median_links},
          {"total_links", total_links},
          {"seconds", seconds},
          {"images", std::move(per_image)}};
}

absl::StatusOr<CrossMatchSummary> RunCrossMatch(const CrossMatchOptions& options,
                                                const CrossMatchInputs& in,
                                                std::vector<ImageFeatures>& features,
                                                std::vector<PairMatches>& out, Progress& progress) {
  const auto start = std::chrono::steady_clock::now();
  if (auto status = options.Check(); !status.ok()) return status;
  const size_t n = in.block.images.size();
  if (in.intrinsics.size() != in.block.sensors.size()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "cross: ", in.intrinsics.size(), " intrinsics for ", in.block.sensors.size(), " sensors"));
  }
  if (in.poses.size() != n || in.usable.size() != n || features.size() != n) {
    return absl::InvalidArgumentError(absl::StrCat("cross: ", n, " images but ", in.poses.size(),
                                                   " poses, ", in.usable.size(), " usable flags, ",
                                                   features.size(), " feature sets"));
  }
  for (const auto& image : in.block.images) {
    if (!api::FindSensor(in.block, image.sensor)) {
      return absl::InvalidArgumentError(
          absl::StrCat("cross: image ", image.file, " has unknown sensor ", image.sensor));
    }
  }
  for (const auto& [t, a] : in.candidates) {
    if (t < 0 || a < 0 || static_cast<size_t>(t) >= n || static_cast<size_t>(a) >= n) {
      return absl::InvalidArgumentError(
          absl::StrCat("cross: candidate (", t, ", ", a, ") is not a pair of image indices"));
    }
  }
  auto dsm = options.repair_dsm
                 ? Dsm::BuildRepaired(in.aerial_points, in.terrestrial_points, options.dsm_cell_m,
                                      options.dsm_percentile, options.dsm_repair)
                 : Dsm::Build(in.aerial_points, options.dsm_cell_m, options.dsm_percentile);
  if (!dsm.ok()) return dsm.status();

  if (!options.debug_dir.empty()) {
    cv::Mat heights(dsm->ny(), dsm->nx(), CV_8U);
    for (int y = 0; y < dsm->ny(); ++y) {
      for (int x = 0; x < dsm->nx(); ++x) {
        const auto h = dsm->HeightAt(dsm->min_xy_m().x() + (x + 0.5) * dsm->cell_m(),
                                     dsm->min_xy_m().y() + (y + 0.5) * dsm->cell_m());
        // North up: row 0 is the largest y.
        heights.at<uint8_t>(dsm->ny() - 1 - y, x) =
            cv::saturate_cast<uint8_t>(h ? 255.0 * (*h - dsm->min_height()) /
                                               std::max(1.0, dsm->max_height() - dsm->min_height())
                                         : 0.0);
      }
    }
    cv::imwrite((options.debug_dir / "dsm.png").string(), heights);
    std::ofstream xyz(options.debug_dir / "surface_points.xyz");
    for (const auto& p : in.aerial_points) xyz << p.x() << " " << p.y() << " " << p.z() << "\n";
    std::ofstream terrestrial_xyz(options.debug_dir / "terrestrial_points.xyz");
    for (const auto& p : in.terrestrial_points) {
      terrestrial_xyz << p.x() << " " << p.y() << " " << p.z() << "\n";
    }
  }
  CrossMatchSummary summary;
  std::vector<int> terrestrial;
  CrossMatcher matcher(options, in, *dsm, features);
  for (size_t i = 0; i < n; ++i) {
    if (in.usable[i] && !matcher.IsAerialImage(static_cast<int>(i))) {
      terrestrial.push_back(static_cast<int>(i));
    }
  }
  summary.terrestrial_images = static_cast<int>(terrestrial.size());
  for (size_t k = 0; k < terrestrial.size(); ++k) {
    const int t = terrestrial[k];
    progress.Report(static_cast<double>(k) / terrestrial.size(),
                    absl::StrCat("cross matching ", in.block.images[t].file));
    CrossImageLinks entry;
    entry.image = t;
    try {
      const api::Sensor& sensor = in.block.sensors[matcher.SensorOf(t)];
      const LoadedImage img = LoadImage(in, t, sensor);
      if (!img.error.empty()) {
        entry.reason = img.error;
      } else {
        const auto samples = matcher.SampleSurface(t, img.mask);
        std::vector<int> aerials;
        if (!in.candidates.empty()) {
          for (const auto& [ct, ca] : in.candidates) {
            if (ct == t && in.usable[ca] && matcher.IsAerialImage(ca)) aerials.push_back(ca);
          }
        } else {
          aerials = matcher.ChooseAerial(t, samples);
        }
        if (samples.empty()) entry.reason = "no surface in view";
        if (entry.reason.empty() && aerials.empty()) entry.reason = "no aerial image sees its view";
        struct PairLinks {
          int aerial;
          uint32_t putative;
          std::vector<std::pair<Eigen::Vector2d, Eigen::Vector2d>> used;  // terrestrial, aerial px
        };
        std::vector<PairLinks> pairs;
        for (int a : aerials) {
          if (samples.empty()) break;
          uint32_t putative = 0;
          bool rendered = false;
          std::vector<Link> links = matcher.MatchPair(t, a, img, samples, putative, rendered);
          if (rendered) {
            ++entry.synthetic_views;
            ++summary.synthetic_views;
          }
          // One link per terrestrial and per aerial keypoint: keep the best correlated.
          std::sort(links.begin(), links.end(),
                    [](const Link& x, const Link& y) { return x.ncc > y.ncc; });
          PairLinks pair{a, putative, {}};
          for (const Link& l : links) {
            bool duplicate = false;
            for (const auto& [ut, ua] : pair.used) {
              if ((ut - l.terrestrial_px).norm() < 0.5 || (ua - l.aerial_px).norm() < 0.5) {
                duplicate = true;
                break;
              }
            }
            if (!duplicate) pair.used.push_back({l.terrestrial_px, l.aerial_px});
          }
          pairs.push_back(std::move(pair));
        }
        matcher.PoseFilter(t, pairs);
        for (auto& p : pairs) {
          if (static_cast<int>(p.used.size()) < options.min_pair_links) continue;
          PairMatches pair;
          pair.image_a = t;
          pair.image_b = p.aerial;
          pair.kind = PairKind::kCross;
          pair.putative = p.putative;
          for (const auto& [tp, ap] : p.used) {
            int tk = matcher.Snap(t, tp);
            if (tk < 0 || (features[t].xy(tk) - tp).norm() > 1e-3) {
              tk = static_cast<int>(matcher.Append(t, tp));
            }
            const uint32_t ak = matcher.AerialKeypoint(p.aerial, ap);
            pair.matches.push_back({static_cast<uint32_t>(tk), ak});
          }
          entry.links += static_cast<int>(pair.matches.size());
          ++entry.aerial_images;
          out.push_back(std::move(pair));
        }
        if (entry.reason.empty() && entry.links == 0) entry.reason = "no verified links";
      }
    } catch (const cv::Exception& e) {
      entry.reason = absl::StrCat("OpenCV: ", e.what());
    }
    if (entry.links >= options.min_links) ++summary.linked_images;
    summary.total_links += entry.links;
    summary.images.push_back(std::move(entry));
  }
  if (!summary.images.empty()) {
    std::vector<int> counts;
    for (const auto& e : summary.images) counts.push_back(e.links);
    std::sort(counts.begin(), counts.end());
    const size_t m = counts.size();
    summary.median_links = m % 2 ? counts[m / 2] : 0.5 * (counts[m / 2 - 1] + counts[m / 2]);
  }
  progress.Report(1.0, absl::StrCat("cross matching: ", summary.linked_images, " of ",
                                    summary.terrestrial_images, " terrestrial images linked"));
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

}  // namespace citymesh::sfm::cross
