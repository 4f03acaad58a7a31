#include "worker/sfm/features/features.h"

#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <mutex>
#include <numbers>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "absl/strings/str_cat.h"

namespace citymesh::sfm {
namespace fs = std::filesystem;

absl::Status FeaturesOptions::Check() const {
  if (max_image_size_px < 16) {
    return absl::InvalidArgumentError("max_image_size_px: must be at least 16");
  }
  if (max_features < 1) return absl::InvalidArgumentError("max_features: must be at least 1");
  if (!(contrast_threshold > 0)) {
    return absl::InvalidArgumentError("contrast_threshold: must be positive");
  }
  if (!(edge_threshold > 1)) return absl::InvalidArgumentError("edge_threshold: must exceed 1");
  if (octave_layers < 1 || octave_layers > 10) {
    return absl::InvalidArgumentError("octave_layers: must be in 1..10");
  }
  if (!(sigma > 0)) return absl::InvalidArgumentError("sigma: must be positive");
  if (!(mask_margin_px >= 0)) return absl::InvalidArgumentError("mask_margin_px: must be >= 0");
  if (!(mask_margin_sigma >= 0)) {
    return absl::InvalidArgumentError("mask_margin_sigma: must be >= 0");
  }
  if (max_parallel_images < 0) {
    return absl::InvalidArgumentError("max_parallel_images: must be >= 0 (0 = automatic)");
  }
  return absl::OkStatus();
}

namespace {

// OpenCV SIFT descriptors are L2-normalised, clamped at 0.2, renormalised and scaled by 512.
void ToStoredDescriptor(const float* sift, bool root_sift, uint8_t* out) {
  constexpr int kDim = ImageFeatures::kDescriptorDim;
  double values[kDim];
  if (root_sift) {
    double l1 = 0;
    for (int k = 0; k < kDim; ++k) l1 += std::abs(sift[k]);
    if (l1 <= 0) l1 = 1;
    for (int k = 0; k < kDim; ++k) values[k] = std::sqrt(std::abs(sift[k]) / l1);
  } else {
    double l2 = 0;
    for (int k = 0; k < kDim; ++k) l2 += double(sift[k]) * sift[k];
    l2 = l2 > 0 ? std::sqrt(l2) : 1;
    for (int k = 0; k < kDim; ++k) values[k] = sift[k] / l2;
  }
  for (int k = 0; k < kDim; ++k) {
    out[k] = static_cast<uint8_t>(std::clamp(std::lround(values[k] * 512.0), 0L, 255L));
  }
}

}  // namespace

absl::StatusOr<ImageFeatures> ExtractFeatures(const FeaturesOptions& options, const cv::Mat& image,
                                              const cv::Mat& mask) {
  if (absl::Status st = options.Check(); !st.ok()) return st;
  if (image.empty()) return absl::InvalidArgumentError("image is empty");
  if (image.depth() != CV_8U || (image.channels() != 1 && image.channels() != 3)) {
    return absl::InvalidArgumentError("image must be 8-bit grey or BGR");
  }
  if (!mask.empty() && (mask.type() != CV_8UC1 || mask.size() != image.size())) {
    return absl::InvalidArgumentError(absl::StrCat(
        "mask must be 8-bit single channel of the image size ", image.cols, "x", image.rows));
  }
  cv::Mat grey;
  if (image.channels() == 3) {
    cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
  } else {
    grey = image;
  }
  // Scale from full-resolution to extraction pixels. Corner-origin pixel coordinates scale
  // exactly, so a block-convention point p at extraction resolution is p / scale at full size.
  const int long_side = std::max(grey.cols, grey.rows);
  double scale = 1.0;
  cv::Mat work = grey;
  cv::Mat valid;  // 255 = usable, at extraction resolution
  if (long_side > options.max_image_size_px) {
    scale = double(options.max_image_size_px) / long_side;
    const cv::Size size(std::max(1, int(std::lround(grey.cols * scale))),
                        std::max(1, int(std::lround(grey.rows * scale))));
    cv::resize(grey, work, size, 0, 0, cv::INTER_AREA);
    if (!mask.empty()) {
      // Area-averaged mask: a reduced pixel is valid only if all full-size pixels under it are.
      cv::Mat m;
      cv::resize(mask == 255, m, size, 0, 0, cv::INTER_AREA);
      valid = m >= 255;
    }
  } else if (!mask.empty()) {
    valid = mask == 255;
  }
  // Distance (px) to the nearest invalid pixel; the detector's own mask is the margin-eroded area
  // so most rejected keypoints are never described.
  cv::Mat distance_px, detect_mask;
  if (!valid.empty()) {
    cv::distanceTransform(valid, distance_px, cv::DIST_L2, cv::DIST_MASK_PRECISE, CV_32F);
    detect_mask = distance_px > options.mask_margin_px;
  }
  const double sx = double(work.cols) / grey.cols, sy = double(work.rows) / grey.rows;

  // OpenCV keeps its nfeatures strongest before applying the mask and before computing
  // descriptors (most of the time on large images). So ask for max_features scaled up by the
  // invalid area plus a margin for the scale-dependent filter, and keep the best ourselves after
  // the filter.
  int request = options.max_features;
  if (!detect_mask.empty()) {
    const double valid_fraction =
        std::max(0.05, double(cv::countNonZero(detect_mask)) / detect_mask.total());
    request = static_cast<int>(std::min(1e8, 1.25 * options.max_features / valid_fraction));
  }
  cv::Ptr<cv::SIFT> sift =
      cv::SIFT::create(request, options.octave_layers, options.contrast_threshold,
                       options.edge_threshold, options.sigma);
  std::vector<cv::KeyPoint> cv_keypoints;
  cv::Mat cv_descriptors;
  sift->detectAndCompute(work, detect_mask, cv_keypoints, cv_descriptors);

  std::vector<int> order;
  order.reserve(cv_keypoints.size());
  for (int i = 0; i < int(cv_keypoints.size()); ++i) {
    const cv::KeyPoint& kp = cv_keypoints[i];
    if (!distance_px.empty()) {
      const int col = std::clamp(int(std::lround(kp.pt.x)), 0, work.cols - 1);
      const int row = std::clamp(int(std::lround(kp.pt.y)), 0, work.rows - 1);
      const double sigma_px = kp.size / 2.0;
      if (distance_px.at<float>(row, col) <=
          options.mask_margin_px + options.mask_margin_sigma * sigma_px) {
        continue;
      }
    }
    order.push_back(i);
  }
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
    return cv_keypoints[a].response > cv_keypoints[b].response;
  });
  if (int(order.size()) > options.max_features) order.resize(options.max_features);

  ImageFeatures features;
  features.width = grey.cols;
  features.height = grey.rows;
  features.keypoints.reserve(order.size());
  features.descriptors.resize(order.size() * ImageFeatures::kDescriptorDim);
  for (size_t k = 0; k < order.size(); ++k) {
    const cv::KeyPoint& kp = cv_keypoints[order[k]];
    Keypoint out;
    // OpenCV pixel centres are integers; +0.5 gives the corner-origin convention, then scale up.
    // And −0.25: OpenCV's SIFT (4.6, Debian 12) doubles the image first with a half-pixel-
    // aligned bilinear resize, so a doubled-image pixel j lies at j/2 − 0.25 in the input, but
    // it maps keypoints back as j/2 (every octave comes from the doubled image): its positions
    // are 0.25 px right of and below the truth (measured: 0.23–0.26 px on Gaussian blobs of σ
    // 1.5–12 px; test KeypointsAreUnbiased). Uncorrected, that is a principal-point error of
    // 0.25 px over the whole block (Strecha fountain-P11, bench_sfm.sh: centre RMSE 3.94 →
    // 3.85 mm, rotation RMSE 0.064° → 0.052° with the correction).
    constexpr double kOpenCvSiftOffsetPx = -0.25;
    out.x = static_cast<float>((kp.pt.x + 0.5 + kOpenCvSiftOffsetPx) / sx);
    out.y = static_cast<float>((kp.pt.y + 0.5 + kOpenCvSiftOffsetPx) / sy);
    out.scale = static_cast<float>(kp.size / 2.0 / scale);  // KeyPoint::size is 2σ
    out.orientation = static_cast<float>(kp.angle * std::numbers::pi / 180.0);
    features.keypoints.push_back(out);
    ToStoredDescriptor(cv_descriptors.ptr<float>(order[k]), options.root_sift,
                       features.descriptors.data() + k * ImageFeatures::kDescriptorDim);
  }
  return features;
}

nlohmann::json FeaturesSummary::ToJson() const {
  nlohmann::json platforms = nlohmann::json::object();
  for (const auto& [name, s] : per_platform) {
    platforms[name] = {{"images", s.images},
                       {"keypoints_min", s.min},
                       {"keypoints_median", s.median},
                       {"keypoints_max", s.max}};
  }
  return {{"images", images},
          {"keypoints", keypoints},
          {"per_platform", platforms},
          {"extraction_max_size_px", extraction_max_size_px},
          {"seconds", seconds}};
}

namespace {

absl::StatusOr<cv::Mat> ReadMask(const fs::path& path, const std::string& name, cv::Size size) {
  cv::Mat mask = cv::imread(path.string(), cv::IMREAD_UNCHANGED);
  if (mask.empty()) return absl::InvalidArgumentError(absl::StrCat(name, ": cannot read mask"));
  if (mask.channels() != 1 || mask.depth() != CV_8U) {
    return absl::InvalidArgumentError(absl::StrCat(name, ": mask must be 8-bit single channel"));
  }
  if (mask.size() != size) {
    return absl::InvalidArgumentError(absl::StrCat(name, ": mask is ", mask.cols, "x", mask.rows,
                                                   ", the image ", size.width, "x", size.height));
  }
  return mask;
}

}  // namespace

absl::StatusOr<FeaturesSummary> RunFeatures(const FeaturesOptions& options,
                                            const FeaturesInputs& inputs, Progress& progress) {
  const auto start = std::chrono::steady_clock::now();
  if (absl::Status st = options.Check(); !st.ok()) return st;
  if (inputs.block == nullptr) return absl::InvalidArgumentError("inputs.block is null");
  const api::Block& block = *inputs.block;
  const int n = static_cast<int>(block.images.size());

  std::vector<int> counts(n, 0);
  std::vector<absl::Status> errors(n);
  std::atomic<int> done{0};
  std::mutex mask_mutex;
  std::map<std::string, cv::Mat> mask_cache;  // sensor masks are shared by many images

  auto process = [&](int i) -> absl::Status {
    const api::Image& image = block.images[i];
    const api::Sensor* sensor = api::FindSensor(block, image.sensor);
    if (sensor == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat(image.file, ": unknown sensor '", image.sensor, "'"));
    }
    cv::Mat pixels = cv::imread((inputs.dataset_dir / image.file).string(), cv::IMREAD_GRAYSCALE);
    if (pixels.empty()) {
      return absl::InvalidArgumentError(absl::StrCat(image.file, ": cannot read image"));
    }
    cv::Mat mask;
    const std::optional<std::string>& mask_file = image.mask ? image.mask : sensor->mask;
    if (mask_file) {
      std::lock_guard lock(mask_mutex);
      auto it = mask_cache.find(*mask_file);
      if (it == mask_cache.end()) {
        absl::StatusOr<cv::Mat> read =
            ReadMask(inputs.dataset_dir / *mask_file, *mask_file, pixels.size());
        if (!read.ok()) {
          return absl::InvalidArgumentError(
              absl::StrCat(image.file, ": ", std::string(read.status().message())));
        }
        it = mask_cache.emplace(*mask_file, *read).first;
      }
      mask = it->second;
      if (mask.size() != pixels.size()) {
        return absl::InvalidArgumentError(
            absl::StrCat(image.file, ": mask ", *mask_file, " does not have the image's size"));
      }
    }
    absl::StatusOr<ImageFeatures> features;
    try {
      features = ExtractFeatures(options, pixels, mask);
    } catch (const cv::Exception& e) {
      return absl::InternalError(absl::StrCat(image.file, ": OpenCV: ", e.what()));
    }
    if (!features.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat(image.file, ": ", std::string(features.status().message())));
    }
    counts[i] = static_cast<int>(features->size());
    const fs::path out = inputs.output_dir / FeaturesArtifactName(image.file);
    std::error_code ec;
    fs::create_directories(out.parent_path(), ec);
    if (ec) {
      return absl::InternalError(absl::StrCat(image.file, ": cannot create ",
                                              out.parent_path().string(), ": ", ec.message()));
    }
    if (absl::Status st = WriteFeatures(out, *features); !st.ok()) {
      return absl::InternalError(absl::StrCat(image.file, ": ", std::string(st.message())));
    }
    return absl::OkStatus();
  };

  // Parallel over images, OpenCV single-threaded inside: one image per core keeps both cores busy
  // through the whole pyramid (OpenCV parallelises only parts of SIFT), and avoids nesting
  // OpenCV's pool inside TBB's. Restored afterwards for the rest of the process.
  const int opencv_threads = cv::getNumThreads();
  cv::setNumThreads(n > 1 ? 1 : opencv_threads);
  const int concurrency = options.max_parallel_images > 0 ? options.max_parallel_images
                                                          : tbb::this_task_arena::max_concurrency();
  tbb::task_arena arena(concurrency);
  arena.execute([&] {
    tbb::parallel_for(0, n, [&](int i) {
      errors[i] = process(i);
      const int finished = ++done;
      progress.Report(double(finished) / std::max(n, 1),
                      absl::StrCat("features ", finished, "/", n, ": ", block.images[i].file));
    });
  });
  cv::setNumThreads(opencv_threads);
  for (const absl::Status& st : errors) {
    if (!st.ok()) return st;
  }

  FeaturesSummary summary;
  summary.images = n;
  summary.extraction_max_size_px = options.max_image_size_px;
  std::map<std::string, std::vector<int>> by_platform;
  for (int i = 0; i < n; ++i) {
    summary.keypoints += counts[i];
    const api::Sensor* sensor = api::FindSensor(block, block.images[i].sensor);
    by_platform[std::string(api::PlatformName(sensor->platform))].push_back(counts[i]);
  }
  for (auto& [name, values] : by_platform) {
    std::sort(values.begin(), values.end());
    summary.per_platform[name] = {static_cast<int>(values.size()), values.front(),
                                  values[values.size() / 2], values.back()};
  }
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

}  // namespace citymesh::sfm
