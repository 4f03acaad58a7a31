// RunMask: platform masks ∧ moving objects detected from multi-view inconsistency (issue 7
// item 3, beyond paper 2.2.3): the same camera at the previous and next station, warped into
// this view through the static depth of the image's tie points, disagrees in colour where
// something moved; only below the horizon, where cars and pedestrians are.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <tbb/parallel_for.h>

#include "absl/strings/str_cat.h"
#include "worker/dense/stereo/dense.h"
#include "worker/dense/stereo/rectify.h"
#include "worker/preprocess/preprocess.h"

namespace citymesh::preprocess {
namespace fs = std::filesystem;
namespace {

// Static depth on the working grid: per cell the median tie-point depth, holes filled from
// their neighbours, bilinear upsampling. Empty Mat without tie points.
cv::Mat StaticDepth(const MaskOptions& o, const Model& model, int ref, double scale, cv::Size work) {
  const ModelView& view = model.views[ref];
  const int cell = o.depth_cell_px;
  const int cols = (work.width + cell - 1) / cell, rows = (work.height + cell - 1) / cell;
  std::vector<std::vector<float>> depths(static_cast<size_t>(cols) * rows);
  for (const auto& [xy, p] : view.observations) {
    const double z = view.pose.CamFromWorld(model.points[p].xyz).z();
    if (!(z > 0)) continue;
    const int c = std::clamp(static_cast<int>(xy.x() * scale / cell), 0, cols - 1);
    const int r = std::clamp(static_cast<int>(xy.y() * scale / cell), 0, rows - 1);
    depths[r * cols + c].push_back(static_cast<float>(z));
  }
  cv::Mat grid(rows, cols, CV_32F, cv::Scalar(0));
  int filled = 0;
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      std::vector<float>& d = depths[r * cols + c];
      if (d.empty()) continue;
      std::nth_element(d.begin(), d.begin() + d.size() / 2, d.end());
      grid.at<float>(r, c) = d[d.size() / 2];
      ++filled;
    }
  }
  if (filled < 4) return cv::Mat();
  // Fill holes: each pass gives every empty cell the mean of its filled 8-neighbours.
  for (int pass = 0; pass < cols + rows && filled < rows * cols; ++pass) {
    cv::Mat next = grid.clone();
    for (int r = 0; r < rows; ++r) {
      for (int c = 0; c < cols; ++c) {
        if (grid.at<float>(r, c) > 0) continue;
        double sum = 0;
        int n = 0;
        for (int dr = -1; dr <= 1; ++dr) {
          for (int dc = -1; dc <= 1; ++dc) {
            const int rr = r + dr, cc = c + dc;
            if (rr < 0 || cc < 0 || rr >= rows || cc >= cols) continue;
            const float v = grid.at<float>(rr, cc);
            if (v > 0) sum += v, ++n;
          }
        }
        if (n > 0) next.at<float>(r, c) = static_cast<float>(sum / n), ++filled;
      }
    }
    grid = next;
  }
  cv::Mat depth;
  cv::resize(grid, depth, work, 0, 0, cv::INTER_LINEAR);
  return depth;
}

cv::Mat Lab(const cv::Mat& bgr) {
  cv::Mat f, lab;
  bgr.convertTo(f, CV_32FC3, 1.0 / 255);
  cv::GaussianBlur(f, f, cv::Size(3, 3), 0);
  cv::cvtColor(f, lab, cv::COLOR_BGR2Lab);
  return lab;
}

cv::Mat Disk(int radius) {
  return cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * radius + 1, 2 * radius + 1));
}

}  // namespace

absl::Status MaskOptions::Check() const {
  if (max_image_size_px < 32) return absl::InvalidArgumentError("max_image_size_px: must be >= 32");
  if (!(max_neighbor_distance_m > 0)) {
    return absl::InvalidArgumentError("max_neighbor_distance_m: must be > 0");
  }
  if (depth_cell_px < 1) return absl::InvalidArgumentError("depth_cell_px: must be >= 1");
  if (!(colour_threshold > 0)) return absl::InvalidArgumentError("colour_threshold: must be > 0");
  if (!(max_ray_elevation_deg >= -90 && max_ray_elevation_deg <= 90)) {
    return absl::InvalidArgumentError("max_ray_elevation_deg: must be in [-90, 90]");
  }
  if (open_px < 0 || close_px < 0 || dilate_px < 0 || min_region_px < 0) {
    return absl::InvalidArgumentError("open_px, close_px, dilate_px, min_region_px: must be >= 0");
  }
  return absl::OkStatus();
}

cv::Mat DetectMoving(const MaskOptions& o, const Model& model, int ref,
                     const std::vector<int>& neighbors, const cv::Mat& ref_bgr,
                     const std::vector<cv::Mat>& neighbor_bgr, double scale) {
  const ModelView& view = model.views[ref];
  const cv::Size work = ref_bgr.size();
  cv::Mat moving(work, CV_8U, cv::Scalar(0));
  const cv::Mat depth = StaticDepth(o, model, ref, scale, work);
  if (depth.empty() || neighbors.empty()) return moving;
  const sfm::Intrinsics k = dense::ScaleIntrinsics(view.intrinsics, scale);
  const cv::Mat ref_lab = Lab(ref_bgr);
  // Per pixel: the smallest colour difference over the neighbours that see it.
  cv::Mat best(work, CV_32F, cv::Scalar(std::numeric_limits<float>::infinity()));
  const double max_elevation = std::sin(o.max_ray_elevation_deg * M_PI / 180);
  cv::Mat likely(work, CV_8U, cv::Scalar(0));
  std::vector<Eigen::Vector3d> rays(static_cast<size_t>(work.area()));
  for (int r = 0; r < work.height; ++r) {
    for (int c = 0; c < work.width; ++c) {
      const Eigen::Vector3d ray = sfm::WorldRayFromPixel(k, view.pose, {c + 0.5, r + 0.5});
      rays[r * work.width + c] = ray;
      likely.at<uint8_t>(r, c) = ray.z() <= max_elevation ? 255 : 0;
    }
  }
  for (size_t n = 0; n < neighbors.size(); ++n) {
    const ModelView& other = model.views[neighbors[n]];
    const sfm::Intrinsics ko = dense::ScaleIntrinsics(other.intrinsics, scale);
    cv::Mat map_x(work, CV_32F, cv::Scalar(-1)), map_y(work, CV_32F, cv::Scalar(-1));
    for (int r = 0; r < work.height; ++r) {
      for (int c = 0; c < work.width; ++c) {
        if (!likely.at<uint8_t>(r, c)) continue;
        const Eigen::Vector3d& ray = rays[r * work.width + c];
        const double z_per_m = view.pose.world_from_cam.col(2).dot(ray);  // depth per metre
        if (!(z_per_m > 0)) continue;
        const Eigen::Vector3d x = view.pose.center + ray * (depth.at<float>(r, c) / z_per_m);
        std::optional<Eigen::Vector2d> px = sfm::ProjectWorldPoint(ko, other.pose, x);
        if (!px || px->x() < 1 || px->y() < 1 || px->x() > ko.width - 1 || px->y() > ko.height - 1) {
          continue;
        }
        map_x.at<float>(r, c) = static_cast<float>(px->x() - 0.5);
        map_y.at<float>(r, c) = static_cast<float>(px->y() - 0.5);
      }
    }
    cv::Mat warped;
    cv::remap(neighbor_bgr[n], warped, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT);
    const cv::Mat warped_lab = Lab(warped);
    for (int r = 0; r < work.height; ++r) {
      for (int c = 0; c < work.width; ++c) {
        if (map_x.at<float>(r, c) < 0) continue;
        const float d = static_cast<float>(cv::norm(ref_lab.at<cv::Vec3f>(r, c) - warped_lab.at<cv::Vec3f>(r, c)));
        float& b = best.at<float>(r, c);
        b = std::min(b, d);
      }
    }
  }
  for (int r = 0; r < work.height; ++r) {
    for (int c = 0; c < work.width; ++c) {
      const float b = best.at<float>(r, c);
      if (std::isfinite(b) && b > o.colour_threshold) moving.at<uint8_t>(r, c) = 255;
    }
  }
  if (o.open_px > 0) cv::morphologyEx(moving, moving, cv::MORPH_OPEN, Disk(o.open_px));
  if (o.close_px > 0) cv::morphologyEx(moving, moving, cv::MORPH_CLOSE, Disk(o.close_px));
  if (o.min_region_px > 0) {
    cv::Mat labels, stats, centroids;
    const int count = cv::connectedComponentsWithStats(moving, labels, stats, centroids, 8);
    for (int r = 0; r < work.height; ++r) {
      for (int c = 0; c < work.width; ++c) {
        const int l = labels.at<int>(r, c);
        if (l > 0 && l < count && stats.at<int>(l, cv::CC_STAT_AREA) < o.min_region_px) {
          moving.at<uint8_t>(r, c) = 0;
        }
      }
    }
  }
  if (o.dilate_px > 0) cv::dilate(moving, moving, Disk(o.dilate_px));
  return moving;
}

absl::StatusOr<MaskSummary> RunMask(const MaskOptions& options, const api::Block& block,
                                    const fs::path& dataset_dir, const Model& model,
                                    const fs::path& output_dir, Progress& progress) {
  if (absl::Status s = options.Check(); !s.ok()) return s;
  const auto start = std::chrono::steady_clock::now();
  MaskSummary summary;
  summary.moving_objects = options.moving_objects;
  if (!options.moving_objects) return summary;
  std::vector<int> refs;
  for (size_t v = 0; v < model.views.size(); ++v) {
    if (model.views[v].platform != api::Platform::kAerial) refs.push_back(static_cast<int>(v));
  }
  summary.images = static_cast<int>(refs.size());
  std::vector<MaskImageSummary> per(refs.size());
  std::vector<absl::Status> status(refs.size());
  std::vector<char> written(refs.size(), 0);
  tbb::parallel_for(size_t{0}, refs.size(), [&](size_t i) {
    const int ref = refs[i];
    const ModelView& view = model.views[ref];
    per[i].file = view.file;
    // Neighbours: the same camera at the nearest earlier and the nearest later station.
    int before = -1, after = -1;
    for (size_t v = 0; v < model.views.size(); ++v) {
      const ModelView& o = model.views[v];
      if (static_cast<int>(v) == ref || o.sensor != view.sensor || !o.time || !view.time ||
          *o.time == *view.time ||
          (o.pose.center - view.pose.center).norm() > options.max_neighbor_distance_m) {
        continue;
      }
      // RFC 3339 UTC times of one block compare as strings.
      if (*o.time < *view.time) {
        if (before < 0 || *model.views[before].time < *o.time) before = static_cast<int>(v);
      } else if (after < 0 || *o.time < *model.views[after].time) {
        after = static_cast<int>(v);
      }
    }
    std::vector<int> neighbors;
    for (int n : {before, after}) {
      if (n >= 0) neighbors.push_back(n);
    }
    per[i].neighbors = static_cast<int>(neighbors.size());
    if (neighbors.empty()) return;
    const double scale = std::min(1.0, double(options.max_image_size_px) /
                                           std::max(view.intrinsics.width, view.intrinsics.height));
    auto load = [&](const ModelView& v) -> cv::Mat {
      cv::Mat px = cv::imread((dataset_dir / v.file).string(), cv::IMREAD_COLOR);
      if (px.empty()) return px;
      const cv::Size work(static_cast<int>(std::lround(px.cols * scale)),
                          static_cast<int>(std::lround(px.rows * scale)));
      if (work != px.size()) cv::resize(px, px, work, 0, 0, cv::INTER_AREA);
      return px;
    };
    const cv::Mat ref_bgr = load(view);
    std::vector<cv::Mat> nb;
    for (int n : neighbors) nb.push_back(load(model.views[n]));
    if (ref_bgr.empty() || std::any_of(nb.begin(), nb.end(), [](const cv::Mat& m) { return m.empty(); })) {
      status[i] = absl::InvalidArgumentError(absl::StrCat(view.file, " or a neighbour: cannot read"));
      return;
    }
    cv::Mat moving = DetectMoving(options, model, ref, neighbors, ref_bgr, nb, scale);
    const cv::Size full(view.intrinsics.width, view.intrinsics.height);
    if (moving.size() != full) cv::resize(moving, moving, full, 0, 0, cv::INTER_NEAREST);
    const int count = cv::countNonZero(moving);
    per[i].moving_fraction = double(count) / moving.total();
    if (count == 0) return;
    const api::Image* image = api::FindImage(block, view.file);
    cv::Mat usable(full, CV_8U, cv::Scalar(255));
    if (image != nullptr) {
      absl::StatusOr<cv::Mat> platform = dense::ReadMask(block, *image, dataset_dir, full, full);
      if (!platform.ok()) {
        status[i] = platform.status();
        return;
      }
      if (!platform->empty()) usable = platform->clone();
    }
    usable.setTo(0, moving);
    const fs::path out = output_dir / "mask" / (view.file + ".png");
    std::error_code ec;
    fs::create_directories(out.parent_path(), ec);
    if (!cv::imwrite(out.string(), usable)) {
      status[i] = absl::InternalError(absl::StrCat(out.string(), ": cannot write"));
      return;
    }
    written[i] = 1;
  });
  for (const absl::Status& s : status) {
    if (!s.ok()) return s;
  }
  double sum = 0;
  for (size_t i = 0; i < refs.size(); ++i) {
    summary.images_compared += per[i].neighbors > 0;
    summary.masks_written += written[i];
    sum += per[i].moving_fraction;
  }
  summary.mean_moving_fraction = refs.empty() ? 0 : sum / refs.size();
  summary.per_image = std::move(per);
  progress.Report(1.0, "masks written");
  summary.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

nlohmann::json MaskSummary::ToJson() const {
  nlohmann::json images = nlohmann::json::array();
  for (const MaskImageSummary& s : per_image) {
    images.push_back(
        {{"file", s.file}, {"neighbors", s.neighbors}, {"moving_fraction", s.moving_fraction}});
  }
  return {{"moving_objects", moving_objects},     {"images", this->images},
          {"images_compared", images_compared},   {"masks_written", masks_written},
          {"mean_moving_fraction", mean_moving_fraction}, {"seconds", seconds},
          {"per_image", images}};
}

void ApplyMasks(const fs::path& mask_dir, api::Block* block) {
  for (api::Image& image : block->images) {
    const fs::path file = mask_dir / (image.file + ".png");
    std::error_code ec;
    if (fs::is_regular_file(file, ec)) image.mask = fs::absolute(file).string();
  }
}

}  // namespace citymesh::preprocess
