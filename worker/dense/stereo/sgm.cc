#include "worker/dense/stereo/sgm.h"

#include <sys/mman.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <memory>
#include <vector>

#include "absl/strings/str_cat.h"
#include "opencv2/calib3d.hpp"
#include "opencv2/imgproc.hpp"

namespace citymesh::dense {
namespace {

// Aggregated path costs stay far below this: L ≤ C_max + P2 ≤ 255 + 2000 (Check bounds P2).
constexpr int16_t kInfCost = 16000;

// Uninitialised buffer for the W·H·D volumes, 2 MiB aligned and marked for transparent huge
// pages: with 4 KiB pages the first touch of the ~1 GB of an Aloe-sized pair cost more page-fault
// time (3.4 s measured) than the matching itself.
template <typename T>
class Volume {
 public:
  explicit Volume(size_t n) {
    constexpr size_t kAlign = size_t(2) << 20;
    const size_t bytes = (n * sizeof(T) + kAlign - 1) / kAlign * kAlign;
    void* p = std::aligned_alloc(kAlign, bytes);
    if (p == nullptr) throw std::bad_alloc();
#ifdef MADV_HUGEPAGE
    madvise(p, bytes, MADV_HUGEPAGE);
#endif
    data_.reset(static_cast<T*>(p));
  }
  T* data() { return data_.get(); }
  void reset() { data_.reset(); }

 private:
  struct Free {
    void operator()(T* p) const { std::free(p); }
  };
  std::unique_ptr<T, Free> data_;
};

absl::Status Bad(const char* field, const std::string& rule) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": ", rule));
}

// 64-bit census code per pixel: one bit per window pixel (row-major, centre skipped) that is
// darker than the centre. Borders replicate, so codes exist for every pixel.
cv::Mat Census(const cv::Mat& image, int cw, int ch) {
  const int rx = cw / 2, ry = ch / 2;
  cv::Mat padded;
  cv::copyMakeBorder(image, padded, ry, ry, rx, rx, cv::BORDER_REPLICATE);
  cv::Mat codes(image.rows, image.cols, CV_64F);  // bit pattern stored in 8-byte cells
  cv::parallel_for_(cv::Range(0, image.rows), [&](const cv::Range& range) {
    for (int y = range.start; y < range.end; ++y) {
      uint64_t* out = codes.ptr<uint64_t>(y);
      for (int x = 0; x < image.cols; ++x) {
        const uint8_t centre = padded.at<uint8_t>(y + ry, x + rx);
        uint64_t code = 0;
        for (int dy = 0; dy < ch; ++dy) {
          const uint8_t* row = padded.ptr<uint8_t>(y + dy) + x;
          for (int dx = 0; dx < cw; ++dx) {
            if (dy == ry && dx == rx) continue;
            code = (code << 1) | (row[dx] < centre ? 1u : 0u);
          }
        }
        out[x] = code;
      }
    }
  });
  return codes;
}

cv::Mat ValidMask(const cv::Mat& mask, cv::Size size) {
  if (mask.empty()) return cv::Mat(size, CV_8U, cv::Scalar(255));
  return mask == 255;
}

// Matching costs of one row. Compiled with and without the POPCNT instruction (and AVX2), and
// chosen at load time: the generic __builtin_popcountll is a library call and made this loop
// several times slower.
__attribute__((target_clones("arch=haswell", "popcnt", "default"))) void CostRow(
    const uint64_t* cl, const uint64_t* cr, const uint8_t* rok, const int16_t* gl,
    const int16_t* gr, int w, int num_d, int min_d, int max_cost, double gradient_weight,
    int gradient_clamp, uint8_t* out) {
  for (int x = 0; x < w; ++x) {
    uint8_t* c = out + size_t(x) * num_d;
    for (int d = 0; d < num_d; ++d) {
      const int xr = x - (d + min_d);
      if (xr < 0 || xr >= w || !rok[xr]) {
        c[d] = static_cast<uint8_t>(max_cost);
        continue;
      }
      int v = __builtin_popcountll(cl[x] ^ cr[xr]);
      if (gl != nullptr) {
        const int g = std::min(gradient_clamp, std::abs(gl[x] - gr[xr]) / 4);
        v += static_cast<int>(gradient_weight * g);
      }
      c[d] = static_cast<uint8_t>(std::min(v, max_cost));
    }
  }
}

// One step of a path: cur[d] = c[d] + min(prev[d], prev[d±1] + p1, prev_min + p2) − prev_min,
// added to sum. prev and cur have one padding cell on each side holding kInfCost. Returns
// min_d cur[d]. Written so GCC vectorises it over d.
inline int16_t PathStep(const uint8_t* __restrict c, const int16_t* __restrict prev,
                        int16_t prev_min, int16_t p1, int16_t p2, int16_t* __restrict cur,
                        uint16_t* __restrict sum, int num_d) {
  const int16_t jump = static_cast<int16_t>(prev_min + p2);
  int16_t cur_min = kInfCost;
  for (int d = 0; d < num_d; ++d) {
    int16_t v =
        std::min<int16_t>(prev[d + 1], static_cast<int16_t>(std::min(prev[d], prev[d + 2]) + p1));
    v = std::min(v, jump);
    const int16_t l = static_cast<int16_t>(c[d] + v - prev_min);
    cur[d + 1] = l;
    sum[d] = static_cast<uint16_t>(sum[d] + l);
    cur_min = std::min(cur_min, l);
  }
  return cur_min;
}

// First pixel of a path: the path cost is the matching cost.
inline int16_t PathStart(const uint8_t* __restrict c, int16_t* __restrict cur,
                         uint16_t* __restrict sum, int num_d) {
  int16_t cur_min = kInfCost;
  for (int d = 0; d < num_d; ++d) {
    cur[d + 1] = c[d];
    sum[d] = static_cast<uint16_t>(sum[d] + c[d]);
    cur_min = std::min<int16_t>(cur_min, c[d]);
  }
  return cur_min;
}

struct Penalties {
  int16_t p1;
  int p2;
  double scale;  // p2_gradient_scale
  int16_t P2(int intensity_step) const {
    if (scale <= 0) return static_cast<int16_t>(p2);
    const int reduced = static_cast<int>(p2 / (1.0 + std::abs(intensity_step) / scale));
    return static_cast<int16_t>(std::max<int>(p1 + 1, reduced));
  }
};

// The SIMD width matters most in the loops below (path steps, winner search): each is compiled
// for Haswell (AVX2) and for baseline x86-64 and chosen at load time. AVX2 halved the
// aggregation time on the benchmark machine.
#define CITYMESH_SGM_CLONES __attribute__((target_clones("arch=haswell", "default")))

// Both horizontal paths of one row; also clears the row of `sum` first (it is allocated
// uninitialised and this pass runs first).
CITYMESH_SGM_CLONES void HorizontalRow(const uint8_t* img, const uint8_t* cost, uint16_t* sum,
                                       int w, int num_d, Penalties pen, int16_t* a, int16_t* b) {
  std::memset(sum, 0, size_t(w) * num_d * sizeof(uint16_t));
  for (int dir = 0; dir < 2; ++dir) {
    int16_t* prev = a;
    int16_t* cur = b;
    int16_t prev_min = 0;
    for (int i = 0; i < w; ++i) {
      const int x = dir == 0 ? i : w - 1 - i;
      const size_t offset = size_t(x) * num_d;
      if (i == 0) {
        prev_min = PathStart(cost + offset, cur, sum + offset, num_d);
      } else {
        const int xp = dir == 0 ? x - 1 : x + 1;
        prev_min = PathStep(cost + offset, prev, prev_min, pen.p1, pen.P2(img[x] - img[xp]), cur,
                            sum + offset, num_d);
      }
      std::swap(prev, cur);
    }
  }
}

// Adds the two horizontal paths (left→right, right→left) of every row to `sum`.
void AggregateHorizontal(const cv::Mat& left, const uint8_t* cost, uint16_t* sum, int num_d,
                         const Penalties& pen) {
  const int w = left.cols;
  cv::parallel_for_(cv::Range(0, left.rows), [&](const cv::Range& range) {
    std::vector<int16_t> a(num_d + 2, kInfCost), b(num_d + 2, kInfCost);
    for (int y = range.start; y < range.end; ++y) {
      const size_t offset = size_t(y) * w * num_d;
      HorizontalRow(left.ptr<uint8_t>(y), cost + offset, sum + offset, w, num_d, pen, a.data(),
                    b.data());
    }
  });
}

// Pixels [x0, x1) of row y for the nd directions dxs of a vertical sweep (see below).
CITYMESH_SGM_CLONES void VerticalSpan(const uint8_t* img, const uint8_t* img_prev,
                                      const uint8_t* cost_row, uint16_t* sum_row, int x0, int x1,
                                      int w, int num_d, Penalties pen, const int* dxs, int nd,
                                      const int16_t* prev, const int16_t* prev_min, int16_t* cur,
                                      int16_t* cur_min) {
  const int stride = num_d + 2;
  for (int x = x0; x < x1; ++x) {
    const size_t offset = size_t(x) * num_d;
    for (int k = 0; k < nd; ++k) {
      const int xp = x - dxs[k];
      int16_t* out = cur + (size_t(k) * w + x) * stride;
      if (img_prev == nullptr || xp < 0 || xp >= w) {
        cur_min[size_t(k) * w + x] = PathStart(cost_row + offset, out, sum_row + offset, num_d);
      } else {
        const int16_t* in = prev + (size_t(k) * w + xp) * stride;
        cur_min[size_t(k) * w + x] =
            PathStep(cost_row + offset, in, prev_min[size_t(k) * w + xp], pen.p1,
                     pen.P2(img[x] - img_prev[xp]), out, sum_row + offset, num_d);
      }
    }
  }
}

// Adds the paths coming from above (dy = +1) or below (dy = −1): straight and, with diagonals,
// the two diagonal ones. Rows are swept in order; within a row every pixel depends only on the
// previous row, so the row is split among threads.
void AggregateVertical(const cv::Mat& left, const uint8_t* cost, uint16_t* sum, int num_d,
                       const Penalties& pen, int dy, bool diagonals) {
  const int w = left.cols, h = left.rows;
  const int stride = num_d + 2;
  std::vector<int> dxs = {0};
  if (diagonals) dxs = {0, 1, -1};
  const int nd = static_cast<int>(dxs.size());
  std::vector<int16_t> prev(size_t(nd) * w * stride, kInfCost), cur(prev.size(), kInfCost);
  std::vector<int16_t> prev_min(size_t(nd) * w, 0), cur_min(prev_min.size(), 0);
  for (int i = 0; i < h; ++i) {
    const int y = dy > 0 ? i : h - 1 - i;
    const uint8_t* img = left.ptr<uint8_t>(y);
    const uint8_t* img_prev = i > 0 ? left.ptr<uint8_t>(y - dy) : nullptr;
    const size_t offset = size_t(y) * w * num_d;
    cv::parallel_for_(
        cv::Range(0, w),
        [&](const cv::Range& range) {
          VerticalSpan(img, img_prev, cost + offset, sum + offset, range.start, range.end, w, num_d,
                       pen, dxs.data(), nd, prev.data(), prev_min.data(), cur.data(),
                       cur_min.data());
        },
        4);
    std::swap(prev, cur);
    std::swap(prev_min, cur_min);
  }
}

// Winner search of one row. Costs and indices are packed as (S << 10) | d in 32 bits, so one
// vectorised min gives both the minimum and its (smallest) index. Per pixel: best[x] = index,
// second[x] = smallest S outside best ± 1 (for the uniqueness test); right_best[xr] = the
// packed minimum over the left pixels that map onto right pixel xr (the right view's winner).
CITYMESH_SGM_CLONES void WinnerRow(const uint16_t* sum_row, int w, int num_d, int min_d, int* best,
                                   uint16_t* second, uint32_t* right_best) {
  for (int xr = 0; xr < w; ++xr) right_best[xr] = 0xFFFFFFFFu;
  for (int x = 0; x < w; ++x) {
    const uint16_t* s = sum_row + size_t(x) * num_d;
    uint32_t packed = 0xFFFFFFFFu;
    for (int d = 0; d < num_d; ++d) packed = std::min(packed, (uint32_t(s[d]) << 10) | uint32_t(d));
    const int b = static_cast<int>(packed & 1023u);
    best[x] = b;
    uint16_t m = 0xFFFF;
    for (int d = 0; d < b - 1; ++d) m = std::min(m, s[d]);
    for (int d = b + 2; d < num_d; ++d) m = std::min(m, s[d]);
    second[x] = m;
    // Right pixel xr = x − min_d − d for d in [d_lo, d_hi].
    const int d_lo = std::max(0, x - min_d - (w - 1)), d_hi = std::min(num_d - 1, x - min_d);
    for (int d = d_lo; d <= d_hi; ++d) {
      uint32_t& r = right_best[x - min_d - d];
      r = std::min(r, (uint32_t(s[d]) << 10) | uint32_t(d));
    }
  }
}

// Median of the valid disparities in a (2r+1)² window, only at valid pixels.
cv::Mat MaskedMedian(const cv::Mat& disp, int r) {
  cv::Mat out = disp.clone();
  cv::parallel_for_(cv::Range(0, disp.rows), [&](const cv::Range& range) {
    std::vector<float> values;
    for (int y = range.start; y < range.end; ++y) {
      for (int x = 0; x < disp.cols; ++x) {
        if (disp.at<float>(y, x) < 0) continue;
        values.clear();
        for (int v = std::max(0, y - r); v <= std::min(disp.rows - 1, y + r); ++v) {
          for (int u = std::max(0, x - r); u <= std::min(disp.cols - 1, x + r); ++u) {
            const float d = disp.at<float>(v, u);
            if (d >= 0) values.push_back(d);
          }
        }
        std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
        out.at<float>(y, x) = values[values.size() / 2];
      }
    }
  });
  return out;
}

// Fills invalid pixels from the nearest valid disparity in 8 directions (Hirschmüller 2008,
// §3.4.3 with 8 instead of 16 directions): an occluded pixel (its match is hidden behind a
// nearer surface in the right image) takes the second-lowest value, i.e. the background; other
// invalid pixels (mismatches) take the median. Masked pixels stay invalid.
cv::Mat FillHoles(const cv::Mat& disp, const cv::Mat& occluded, const cv::Mat& usable) {
  cv::Mat out = disp.clone();
  static constexpr int kDirs[8][2] = {{1, 0}, {-1, 0},  {0, 1},  {0, -1},
                                      {1, 1}, {-1, -1}, {1, -1}, {-1, 1}};
  cv::parallel_for_(cv::Range(0, disp.rows), [&](const cv::Range& range) {
    std::vector<float> found;
    for (int y = range.start; y < range.end; ++y) {
      for (int x = 0; x < disp.cols; ++x) {
        if (disp.at<float>(y, x) >= 0 || !usable.at<uint8_t>(y, x)) continue;
        found.clear();
        for (const auto& dir : kDirs) {
          int u = x + dir[0], v = y + dir[1];
          while (u >= 0 && v >= 0 && u < disp.cols && v < disp.rows) {
            const float d = disp.at<float>(v, u);
            if (d >= 0) {
              found.push_back(d);
              break;
            }
            u += dir[0];
            v += dir[1];
          }
        }
        if (found.empty()) continue;
        std::sort(found.begin(), found.end());
        const bool occ = occluded.at<uint8_t>(y, x) != 0;
        out.at<float>(y, x) =
            occ ? found[std::min<size_t>(1, found.size() - 1)] : found[found.size() / 2];
      }
    }
  });
  return out;
}

}  // namespace

absl::Status SgmOptions::Check() const {
  if (num_disparities < 8 || num_disparities % 8 != 0 || num_disparities > 1024) {
    return Bad("num_disparities", "must be a multiple of 8 in [8, 1024]");
  }
  if (min_disparity_px < 0 || min_disparity_px > 8192) {
    return Bad("min_disparity_px", "must be in [0, 8192] (rectification shifts the range)");
  }
  if (census_width < 3 || census_width % 2 == 0) return Bad("census_width", "must be odd and >= 3");
  if (census_height < 3 || census_height % 2 == 0) {
    return Bad("census_height", "must be odd and >= 3");
  }
  if (census_width * census_height - 1 > 64) {
    return Bad("census_width", "census_width * census_height - 1 must be <= 64 (one 64-bit code)");
  }
  if (!(gradient_weight >= 0 && gradient_weight <= 8)) {
    return Bad("gradient_weight", "must be in [0, 8]");
  }
  if (gradient_clamp < 1 || gradient_clamp > 255)
    return Bad("gradient_clamp", "must be in [1, 255]");
  if (p1 < 1 || p1 > 500) return Bad("p1", "must be in [1, 500]");
  if (p2 <= p1 || p2 > 2000) return Bad("p2", "must be > p1 and <= 2000");
  if (!(p2_gradient_scale >= 0)) return Bad("p2_gradient_scale", "must be >= 0");
  if (!(prefilter_sigma_px >= 0 && prefilter_sigma_px <= 5)) {
    return Bad("prefilter_sigma_px", "must be in [0, 5]");
  }
  if (!(sigma_scale > 0)) return Bad("sigma_scale", "must be > 0");
  if (!(sigma_floor_px > 0)) return Bad("sigma_floor_px", "must be > 0");
  if (num_paths != 4 && num_paths != 8) return Bad("num_paths", "must be 4 or 8");
  if (!(uniqueness_ratio >= 0 && uniqueness_ratio < 1)) {
    return Bad("uniqueness_ratio", "must be in [0, 1)");
  }
  if (lr_max_diff_px > 64) return Bad("lr_max_diff_px", "must be <= 64 (negative = off)");
  if (speckle_window_px < 0) return Bad("speckle_window_px", "must be >= 0");
  if (!(speckle_range_px >= 0)) return Bad("speckle_range_px", "must be >= 0");
  if (median_size_px != 1 && median_size_px != 3 && median_size_px != 5) {
    return Bad("median_size_px", "must be 1, 3 or 5");
  }
  return absl::OkStatus();
}

absl::StatusOr<SgmResult> ComputeSgm(const SgmOptions& options, const cv::Mat& left,
                                     const cv::Mat& right, const cv::Mat& left_mask,
                                     const cv::Mat& right_mask) {
  const auto start = std::chrono::steady_clock::now();
  if (absl::Status st = options.Check(); !st.ok()) return st;
  if (left.empty() || left.type() != CV_8UC1 || right.type() != CV_8UC1 ||
      left.size() != right.size()) {
    return absl::InvalidArgumentError("left and right must be non-empty 8-bit grey of one size");
  }
  if (left.cols < options.census_width || left.rows < options.census_height) {
    return absl::InvalidArgumentError("images are smaller than the census window");
  }
  for (const cv::Mat* m : {&left_mask, &right_mask}) {
    if (!m->empty() && (m->type() != CV_8UC1 || m->size() != left.size())) {
      return absl::InvalidArgumentError("masks must be 8-bit single channel of the image size");
    }
  }
  const int w = left.cols, h = left.rows, num_d = options.num_disparities;
  const int min_d = options.min_disparity_px;
  const cv::Mat left_ok = ValidMask(left_mask, left.size());
  const cv::Mat right_ok = ValidMask(right_mask, right.size());

  // --- matching cost C(y, x, d), uint8 ---
  cv::Mat left_f = left, right_f = right;
  if (options.prefilter_sigma_px > 0) {
    cv::GaussianBlur(left, left_f, cv::Size(), options.prefilter_sigma_px);
    cv::GaussianBlur(right, right_f, cv::Size(), options.prefilter_sigma_px);
  }
  const cv::Mat census_l = Census(left_f, options.census_width, options.census_height);
  const cv::Mat census_r = Census(right_f, options.census_width, options.census_height);
  cv::Mat grad_l, grad_r;
  if (options.gradient_weight > 0) {
    cv::Sobel(left, grad_l, CV_16S, 1, 0, 3);
    cv::Sobel(right, grad_r, CV_16S, 1, 0, 3);
  }
  const int census_bits = options.census_width * options.census_height - 1;
  const int max_cost = std::min(
      255, census_bits + static_cast<int>(options.gradient_weight * options.gradient_clamp));
  Volume<uint8_t> cost(size_t(w) * h * num_d);
  cv::parallel_for_(cv::Range(0, h), [&](const cv::Range& range) {
    for (int y = range.start; y < range.end; ++y) {
      CostRow(census_l.ptr<uint64_t>(y), census_r.ptr<uint64_t>(y), right_ok.ptr<uint8_t>(y),
              grad_l.empty() ? nullptr : grad_l.ptr<int16_t>(y),
              grad_r.empty() ? nullptr : grad_r.ptr<int16_t>(y), w, num_d, min_d, max_cost,
              options.gradient_weight, options.gradient_clamp, cost.data() + size_t(y) * w * num_d);
    }
  });

  // --- aggregation S = Σ_r L_r, uint16 ---
  Volume<uint16_t> sum(size_t(w) * h * num_d);
  const Penalties pen{static_cast<int16_t>(options.p1), options.p2, options.p2_gradient_scale};
  AggregateHorizontal(left, cost.data(), sum.data(), num_d, pen);
  AggregateVertical(left, cost.data(), sum.data(), num_d, pen, +1, options.num_paths == 8);
  AggregateVertical(left, cost.data(), sum.data(), num_d, pen, -1, options.num_paths == 8);
  cost.reset();

  // --- winner-takes-all (left and right), sub-pixel, uniqueness, σ ---
  SgmResult result;
  cv::Mat disp(h, w, CV_32F, cv::Scalar(-1));
  cv::Mat sigma(h, w, CV_32F, cv::Scalar(0));
  cv::Mat right_disp(h, w, CV_32S, cv::Scalar(-1));  // integer index d of the right view
  cv::parallel_for_(cv::Range(0, h), [&](const cv::Range& range) {
    std::vector<uint32_t> right_best(w);
    std::vector<int> bests(w);
    std::vector<uint16_t> seconds(w);
    for (int y = range.start; y < range.end; ++y) {
      const uint16_t* sum_row = sum.data() + size_t(y) * w * num_d;
      WinnerRow(sum_row, w, num_d, min_d, bests.data(), seconds.data(), right_best.data());
      int* rd = right_disp.ptr<int>(y);
      for (int xr = 0; xr < w; ++xr) {
        rd[xr] = right_best[xr] == 0xFFFFFFFFu ? -1 : static_cast<int>(right_best[xr] & 1023u);
      }
      for (int x = 0; x < w; ++x) {
        const uint16_t* s = sum_row + size_t(x) * num_d;
        const int best = bests[x];
        if (!left_ok.at<uint8_t>(y, x)) continue;
        // A winner at the border of the range usually means the true disparity lies outside.
        if (best == 0 || best == num_d - 1) continue;
        const int xr = x - (best + min_d);
        if (xr < 0 || xr >= w || !right_ok.at<uint8_t>(y, xr)) continue;
        if (seconds[x] < s[best] * (1.0 + options.uniqueness_ratio)) continue;
        const int a = s[best - 1], b = s[best], c = s[best + 1];
        const int curvature = a + c - 2 * b;
        // Equiangular (V) fit: census / SGM costs are closer to |Δd| than to Δd² around the
        // minimum, and the parabola's pixel locking is worse (measured on a 7.3 px shift: median
        // error 0.21 px with the parabola).
        const int rise = std::max(a, c) - b;
        const double offset = rise > 0 ? 0.5 * (a - c) / rise : 0.0;
        disp.at<float>(y, x) = static_cast<float>(best + offset);
        // Parabola model of the aggregated cost per path: σ² ∝ 1 / curvature.
        const double per_path = std::max(1.0, double(curvature) / options.num_paths);
        sigma.at<float>(y, x) = static_cast<float>(
            std::max(options.sigma_floor_px, options.sigma_scale / std::sqrt(per_path)));
      }
    }
  });
  sum.reset();

  // --- left-right consistency; occlusion flags for the hole filling ---
  cv::Mat occluded(h, w, CV_8U, cv::Scalar(0));
  if (options.lr_max_diff_px >= 0) {
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        float& d = disp.at<float>(y, x);
        if (d < 0) continue;
        const int xr = static_cast<int>(std::lround(x - (d + min_d)));
        if (xr < 0 || xr >= w) {
          d = -1;
          continue;
        }
        const int dr = right_disp.at<int>(y, xr);
        if (dr < 0 || std::abs(dr - d) > options.lr_max_diff_px) {
          // The right pixel prefers a larger disparity: something nearer hides our match.
          if (dr > d) occluded.at<uint8_t>(y, x) = 255;
          d = -1;
        }
      }
    }
  }

  // --- speckles (through OpenCV's filterSpeckles on disparity × 16) ---
  if (options.speckle_window_px > 0) {
    cv::Mat d16(h, w, CV_16S);
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        const float d = disp.at<float>(y, x);
        d16.at<int16_t>(y, x) = d < 0 ? int16_t(-16) : static_cast<int16_t>(std::lround(d * 16));
      }
    }
    cv::filterSpeckles(d16, -16, options.speckle_window_px, options.speckle_range_px * 16);
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        if (d16.at<int16_t>(y, x) < 0) disp.at<float>(y, x) = -1;
      }
    }
  }
  if (options.median_size_px > 1) disp = MaskedMedian(disp, options.median_size_px / 2);

  int usable = 0, valid = 0;
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      if (!left_ok.at<uint8_t>(y, x)) continue;
      ++usable;
      if (disp.at<float>(y, x) >= 0) {
        ++valid;
      } else {
        sigma.at<float>(y, x) = 0;
      }
    }
  }
  if (options.fill_holes) {
    result.filled_disparity = FillHoles(disp, occluded, left_ok);
    if (options.median_size_px > 1) {
      result.filled_disparity = MaskedMedian(result.filled_disparity, options.median_size_px / 2);
    }
  }
  // Outputs in disparity units (add the range start).
  auto shift = [&](cv::Mat& m) {
    if (m.empty() || min_d == 0) return;
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        float& d = m.at<float>(y, x);
        if (d >= 0) d += static_cast<float>(min_d);
      }
    }
  };
  shift(disp);
  shift(result.filled_disparity);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      if (sigma.at<float>(y, x) == 0) disp.at<float>(y, x) = -1;
    }
  }
  result.disparity = disp;
  result.sigma_px = sigma;
  result.valid_fraction = usable > 0 ? double(valid) / usable : 0.0;
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return result;
}

cv::Mat CensusTransform(const cv::Mat& image, int cw, int ch) { return Census(image, cw, ch); }

std::vector<uint16_t> AggregateSgmCost(const SgmOptions& options, const cv::Mat& guide,
                                       const uint8_t* cost, int num_labels) {
  std::vector<uint16_t> sum(size_t(guide.cols) * guide.rows * num_labels);
  const Penalties pen{static_cast<int16_t>(options.p1), options.p2, options.p2_gradient_scale};
  AggregateHorizontal(guide, cost, sum.data(), num_labels, pen);
  AggregateVertical(guide, cost, sum.data(), num_labels, pen, +1, options.num_paths == 8);
  AggregateVertical(guide, cost, sum.data(), num_labels, pen, -1, options.num_paths == 8);
  return sum;
}

}  // namespace citymesh::dense
