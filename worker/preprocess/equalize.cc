// RunEqualize: histogram specification of the terrestrial platforms to the aerial reference
// (paper 2.2.2), as lookup tables; the held-out ΔE76 figure of the summary.
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "absl/strings/str_cat.h"
#include "worker/core/task_dir.h"
#include "worker/dense/stereo/dense.h"
#include "worker/preprocess/preprocess.h"

namespace citymesh::preprocess {
namespace {

using Histogram = std::array<std::array<double, 256>, 3>;  // per BGR channel

struct Sample {
  int point = 0, view = 0;
  cv::Vec3b bgr;
};

cv::Vec3f ToLab(const cv::Vec3f& bgr255) {
  cv::Mat in(1, 1, CV_32FC3, cv::Scalar(bgr255[0] / 255.f, bgr255[1] / 255.f, bgr255[2] / 255.f));
  cv::Mat out;
  cv::cvtColor(in, out, cv::COLOR_BGR2Lab);
  return out.at<cv::Vec3f>(0, 0);
}

ColourLut MakeLut(const Histogram& source, const Histogram& reference) {
  ColourLut lut(1, 256, CV_8UC3);
  for (int ch = 0; ch < 3; ++ch) {
    const std::array<uint8_t, 256> t = SpecifyHistogram(source[ch], reference[ch]);
    for (int i = 0; i < 256; ++i) lut.at<cv::Vec3b>(0, i)[ch] = t[i];
  }
  return lut;
}

ColourLut IdentityLut() {
  ColourLut lut(1, 256, CV_8UC3);
  for (int i = 0; i < 256; ++i) lut.at<cv::Vec3b>(0, i) = cv::Vec3b(i, i, i);
  return lut;
}

void Add(Histogram* h, const cv::Vec3b& bgr, double w = 1) {
  for (int ch = 0; ch < 3; ++ch) (*h)[ch][bgr[ch]] += w;
}

}  // namespace

absl::Status EqualizeOptions::Check() const {
  if (source != "links" && source != "surface_points" && source != "images") {
    return absl::InvalidArgumentError(
        "source: must be \"links\", \"surface_points\" or \"images\"");
  }
  if (min_link_points < 1) return absl::InvalidArgumentError("min_link_points: must be >= 1");
  if (scope != "platform" && scope != "image") {
    return absl::InvalidArgumentError("scope: must be \"platform\" or \"image\"");
  }
  if (sample_step_px < 1) return absl::InvalidArgumentError("sample_step_px: must be >= 1");
  if (!(footprint_m > 0)) return absl::InvalidArgumentError("footprint_m: must be > 0");
  if (min_image_samples < 1) return absl::InvalidArgumentError("min_image_samples: must be >= 1");
  return absl::OkStatus();
}

std::array<uint8_t, 256> SpecifyHistogram(const std::array<double, 256>& source,
                                          const std::array<double, 256>& reference) {
  // Both histograms as continuous distributions: level i spread uniformly over [i, i + 1), so
  // the CDF is piecewise linear between bin edges. Each source level maps to the reference
  // level of equal CDF at its bin centre. With the few hundred colour pairs of a block's
  // cross-platform links most bins are empty; stepping between the non-empty reference levels
  // instead (the discrete form) quantised the tables and left 1-2 ΔE76 more on tiny7b.
  std::array<uint8_t, 256> table{};
  double ts = 0, tr = 0;
  for (int i = 0; i < 256; ++i) ts += source[i], tr += reference[i];
  if (!(ts > 0) || !(tr > 0)) {
    for (int i = 0; i < 256; ++i) table[i] = static_cast<uint8_t>(i);
    return table;
  }
  std::array<double, 257> edge_cdf{};  // reference CDF at the bin edges 0..256
  for (int i = 0; i < 256; ++i) edge_cdf[i + 1] = edge_cdf[i] + reference[i] / tr;
  double below = 0;  // source mass below bin i
  int j = 0;         // reference bin holding the current CDF value
  for (int i = 0; i < 256; ++i) {
    const double u = std::min((below + 0.5 * source[i]) / ts, edge_cdf[256]);
    below += source[i];
    while (j < 255 && edge_cdf[j + 1] < u) ++j;
    const double mass = edge_cdf[j + 1] - edge_cdf[j];
    const double x = j + (mass > 0 ? std::clamp((u - edge_cdf[j]) / mass, 0.0, 1.0) : 0.5);
    table[i] = static_cast<uint8_t>(std::clamp(std::lround(x - 0.5), 0L, 255L));
  }
  // Levels darker or brighter than every source sample (the samples are a few hundred surface
  // points, the image has more) ramp linearly to black and white instead of clipping to the
  // ends of the reference's range.
  int lo = 0, hi = 255;
  while (source[lo] <= 0) ++lo;
  while (source[hi] <= 0) --hi;
  for (int i = 0; i < lo; ++i) {
    table[i] = static_cast<uint8_t>(std::lround(double(table[lo]) * i / lo));
  }
  for (int i = hi + 1; i < 256; ++i) {
    table[i] = static_cast<uint8_t>(
        std::lround(table[hi] + double(255 - table[hi]) * (i - hi) / (255 - hi)));
  }
  return table;
}

absl::StatusOr<EqualizeSummary> RunEqualize(const EqualizeOptions& options, const api::Block& block,
                                            const std::filesystem::path& dataset_dir,
                                            const Model& model,
                                            std::map<std::string, ColourLut>* luts,
                                            Progress& progress) {
  if (absl::Status s = options.Check(); !s.ok()) return s;
  const auto start = std::chrono::steady_clock::now();
  EqualizeSummary summary;
  summary.enabled = options.enabled;
  summary.source = options.source;
  summary.scope = options.scope;
  luts->clear();
  if (!options.enabled) return summary;
  const size_t nv = model.views.size();
  auto terrestrial = [&](int v) { return model.views[v].platform != api::Platform::kAerial; };
  // Surface points both groups see, with the pixel where each view sees them.
  std::vector<std::vector<std::pair<Eigen::Vector2d, int>>> seen(nv);
  // "links": tie points whose track holds aerial and terrestrial observations. The sfm stage
  // verified them as the same surface point (on tiny7 95 % of the aerial observations lie within
  // 1 px of the true ray), so the colours differ by the campaigns only. The projection test of
  // "surface_points" pairs a façade point with whatever an aerial view shows in front of it
  // wherever the sparse z-buffer has a hole: on tiny7b its tables cut the held-out ΔE76 by 5 %.
  std::string source = options.source;
  if (source == "links") {
    std::vector<char> link(model.points.size(), 0);
    for (size_t p = 0; p < model.points.size(); ++p) {
      bool aerial = false, ground = false;
      for (int v : model.points[p].views) (terrestrial(v) ? ground : aerial) = true;
      link[p] = aerial && ground &&
                static_cast<int>(model.points[p].views.size()) >= options.min_link_track_length;
      summary.link_points += link[p];
    }
    if (summary.link_points >= options.min_link_points) {
      for (size_t v = 0; v < nv; ++v) {
        for (const auto& [px, p] : model.views[v].observations) {
          if (link[p]) seen[v].emplace_back(px, p);
        }
      }
    } else {
      source = "surface_points";  // a block the sfm stage could not link: fall back
    }
  }
  summary.source_used = source;
  // "surface_points": a point counts as seen by a view when it projects inside it in front of the
  // view's nearest sparse surface (coarse z-buffer of every sparse point, as select's occlusion
  // test).
  constexpr int kCell = 8;
  if (source == "surface_points") {
    tbb::parallel_for(size_t{0}, nv, [&](size_t v) {
      const ModelView& view = model.views[v];
      const int cols = (view.intrinsics.width + kCell - 1) / kCell;
      const int rows = (view.intrinsics.height + kCell - 1) / kCell;
      std::vector<float> zbuf(static_cast<size_t>(cols) * rows,
                              std::numeric_limits<float>::infinity());
      std::vector<std::pair<Eigen::Vector2d, std::pair<int, float>>> hits;
      for (size_t p = 0; p < model.points.size(); ++p) {
        const double z = view.pose.CamFromWorld(model.points[p].xyz).z();
        if (!(z > 0)) continue;
        std::optional<Eigen::Vector2d> px =
            sfm::ProjectWorldPoint(view.intrinsics, view.pose, model.points[p].xyz);
        if (!px || px->x() < 1 || px->y() < 1 || px->x() >= view.intrinsics.width - 1 ||
            px->y() >= view.intrinsics.height - 1) {
          continue;
        }
        float& slot =
            zbuf[static_cast<int>(px->y() / kCell) * cols + static_cast<int>(px->x() / kCell)];
        slot = std::min(slot, static_cast<float>(z));
        hits.push_back({*px, {static_cast<int>(p), static_cast<float>(z)}});
      }
      for (const auto& [px, pz] : hits) {
        const float nearest =
            zbuf[static_cast<int>(px.y() / kCell) * cols + static_cast<int>(px.x() / kCell)];
        if (pz.second <= nearest + std::max(0.5f, 0.03f * nearest))
          seen[v].emplace_back(px, pz.first);
      }
    });
  }
  std::vector<char> covisible(model.points.size(), 0);
  {
    std::vector<char> by_aerial(model.points.size(), 0), by_ground(model.points.size(), 0);
    for (size_t v = 0; v < nv; ++v) {
      for (const auto& [px, p] : seen[v])
        (terrestrial(static_cast<int>(v)) ? by_ground : by_aerial)[p] = 1;
    }
    for (size_t p = 0; p < model.points.size(); ++p) {
      covisible[p] = by_aerial[p] && by_ground[p];
      summary.surface_points += covisible[p];
    }
  }
  // Per view: samples at those points, and (source "images") its histogram.
  std::vector<std::vector<Sample>> samples(nv);
  std::vector<Histogram> image_hist(nv, Histogram{});
  std::vector<absl::Status> status(nv);
  tbb::parallel_for(size_t{0}, nv, [&](size_t v) {
    const ModelView& view = model.views[v];
    const api::Image* image = api::FindImage(block, view.file);
    cv::Mat pixels = cv::imread((dataset_dir / view.file).string(), cv::IMREAD_COLOR);
    if (pixels.empty() || image == nullptr) {
      status[v] = absl::InvalidArgumentError(absl::StrCat(view.file, ": cannot read"));
      return;
    }
    absl::StatusOr<cv::Mat> mask =
        dense::ReadMask(block, *image, dataset_dir, pixels.size(), pixels.size());
    if (!mask.ok()) {
      status[v] = mask.status();
      return;
    }
    // Mean over a footprint of the same size on the surface in every view (aerial pixels are
    // ~10× larger than terrestrial ones: a single pixel of brick is mortar in one, brick in the
    // other) and larger than the pose disagreement between the two blocks, over the unmasked
    // pixels only: the footprint of a link on the road beside the MMS car's bonnet (radius up
    // to 25 px) took the white bonnet into the road's colour, and those were most of small7's
    // worst MMS pairs.
    cv::Mat usable(pixels.size(), CV_8U, cv::Scalar(1));
    if (!mask->empty()) usable = *mask == 255;
    usable &= cv::Scalar(1);
    cv::Mat masked_pixels;
    pixels.copyTo(masked_pixels, usable);
    cv::Mat integral, usable_integral;
    cv::integral(masked_pixels, integral, CV_64F);
    cv::integral(usable, usable_integral, CV_64F);
    const double f = 0.5 * (view.intrinsics.fx() + view.intrinsics.fy());
    for (const auto& [xy, p] : seen[v]) {
      if (!covisible[p]) continue;
      const double depth = view.pose.CamFromWorld(model.points[p].xyz).z();
      const int radius =
          std::clamp(static_cast<int>(std::lround(options.footprint_m / 2 * f / depth)), 1, 25);
      const int col = static_cast<int>(std::floor(xy.x())),
                row = static_cast<int>(std::floor(xy.y()));
      const int c0 = std::max(0, col - radius), c1 = std::min(pixels.cols, col + radius + 1);
      const int r0 = std::max(0, row - radius), r1 = std::min(pixels.rows, row + radius + 1);
      if (c1 <= c0 || r1 <= r0) continue;
      const cv::Vec3d sum = integral.at<cv::Vec3d>(r1, c1) - integral.at<cv::Vec3d>(r0, c1) -
                            integral.at<cv::Vec3d>(r1, c0) + integral.at<cv::Vec3d>(r0, c0);
      const double n = usable_integral.at<double>(r1, c1) - usable_integral.at<double>(r0, c1) -
                       usable_integral.at<double>(r1, c0) + usable_integral.at<double>(r0, c0);
      if (n < 0.5 * (c1 - c0) * (r1 - r0)) continue;  // mostly masked
      samples[v].push_back({.point = p,
                            .view = static_cast<int>(v),
                            .bgr = cv::Vec3b(cv::saturate_cast<uint8_t>(sum[0] / n),
                                             cv::saturate_cast<uint8_t>(sum[1] / n),
                                             cv::saturate_cast<uint8_t>(sum[2] / n))});
    }
    if (options.source == "images") {
      for (int r = 0; r < pixels.rows; r += options.sample_step_px) {
        for (int c = 0; c < pixels.cols; c += options.sample_step_px) {
          if (!mask->empty() && mask->at<uint8_t>(r, c) != 255) continue;
          Add(&image_hist[v], pixels.at<cv::Vec3b>(r, c));
        }
      }
    }
  });
  for (const absl::Status& s : status) {
    if (!s.ok()) return s;
  }
  progress.Report(0.6, "fitting tables");
  // Aerial mean colour per tie point.
  std::vector<cv::Vec3f> aerial_sum(model.points.size(), cv::Vec3f(0, 0, 0));
  std::vector<int> aerial_n(model.points.size(), 0);
  for (size_t v = 0; v < nv; ++v) {
    if (terrestrial(v)) continue;
    for (const Sample& s : samples[v]) {
      aerial_sum[s.point] += cv::Vec3f(s.bgr[0], s.bgr[1], s.bgr[2]);
      ++aerial_n[s.point];
    }
  }
  auto aerial_mean = [&](int p) { return aerial_sum[p] / static_cast<float>(aerial_n[p]); };
  auto to_bgr = [](const cv::Vec3f& f) {
    return cv::Vec3b(cv::saturate_cast<uint8_t>(f[0]), cv::saturate_cast<uint8_t>(f[1]),
                     cv::saturate_cast<uint8_t>(f[2]));
  };
  // Tables for every terrestrial view from the tie points accepted by `use`.
  auto fit = [&](auto use) {
    std::map<api::Platform, Histogram> src, ref;
    std::vector<Histogram> view_src(nv, Histogram{}), view_ref(nv, Histogram{});
    std::vector<int> view_n(nv, 0);
    Histogram aerial_images{};
    std::map<api::Platform, Histogram> platform_images;
    for (size_t v = 0; v < nv; ++v) {
      const api::Platform platform = model.views[v].platform;
      if (options.source == "images") {
        Histogram& h = terrestrial(v) ? platform_images[platform] : aerial_images;
        for (int ch = 0; ch < 3; ++ch) {
          for (int i = 0; i < 256; ++i) h[ch][i] += image_hist[v][ch][i];
        }
        continue;
      }
      if (!terrestrial(v)) continue;
      for (const Sample& s : samples[v]) {
        if (!use(s.point) || aerial_n[s.point] == 0) continue;
        Add(&src[platform], s.bgr);
        Add(&ref[platform], to_bgr(aerial_mean(s.point)));
        Add(&view_src[v], s.bgr);
        Add(&view_ref[v], to_bgr(aerial_mean(s.point)));
        ++view_n[v];
      }
    }
    std::map<api::Platform, ColourLut> platform_lut;
    std::vector<ColourLut> out(nv);
    for (size_t v = 0; v < nv; ++v) {
      if (!terrestrial(v)) {
        out[v] = IdentityLut();
        continue;
      }
      const api::Platform platform = model.views[v].platform;
      if (!platform_lut.count(platform)) {
        platform_lut[platform] = options.source == "images"
                                     ? MakeLut(platform_images[platform], aerial_images)
                                     : MakeLut(src[platform], ref[platform]);
      }
      if (options.scope == "image" && options.source == "images") {
        out[v] = MakeLut(image_hist[v], aerial_images);
      } else if (options.scope == "image" && view_n[v] >= options.min_image_samples) {
        out[v] = MakeLut(view_src[v], view_ref[v]);
      } else {
        out[v] = platform_lut[platform];
      }
    }
    return out;
  };
  for (size_t v = 0; v < nv; ++v) {
    if (!terrestrial(v)) continue;
    summary.samples_per_platform[std::string(api::PlatformName(model.views[v].platform))] +=
        static_cast<int>(samples[v].size());
  }
  // Per point accepted by `use`: ΔE76 between its aerial colour and its terrestrial colour
  // (mean over its terrestrial samples) as recorded and through `tables`; NaN where it has none.
  struct PointDeltaE {
    std::vector<double> before, after;
  };
  // `platform`: only that platform's samples (nullopt: every terrestrial one).
  auto delta_e = [&](const std::vector<ColourLut>& tables, auto use,
                     std::optional<api::Platform> platform = std::nullopt) {
    const size_t np = model.points.size();
    std::vector<cv::Vec3f> raw(np, cv::Vec3f(0, 0, 0)), mapped(np, cv::Vec3f(0, 0, 0));
    std::vector<int> n(np, 0);
    for (size_t v = 0; v < nv; ++v) {
      if (!terrestrial(v) || (platform && model.views[v].platform != *platform)) continue;
      for (const Sample& s : samples[v]) {
        if (!use(s.point)) continue;
        const cv::Vec3b m(tables[v].at<cv::Vec3b>(0, s.bgr[0])[0],
                          tables[v].at<cv::Vec3b>(0, s.bgr[1])[1],
                          tables[v].at<cv::Vec3b>(0, s.bgr[2])[2]);
        raw[s.point] += cv::Vec3f(s.bgr[0], s.bgr[1], s.bgr[2]);
        mapped[s.point] += cv::Vec3f(m[0], m[1], m[2]);
        ++n[s.point];
      }
    }
    PointDeltaE out{std::vector<double>(np, std::nan("")), std::vector<double>(np, std::nan(""))};
    for (size_t p = 0; p < np; ++p) {
      if (n[p] == 0 || aerial_n[p] == 0) continue;
      const cv::Vec3f a = ToLab(aerial_mean(static_cast<int>(p)));
      out.before[p] = cv::norm(a - ToLab(raw[p] / static_cast<float>(n[p])));
      out.after[p] = cv::norm(a - ToLab(mapped[p] / static_cast<float>(n[p])));
    }
    return out;
  };
  // Robust tables: fitted on `use`, then again without the pairs the first tables leave far
  // apart (more than 2.5 × their median ΔE76, at least 10): surface that changed between the
  // campaigns rather than the camera's response to it. On small7 the MMS links lie on the road,
  // where the aerial campaign's morning shadows and cars differ from the MMS afternoon's.
  auto fit_robust = [&](auto use) {
    const std::vector<ColourLut> first = fit(use);
    const PointDeltaE d = delta_e(first, use);
    std::vector<double> finite;
    for (double e : d.after) {
      if (std::isfinite(e)) finite.push_back(e);
    }
    if (finite.size() < 10) return first;
    std::nth_element(finite.begin(), finite.begin() + finite.size() / 2, finite.end());
    const double limit = std::max(10.0, 2.5 * finite[finite.size() / 2]);
    return fit([&](int p) { return use(p) && !(d.after[p] > limit); });
  };
  // The held-out figure: tables from even points, ΔE76 on odd points.
  const std::vector<ColourLut> train = fit_robust([](int p) { return p % 2 == 0; });
  auto held_out_figure = [&](std::optional<api::Platform> platform) {
    const PointDeltaE held_out = delta_e(train, [](int p) { return p % 2 == 1; }, platform);
    DeltaE76Figure figure;
    double before = 0, after = 0;
    std::vector<double> after_values;
    for (size_t p = 0; p < model.points.size(); ++p) {
      if (!std::isfinite(held_out.after[p])) continue;
      before += held_out.before[p];
      after += held_out.after[p];
      after_values.push_back(held_out.after[p]);
    }
    figure.points = static_cast<int>(after_values.size());
    if (figure.points > 0) {
      figure.before = before / figure.points;
      figure.after = after / figure.points;
      figure.reduction = before > 0 ? 1 - after / before : 0;
      std::nth_element(after_values.begin(), after_values.begin() + figure.points / 2,
                       after_values.end());
      figure.after_median = after_values[figure.points / 2];
    }
    return figure;
  };
  const DeltaE76Figure overall = held_out_figure(std::nullopt);
  summary.evaluation_points = overall.points;
  summary.delta_e76_before = overall.before;
  summary.delta_e76_after = overall.after;
  summary.delta_e76_reduction = overall.reduction;
  summary.delta_e76_after_median = overall.after_median;
  for (const api::Platform platform : {api::Platform::kMms, api::Platform::kBackpack}) {
    const DeltaE76Figure figure = held_out_figure(platform);
    if (figure.points > 0) {
      summary.delta_e76_by_platform[std::string(api::PlatformName(platform))] = figure;
    }
  }
  // The tables written: fitted on every tie point.
  const std::vector<ColourLut> all = fit_robust([](int) { return true; });
  for (size_t v = 0; v < nv; ++v) {
    if (terrestrial(v)) (*luts)[model.views[v].file] = all[v];
  }
  summary.images = static_cast<int>(luts->size());
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

nlohmann::json EqualizeSummary::ToJson() const {
  nlohmann::json by_platform = nlohmann::json::object();
  for (const auto& [platform, f] : delta_e76_by_platform) {
    by_platform[platform] = {{"points", f.points},
                             {"before", f.before},
                             {"after", f.after},
                             {"after_median", f.after_median},
                             {"reduction", f.reduction}};
  }
  return {{"enabled", enabled},
          {"source", source},
          {"source_used", source_used},
          {"scope", scope},
          {"link_points", link_points},
          {"surface_points", surface_points},
          {"samples_per_platform", samples_per_platform},
          {"evaluation_points", evaluation_points},
          {"delta_e76_before", delta_e76_before},
          {"delta_e76_after", delta_e76_after},
          {"delta_e76_reduction", delta_e76_reduction},
          {"delta_e76_after_median", delta_e76_after_median},
          {"delta_e76_by_platform", by_platform},
          {"images", images},
          {"seconds", seconds}};
}

absl::Status WriteLuts(const std::filesystem::path& file,
                       const std::map<std::string, ColourLut>& luts) {
  // {"format": "citymesh-luts/1", "channels": "rgb", "images": {file: [[r×256], [g], [b]]}}
  nlohmann::json images = nlohmann::json::object();
  for (const auto& [name, lut] : luts) {
    nlohmann::json channels = nlohmann::json::array();
    for (int ch : {2, 1, 0}) {
      std::vector<int> t(256);
      for (int i = 0; i < 256; ++i) t[i] = lut.at<cv::Vec3b>(0, i)[ch];
      channels.push_back(t);
    }
    images[name] = channels;
  }
  const nlohmann::json j = {{"format", "citymesh-luts/1"}, {"channels", "rgb"}, {"images", images}};
  return core::WriteFileAtomically(file, j.dump());
}

absl::StatusOr<std::map<std::string, ColourLut>> ReadLuts(const std::filesystem::path& file) {
  std::map<std::string, ColourLut> luts;
  std::error_code ec;
  if (!std::filesystem::exists(file, ec)) return luts;
  try {
    const nlohmann::json j = nlohmann::json::parse(std::ifstream(file));
    if (j.at("format") != "citymesh-luts/1") {
      return absl::InvalidArgumentError(
          absl::StrCat(file.string(), ": format is not citymesh-luts/1"));
    }
    for (const auto& [name, channels] : j.at("images").items()) {
      ColourLut lut(1, 256, CV_8UC3);
      if (channels.size() != 3) {
        return absl::InvalidArgumentError(
            absl::StrCat(file.string(), ": ", name, ": expected 3 tables"));
      }
      for (int k = 0; k < 3; ++k) {
        const nlohmann::json& t = channels.at(k);
        if (t.size() != 256) {
          return absl::InvalidArgumentError(absl::StrCat(
              file.string(), ": ", name, ": a table has ", t.size(), " entries, expected 256"));
        }
        for (int i = 0; i < 256; ++i) {
          lut.at<cv::Vec3b>(0, i)[2 - k] = cv::saturate_cast<uint8_t>(t.at(i).get<int>());
        }
      }
      luts[name] = lut;
    }
  } catch (const nlohmann::json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(file.string(), ": ", e.what()));
  }
  return luts;
}

}  // namespace citymesh::preprocess
