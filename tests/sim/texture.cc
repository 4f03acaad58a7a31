#include "tests/sim/texture.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace citymesh::sim {
namespace {

float SrgbToLinear(float c) {
  return c <= 0.04045f ? c / 12.92f : std::pow((c + 0.055f) / 1.055f, 2.4f);
}

Rgb Texel(const Texture::Level& l, int x, int y) {
  // REPEAT wrapping in both directions (the glTF default; OBJ tools assume it as well).
  x = ((x % l.width) + l.width) % l.width;
  y = ((y % l.height) + l.height) % l.height;
  const float* p = &l.rgb[3 * (static_cast<size_t>(y) * l.width + x)];
  return Rgb(p[0], p[1], p[2]);
}

Rgb Bilinear(const Texture::Level& l, double x, double y) {
  const double fx = x - 0.5, fy = y - 0.5;  // texel centres at +0.5
  const int x0 = static_cast<int>(std::floor(fx)), y0 = static_cast<int>(std::floor(fy));
  const float ax = static_cast<float>(fx - x0), ay = static_cast<float>(fy - y0);
  return (Texel(l, x0, y0) * (1 - ax) + Texel(l, x0 + 1, y0) * ax) * (1 - ay) +
         (Texel(l, x0, y0 + 1) * (1 - ax) + Texel(l, x0 + 1, y0 + 1) * ax) * ay;
}

}  // namespace

Texture MakeTexture(const cv::Mat& image, const std::string& name, bool rgb_order) {
  if (image.empty() || image.depth() != CV_8U)
    throw std::invalid_argument(name + ": texture is empty or not 8-bit");
  const int ch = image.channels();
  if (ch != 1 && ch != 3 && ch != 4)
    throw std::invalid_argument(name + ": texture has " + std::to_string(ch) + " channels");
  Texture t;
  t.name = name;
  Texture::Level l0;
  l0.width = image.cols, l0.height = image.rows;
  l0.rgb.resize(static_cast<size_t>(3) * image.cols * image.rows);
  float lut[256];
  for (int i = 0; i < 256; ++i) lut[i] = SrgbToLinear(i / 255.f);
  for (int y = 0; y < image.rows; ++y) {
    const uint8_t* row = image.ptr<uint8_t>(y);
    for (int x = 0; x < image.cols; ++x) {
      const uint8_t* p = row + static_cast<size_t>(x) * ch;
      float* q = &l0.rgb[3 * (static_cast<size_t>(y) * image.cols + x)];
      if (ch == 1) {
        q[0] = q[1] = q[2] = lut[p[0]];
      } else {
        q[0] = lut[p[rgb_order ? 0 : 2]];
        q[1] = lut[p[1]];
        q[2] = lut[p[rgb_order ? 2 : 0]];
      }
    }
  }
  t.levels.push_back(std::move(l0));
  // Box-filtered halvings in linear light down to 1x1 (odd sizes round up and wrap).
  while (t.levels.back().width > 1 || t.levels.back().height > 1) {
    const Texture::Level& a = t.levels.back();
    Texture::Level b;
    b.width = std::max(1, (a.width + 1) / 2), b.height = std::max(1, (a.height + 1) / 2);
    b.rgb.resize(static_cast<size_t>(3) * b.width * b.height);
    for (int y = 0; y < b.height; ++y)
      for (int x = 0; x < b.width; ++x) {
        const int x1 = std::min(2 * x + 1, a.width - 1), y1 = std::min(2 * y + 1, a.height - 1);
        const Rgb c = (Texel(a, 2 * x, 2 * y) + Texel(a, x1, 2 * y) + Texel(a, 2 * x, y1) +
                       Texel(a, x1, y1)) *
                      0.25f;
        float* q = &b.rgb[3 * (static_cast<size_t>(y) * b.width + x)];
        q[0] = c[0], q[1] = c[1], q[2] = c[2];
      }
    t.levels.push_back(std::move(b));
  }
  return t;
}

Rgb SampleTexture(const Texture& t, const Vec2& px, float level) {
  const int last = static_cast<int>(t.levels.size()) - 1;
  level = std::clamp(level, 0.f, static_cast<float>(last));
  const int l0 = static_cast<int>(level), l1 = std::min(l0 + 1, last);
  const float a = level - static_cast<float>(l0);
  auto at = [&](int l) {
    const Texture::Level& lv = t.levels[l];
    const double sx = static_cast<double>(lv.width) / t.levels[0].width;
    const double sy = static_cast<double>(lv.height) / t.levels[0].height;
    return Bilinear(lv, px.x() * sx, px.y() * sy);
  };
  const Rgb c0 = at(l0);
  return a > 0 && l1 != l0 ? Rgb(c0 * (1 - a) + at(l1) * a) : c0;
}

}  // namespace citymesh::sim
