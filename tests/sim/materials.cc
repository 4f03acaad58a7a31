#include "tests/sim/materials.h"

#include <algorithm>
#include <cmath>

#include "tests/sim/random.h"

namespace citymesh::sim {
namespace {

inline float Smooth(float t) { return t * t * (3.f - 2.f * t); }
inline float Clamp01(float x) { return std::min(1.f, std::max(0.f, x)); }
inline Rgb Mix(const Rgb& a, const Rgb& b, float t) { return a + (b - a) * t; }

// Value noise in [-1, 1] on a unit lattice.
float Noise2(float x, float y, uint32_t salt) {
  const float fx = std::floor(x), fy = std::floor(y);
  const int32_t ix = static_cast<int32_t>(fx), iy = static_cast<int32_t>(fy);
  const float tx = Smooth(x - fx), ty = Smooth(y - fy);
  const float a = HashToUnit(ix, iy, salt), b = HashToUnit(ix + 1, iy, salt);
  const float c = HashToUnit(ix, iy + 1, salt), d = HashToUnit(ix + 1, iy + 1, salt);
  return 2.f * ((a + (b - a) * tx) + ((c + (d - c) * tx) - (a + (b - a) * tx)) * ty) - 1.f;
}

// Fractal noise from `wavelength` down to `finest` metres; octaves below twice the pixel
// footprint fade out so that distant surfaces average instead of aliasing.
float Fbm(float u, float v, float wavelength, float finest, float footprint, uint32_t salt) {
  float sum = 0.f, amp = 1.f, norm = 0.f;
  for (int o = 0; o < 12 && wavelength >= finest; ++o) {
    const float fade = Clamp01(wavelength / (2.f * footprint) - 1.f);
    if (fade <= 0.f) break;
    sum += amp * fade * Noise2(u / wavelength, v / wavelength, salt + 101u * o);
    norm += amp;
    amp *= 0.6f;
    wavelength *= 0.5f;
  }
  return norm > 0 ? sum / norm * 1.6f : 0.f;
}

// Coverage (0..1) of lines of half-width hw repeating every `period` at coordinate x, filtered
// over the footprint; far away it becomes the lines' area fraction.
float Lines(float x, float period, float hw, float footprint) {
  const float avg = std::min(1.f, 2.f * hw / period);
  if (footprint > 0.5f * period) return avg;
  float d = std::fmod(x, period);
  if (d < 0) d += period;
  d = std::min(d, period - d);
  const float cov = Clamp01((hw + 0.5f * footprint - d) / std::max(footprint, 1e-4f));
  const float far = Clamp01(footprint / (0.5f * period) * 2.f - 1.f);
  return cov + (avg - cov) * far;
}

// Same for a box [lo, hi] on one axis.
float Inside(float x, float lo, float hi, float footprint) {
  const float f = std::max(footprint, 1e-4f);
  return Clamp01((x - lo) / f + 0.5f) * Clamp01((hi - x) / f + 0.5f);
}

// Per-cell random in [0,1) and the cell's fraction of detail still visible at this footprint.
inline float Cell(float u, float v, float size, uint32_t salt, int32_t* iu = nullptr,
                  int32_t* iv = nullptr) {
  const int32_t a = static_cast<int32_t>(std::floor(u / size));
  const int32_t b = static_cast<int32_t>(std::floor(v / size));
  if (iu) *iu = a;
  if (iv) *iv = b;
  return HashToUnit(a, b, salt);
}
inline float Visible(float size, float footprint) { return Clamp01(size / footprint - 1.f); }

Rgb Palette(uint32_t k, const Rgb* colours, int n) { return colours[k % n]; }

// Surface coordinates in metres: ground-like faces use (x, y); walls use the horizontal axis
// along the wall and z, so patterns are continuous around a building.
void SurfaceUv(const SurfaceSample& s, float* u, float* v) {
  if (std::abs(s.n.z()) > 0.7) {
    *u = static_cast<float>(s.p.x());
    *v = static_cast<float>(s.p.y());
  } else {
    Vec3 t(-s.n.y(), s.n.x(), 0);
    const double tn = t.norm();
    t = tn > 1e-9 ? Vec3(t / tn) : Vec3::UnitX();
    *u = static_cast<float>(s.p.dot(t));
    *v = static_cast<float>(s.p.z());
  }
}

Rgb Asphalt(float u, float v, float fp) {
  const Rgb base(0.075f, 0.075f, 0.08f);
  const float n = Fbm(u, v, 6.f, 0.004f, fp, 11u);
  const float chip = Cell(u, v, 0.012f, 12u) > 0.88f ? 1.f : 0.f;
  const float vis = Visible(0.012f, fp);
  const float chips = chip * vis + 0.12f * (1.f - vis);
  return base * (1.f + 0.45f * n) + Rgb(0.09f, 0.09f, 0.085f) * chips;
}

Rgb Concrete(float u, float v, float fp, uint32_t salt) {
  const float n = Fbm(u, v, 5.f, 0.005f, fp, salt);
  const float stains = Fbm(u, v, 12.f, 1.5f, fp, salt + 7u);
  const float joints = std::max(Lines(u, 3.f, 0.006f, fp), Lines(v, 3.f, 0.006f, fp));
  Rgb c = Rgb(0.3f, 0.29f, 0.27f) * (1.f + 0.25f * n) * (1.f + 0.25f * stains);
  return Mix(c, Rgb(0.1f, 0.1f, 0.1f), joints);
}

Rgb Tiles(float u, float v, float fp) {
  int32_t iu, iv;
  const float h = Cell(u, v, 0.3f, 21u, &iu, &iv);
  // Hong Kong sidewalks: grey pavers with bands of terracotta ones.
  const bool red = ((iu + 1000) / 3 + (iv + 1000) / 5) % 4 == 0;
  Rgb tile = red ? Rgb(0.33f, 0.15f, 0.1f) : Rgb(0.3f, 0.3f, 0.29f);
  tile *= 0.8f + 0.4f * h;
  tile *= 1.f + 0.25f * Fbm(u, v, 0.3f, 0.003f, fp, 22u);
  const float dirt = Fbm(u, v, 8.f, 1.f, fp, 23u);
  tile *= 1.f + 0.2f * dirt;
  const float grout = std::max(Lines(u, 0.3f, 0.004f, fp), Lines(v, 0.3f, 0.004f, fp));
  return Mix(tile, Rgb(0.12f, 0.12f, 0.11f), grout);
}

Rgb Brick(float u, float v, float fp, uint32_t style) {
  const float course = 0.075f, length = 0.225f;
  const int32_t row = static_cast<int32_t>(std::floor(v / course));
  const float uu = u + (row & 1 ? 0.5f * length : 0.f);
  const int32_t col = static_cast<int32_t>(std::floor(uu / length));
  const float h = HashToUnit(col, row, style);
  const float h2 = HashToUnit(col, row, style + 1u);
  Rgb brick = Rgb(0.34f, 0.11f, 0.06f) * (0.65f + 0.6f * h);
  if (h2 > 0.9f) brick = Rgb(0.2f, 0.09f, 0.07f);  // over-burnt bricks
  brick = Mix(brick, Rgb(0.3f, 0.2f, 0.14f), 0.3f * HashToUnit(col, row, style + 2u));
  const float vis = Visible(length, fp);
  brick = Mix(Rgb(0.3f, 0.12f, 0.08f), brick, vis);
  brick *= 1.f + 0.2f * Fbm(u, v, 0.2f, 0.003f, fp, style + 3u);
  const float mortar = std::max(Lines(v, course, 0.005f, fp), Lines(uu, length, 0.005f, fp));
  Rgb c = Mix(brick, Rgb(0.42f, 0.4f, 0.36f), mortar);
  return c * (1.f + 0.15f * Fbm(u, v * 0.3f, 6.f, 0.5f, fp, style + 4u));  // weathering
}

Rgb Mosaic(float u, float v, float fp, uint32_t style) {
  static const Rgb kColours[] = {{0.62f, 0.52f, 0.38f},
                                 {0.38f, 0.48f, 0.6f},
                                 {0.6f, 0.42f, 0.4f},
                                 {0.62f, 0.62f, 0.58f},
                                 {0.42f, 0.55f, 0.45f}};
  const Rgb base = Palette(style, kColours, 5);
  int32_t iu, iv;
  const float h = Cell(u, v, 0.05f, style + 5u, &iu, &iv);
  const float vis = Visible(0.05f, fp);
  Rgb tile = base * (1.f + vis * 0.25f * (h - 0.5f));
  if (HashToUnit(iu, iv, style + 6u) > 0.97f) tile = Mix(tile, Rgb(0.2f, 0.2f, 0.22f), vis * 0.6f);
  const float grout = std::max(Lines(u, 0.05f, 0.0015f, fp), Lines(v, 0.05f, 0.0015f, fp));
  Rgb c = Mix(tile, base * 0.6f, grout);
  // Grime streaks run down from window sills.
  const float streak = Fbm(u * 4.f, v * 0.25f, 4.f, 0.05f, fp, style + 7u);
  return c * (1.f + 0.2f * streak) * (1.f + 0.1f * Fbm(u, v, 3.f, 0.01f, fp, style + 8u));
}

Rgb Plaster(float u, float v, float fp, uint32_t style) {
  static const Rgb kColours[] = {
      {0.58f, 0.55f, 0.47f}, {0.45f, 0.52f, 0.45f}, {0.5f, 0.5f, 0.5f}, {0.6f, 0.5f, 0.42f}};
  const Rgb base = Palette(style >> 3, kColours, 4);
  const float n = Fbm(u, v, 2.f, 0.002f, fp, style + 9u);
  const float stain = Fbm(u * 3.f, v * 0.3f, 5.f, 0.2f, fp, style + 10u);
  const float patch = Fbm(u, v, 6.f, 0.8f, fp, style + 11u);
  return base * (1.f + 0.18f * n) * (1.f + 0.25f * stain) * (1.f + 0.15f * patch);
}

// Windows, sills, shopfronts and signboards laid over a wall material.
Rgb FacadeDetail(const Rgb& wall, float u, float z, float fp, uint32_t style) {
  if (z < 4.f) {  // ground floor: roller shutters between pillars, a shop sign band above
    const float bay = 3.9f;
    float bu = std::fmod(u, bay);
    if (bu < 0) bu += bay;
    const int32_t ib = static_cast<int32_t>(std::floor(u / bay));
    const float in_bay = Inside(bu, 0.4f, bay, fp);
    if (z > 3.1f) {
      static const Rgb kSign[] = {
          {0.6f, 0.1f, 0.08f}, {0.08f, 0.2f, 0.5f}, {0.55f, 0.45f, 0.05f}, {0.05f, 0.35f, 0.15f}};
      const Rgb sign = kSign[Hash32(ib, 3, style) % 4];
      // Characters: 0.3 m blocks on the band, each a random fill of 5 cm strokes.
      int32_t cu, cz;
      const float ch = Cell(u, z, 0.3f, style + 13u, &cu, &cz);
      const float stroke = Cell(u, z, 0.06f, style + 14u) > 0.45f ? 1.f : 0.f;
      const float vis = Visible(0.06f, fp);
      const float glyph = (ch > 0.25f ? 1.f : 0.f) * (stroke * vis + 0.55f * (1.f - vis)) *
                          Inside(z, 3.25f, 3.85f, fp);
      return Mix(wall, Mix(sign, Rgb(0.8f, 0.78f, 0.7f), glyph), in_bay);
    }
    const float ribs = Lines(z, 0.08f, 0.008f, fp);
    const float shade = 0.85f + 0.3f * HashToUnit(ib, 7, style);
    Rgb shutter = Rgb(0.36f, 0.36f, 0.35f) * shade * (1.f - 0.5f * ribs);
    shutter *= 1.f + 0.25f * Fbm(u, z, 1.f, 0.01f, fp, style + 15u);
    return Mix(wall, shutter, in_bay * Inside(z, 0.f, 3.0f, fp));
  }
  const float fz = std::fmod(z - 4.f, 3.f);
  const int32_t floor_i = static_cast<int32_t>(std::floor((z - 4.f) / 3.f));
  const float col_w = 2.6f;
  float cu = std::fmod(u, col_w);
  if (cu < 0) cu += col_w;
  const int32_t col_i = static_cast<int32_t>(std::floor(u / col_w));
  const float win = Inside(cu, 0.6f, 2.0f, fp) * Inside(fz, 0.9f, 2.5f, fp);
  const float sill = Inside(cu, 0.5f, 2.1f, fp) * Inside(fz, 0.78f, 0.9f, fp);
  Rgb c = Mix(wall, Rgb(0.55f, 0.55f, 0.52f), sill);
  if (win <= 0.f) return c;
  const float frame = std::max(
      Inside(cu, 0.6f, 0.65f, fp) + Inside(cu, 1.95f, 2.0f, fp) + Inside(cu, 1.28f, 1.32f, fp),
      Inside(fz, 0.9f, 0.95f, fp) + Inside(fz, 2.45f, 2.5f, fp));
  const float h = HashToUnit(col_i, floor_i, style + 16u);
  Rgb glass(0.035f, 0.045f, 0.055f);
  if (h > 0.55f) {  // curtains or blinds behind the glass, different in every flat
    static const Rgb kCurtain[] = {
        {0.45f, 0.4f, 0.3f}, {0.3f, 0.35f, 0.45f}, {0.5f, 0.5f, 0.48f}, {0.4f, 0.25f, 0.2f}};
    const Rgb cur = kCurtain[Hash32(col_i, floor_i, style + 17u) % 4];
    const float drop = 0.9f + 1.6f * HashToUnit(col_i, floor_i, style + 18u);
    const float blinds = 1.f - 0.3f * Lines(fz, 0.05f, 0.008f, fp);
    glass = Mix(glass, cur * blinds, Inside(fz, 2.5f - drop, 2.5f, fp));
  }
  const Rgb window = Mix(glass, Rgb(0.6f, 0.6f, 0.58f), Clamp01(frame));
  return Mix(c, window, win);
}

Rgb Poster(const Decal& d, float s, float t, float fp) {
  static const Rgb kBg[] = {{0.7f, 0.1f, 0.08f},   {0.9f, 0.75f, 0.1f}, {0.1f, 0.25f, 0.65f},
                            {0.85f, 0.85f, 0.8f},  {0.1f, 0.5f, 0.2f},  {0.6f, 0.2f, 0.5f},
                            {0.05f, 0.05f, 0.07f}, {0.95f, 0.45f, 0.1f}};
  const uint32_t seed = d.seed * 2654435761u;
  const Rgb bg = kBg[seed % 8], fg = kBg[(seed / 8 + 3) % 8];
  const float w = static_cast<float>(d.half_u), h = static_cast<float>(d.half_v);
  const float border =
      1.f - Inside(s, -w + 0.02f, w - 0.02f, fp) * Inside(t, -h + 0.02f, h - 0.02f, fp);
  Rgb c = bg;
  // Title: large glyph blocks in the top quarter.
  if (t > h * 0.45f) {
    const float g = Cell(s, t, 0.09f, seed + 1u) > 0.4f ? 1.f : 0.f;
    const float vis = Visible(0.09f, fp);
    c = Mix(c, fg, (g * vis + 0.6f * (1.f - vis)) * Inside(t, h * 0.5f, h * 0.9f, fp));
  } else if (t > -h * 0.35f) {
    // Picture: a few discs and a gradient, smooth content at several scales.
    const float cx = (HashToUnit(1, 2, seed) - 0.5f) * w,
                cy = (HashToUnit(3, 4, seed) - 0.5f) * h * 0.5f;
    const float r = std::hypot(s - cx, t - cy);
    const float disc = Inside(r, -1.f, 0.35f * w, fp);
    c = Mix(c * (0.7f + 0.5f * (t + h) / (2.f * h)), fg * 0.8f + Rgb(0.1f, 0.1f, 0.1f), disc);
    const float ring = Lines(r, 0.12f, 0.012f, fp);
    c = Mix(c, Rgb(0.9f, 0.9f, 0.85f), ring * 0.7f);
  } else {
    // Small print: 2 cm strokes in rows, legible only at terrestrial GSD.
    const float row = Inside(std::fmod(t + 10.f, 0.05f), 0.01f, 0.035f, fp);
    const float g = Cell(s, t, 0.018f, seed + 2u) > 0.5f ? 1.f : 0.f;
    const float vis = Visible(0.018f, fp);
    c = Mix(c, Rgb(0.05f, 0.05f, 0.05f), row * (g * vis + 0.5f * (1.f - vis)));
  }
  c *= 1.f + 0.15f * Fbm(s, t, 0.5f, 0.005f, fp, seed + 3u);  // paper wrinkles and dirt
  return Mix(c, Rgb(0.85f, 0.85f, 0.82f), border);
}

Rgb Sign(const Decal& d, float s, float t, float fp) {
  const float r = std::hypot(s, t);
  const Rgb metal(0.35f, 0.36f, 0.37f), white(0.8f, 0.8f, 0.78f), red(0.55f, 0.05f, 0.04f),
      blue(0.05f, 0.15f, 0.5f), black(0.03f, 0.03f, 0.03f);
  switch (d.seed % 4) {
    case 0: {  // speed limit: white disc, red ring, two black digits
      Rgb c = Mix(metal, red, Inside(r, -1.f, 0.3f, fp));
      c = Mix(c, white, Inside(r, -1.f, 0.23f, fp));
      const float digit =
          Inside(std::abs(s), 0.03f, 0.13f, fp) * Inside(t, -0.1f, 0.1f, fp) *
          (1.f - Inside(std::abs(s), 0.06f, 0.1f, fp) * Inside(t, -0.06f, 0.06f, fp));
      return Mix(c, black, digit);
    }
    case 1: {  // direction: blue square, white arrow
      Rgb c = Mix(metal, blue, Inside(s, -0.29f, 0.29f, fp) * Inside(t, -0.29f, 0.29f, fp));
      const float shaft = Inside(s, -0.18f, 0.05f, fp) * Inside(t, -0.04f, 0.04f, fp);
      const float head =
          Inside(s, 0.05f, 0.2f, fp) * Inside(std::abs(t), -1.f, 0.2f - s + 0.05f, fp);
      return Mix(c, white, std::max(shaft, head));
    }
    case 2: {  // warning: white triangle with red border
      const float tri = Inside(t, -0.25f, 0.28f - 1.7f * std::abs(s), fp);
      const float inner = Inside(t, -0.19f, 0.2f - 1.7f * std::abs(s), fp);
      Rgb c = Mix(metal, red, tri);
      c = Mix(c, white, inner);
      return Mix(c, black, Inside(std::abs(s), -1.f, 0.015f, fp) * Inside(t, -0.12f, 0.08f, fp));
    }
    default: {  // street name plate: white with black characters
      Rgb c = Mix(metal, white,
                  Inside(std::abs(t), -1.f, 0.15f, fp) * Inside(std::abs(s), -1.f, 0.3f, fp));
      const float g = Cell(s, t, 0.04f, d.seed + 5u) > 0.5f ? 1.f : 0.f;
      return Mix(c, black,
                 g * Inside(std::abs(t), -1.f, 0.08f, fp) * Inside(std::abs(s), -1.f, 0.25f, fp));
    }
  }
}

}  // namespace

MaterialResponse EvaluateMaterial(const Scene& scene, const SurfaceSample& s) {
  float u, v;
  SurfaceUv(s, &u, &v);
  const float fp = std::max(s.footprint_m, 1e-4f);
  const uint32_t style = s.param & 0xFFFFFFu;
  const bool windows = !(s.param & kParamNoWindows) && std::abs(s.n.z()) < 0.3;
  MaterialResponse r;
  auto decal_st = [&](float* ds, float* dt) -> const Decal& {
    const Decal& d = scene.decals[std::min<size_t>(s.param, scene.decals.size() - 1)];
    const Vec3 q = s.p - d.center;
    *ds = static_cast<float>(q.dot(d.u_axis));
    *dt = static_cast<float>(q.dot(d.v_axis));
    return d;
  };
  switch (s.material) {
    case Material::kAsphalt:
      r.albedo = Asphalt(u, v, fp);
      break;
    case Material::kRoadPaint: {
      const float wear = Clamp01(0.5f + Fbm(u, v, 0.6f, 0.004f, fp, 31u));
      r.albedo = Mix(Asphalt(u, v, fp), Rgb(0.7f, 0.7f, 0.66f), 0.35f + 0.65f * wear);
      break;
    }
    case Material::kSidewalkTiles:
      r.albedo = Tiles(u, v, fp);
      break;
    case Material::kCurb:
    case Material::kConcrete:
      r.albedo = Concrete(u, v, fp, s.material == Material::kCurb ? 41u : 42u);
      break;
    case Material::kBrick:
      r.albedo = Brick(u, v, fp, style);
      if (windows) r.albedo = FacadeDetail(r.albedo, u, v, fp, style);
      break;
    case Material::kMosaicTiles:
      r.albedo = Mosaic(u, v, fp, style);
      if (windows) r.albedo = FacadeDetail(r.albedo, u, v, fp, style);
      break;
    case Material::kPlaster:
      r.albedo = Plaster(u, v, fp, style);
      if (windows) r.albedo = FacadeDetail(r.albedo, u, v, fp, style);
      break;
    case Material::kGlassCurtain: {
      // Few features on purpose: sparse mullions, uniform glass, mostly reflection.
      const float mull = std::max(Lines(u, 1.5f, 0.04f, fp), Lines(v, 3.75f, 0.05f, fp));
      r.albedo = Mix(Rgb(0.02f, 0.028f, 0.032f), Rgb(0.42f, 0.43f, 0.44f), mull);
      r.mirror = 0.35f * (1.f - mull);
      break;
    }
    case Material::kRoof: {
      const float stain = Fbm(u, v, 10.f, 1.f, fp, 51u);
      const float patch = Cell(u, v, 2.f, 52u) > 0.8f ? 1.f : 0.f;
      r.albedo = Rgb(0.36f, 0.35f, 0.33f) * (1.f + 0.3f * Fbm(u, v, 1.f, 0.003f, fp, 53u)) *
                 (1.f + 0.3f * stain) * (1.f - 0.35f * patch * Visible(2.f, fp));
      break;
    }
    case Material::kPoster: {
      float ds, dt;
      const Decal& d = decal_st(&ds, &dt);
      r.albedo = Poster(d, ds, dt, fp);
      break;
    }
    case Material::kSignPlate: {
      float ds, dt;
      const Decal& d = decal_st(&ds, &dt);
      r.albedo = Sign(d, ds, dt, fp);
      break;
    }
    case Material::kGcpTarget: {
      float ds, dt;
      decal_st(&ds, &dt);
      // 2x2 checker; the saddle at the centre is the surveyed point.
      const float qs = Inside(ds, 0.f, 1e3f, fp), qt = Inside(dt, 0.f, 1e3f, fp);
      const float white = qs * qt + (1.f - qs) * (1.f - qt);
      r.albedo = Mix(Rgb(0.03f, 0.03f, 0.03f), Rgb(0.85f, 0.85f, 0.85f), white);
      break;
    }
    case Material::kMetal:
      r.albedo = Rgb(0.38f, 0.39f, 0.4f) * (1.f + 0.2f * Fbm(u, v, 0.5f, 0.002f, fp, 61u));
      break;
    case Material::kUtilityBox: {
      const float vents = Lines(v, 0.03f, 0.004f, fp) * Inside(v, 0.9f, 1.1f, fp);
      r.albedo = Rgb(0.08f, 0.2f, 0.11f) * (1.f + 0.3f * Fbm(u, v, 0.4f, 0.003f, fp, 62u)) *
                 (1.f - 0.6f * vents);
      break;
    }
    case Material::kTreeTrunk:
      r.albedo =
          Rgb(0.16f, 0.11f, 0.07f) * (1.f + 0.5f * Fbm(u * 4.f, v * 0.5f, 0.5f, 0.003f, fp, 71u));
      break;
    case Material::kFoliage: {
      const float w = static_cast<float>(s.p.z());
      const float n = Fbm(u + 0.37f * w, v - 0.29f * w, 1.f, 0.01f, fp, 72u + (s.param & 0xFF));
      r.albedo = Rgb(0.07f, 0.16f, 0.04f) * (1.f + 0.8f * n);
      break;
    }
    case Material::kGrass:
      r.albedo = Rgb(0.1f, 0.19f, 0.06f) * (1.f + 0.35f * Fbm(u, v, 20.f, 0.01f, fp, 81u));
      break;
    case Material::kCarPaint: {
      static const Rgb kPaint[] = {{0.7f, 0.7f, 0.7f},    {0.45f, 0.46f, 0.48f},
                                   {0.03f, 0.03f, 0.03f}, {0.5f, 0.04f, 0.03f},
                                   {0.05f, 0.12f, 0.4f},  {0.55f, 0.05f, 0.04f}};
      r.albedo = (s.param & kParamCarGlass) ? Rgb(0.04f, 0.05f, 0.06f) : kPaint[style % 6];
      r.mirror = 0.08f;
      break;
    }
    case Material::kPerson: {
      static const Rgb kCloth[] = {{0.05f, 0.05f, 0.1f},
                                   {0.6f, 0.6f, 0.58f},
                                   {0.4f, 0.1f, 0.1f},
                                   {0.15f, 0.3f, 0.45f},
                                   {0.3f, 0.25f, 0.15f}};
      r.albedo = kCloth[style % 5] * (1.f + 0.3f * Fbm(u, v, 0.3f, 0.005f, fp, 91u));
      break;
    }
    case Material::kSkin:
      r.albedo = Rgb(0.45f, 0.3f, 0.22f) * (1.f + 0.1f * Fbm(u, v, 0.1f, 0.005f, fp, 92u));
      break;
    case Material::kRigVehicle:
      r.albedo = Rgb(0.72f, 0.72f, 0.7f);
      r.mirror = 0.06f;
      break;
    case Material::kRigOperator:
      r.albedo = Rgb(0.06f, 0.07f, 0.08f) * (1.f + 0.3f * Fbm(u, v, 0.2f, 0.004f, fp, 93u));
      break;
    case Material::kCount:
      r.albedo = Rgb(1.f, 0.f, 1.f);
      break;
  }
  r.albedo = r.albedo.cwiseMax(0.005f).cwiseMin(0.95f);
  return r;
}

}  // namespace citymesh::sim
