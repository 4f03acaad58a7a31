#include "tests/sim/render.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <stdexcept>
#include <vector>

#include "tests/sim/random.h"
#include "tests/sim/texture.h"

namespace citymesh::sim {
namespace {

// Embree calls this from C code, so it must not throw; an Embree error is a broken invariant.
void EmbreeError(void*, RTCError code, const char* str) {
  std::fprintf(stderr, "citymesh-simulate: Embree error %d: %s\n", static_cast<int>(code),
               str ? str : "");
  std::abort();
}

RTCGeometry MakeTriangles(RTCDevice device, const Scene& s) {
  RTCGeometry g = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
  float* v = static_cast<float*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), s.vertices.size()));
  for (size_t i = 0; i < s.vertices.size(); ++i)
    for (int k = 0; k < 3; ++k) v[3 * i + k] = static_cast<float>(s.vertices[i][k]);
  unsigned* f = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), s.faces.size()));
  for (size_t i = 0; i < s.faces.size(); ++i)
    for (int k = 0; k < 3; ++k) f[3 * i + k] = s.faces[i][k];
  rtcCommitGeometry(g);
  return g;
}

RTCScene MakeScene(RTCDevice device, const Scene& s, RTCBuildQuality quality) {
  RTCScene scene = rtcNewScene(device);
  rtcSetSceneBuildQuality(scene, quality);
  if (!s.faces.empty()) {
    RTCGeometry g = MakeTriangles(device, s);
    rtcAttachGeometry(scene, g);
    rtcReleaseGeometry(g);
  }
  // The BVH is built by one thread so that it, and with it the hit chosen on a shared edge, is
  // the same in every run (byte-identical output). Embree's builders run in the caller's TBB
  // arena, so a one-thread arena limits the build alone; the device's `threads=1` would instead
  // install a process-wide tbb::global_control and serialise the renderer's loops as well.
  tbb::task_arena one_thread(1);
  one_thread.execute([&] { rtcCommitScene(scene); });
  return scene;
}

void FillRay(RTCRay& r, const Vec3& o, const Vec3& d, float tnear, float tfar) {
  r.org_x = static_cast<float>(o.x());
  r.org_y = static_cast<float>(o.y());
  r.org_z = static_cast<float>(o.z());
  r.dir_x = static_cast<float>(d.x());
  r.dir_y = static_cast<float>(d.y());
  r.dir_z = static_cast<float>(d.z());
  r.tnear = tnear;
  r.tfar = tfar;
  r.time = 0.f;
  r.mask = 0xFFFFFFFFu;
  r.id = 0;
  r.flags = 0;
}

}  // namespace

Tracer::Tracer(const Scene& scene) : scene_(scene) {
  // Default threading: the BVH builds are limited to one thread by MakeScene's arena, not here
  // (see there).
  device_ = rtcNewDevice(nullptr);
  if (!device_) throw std::runtime_error("cannot create Embree device");
  rtcSetDeviceErrorFunction(device_, EmbreeError, nullptr);
  static_ = MakeScene(device_, scene, RTC_BUILD_QUALITY_HIGH);
}

Tracer::~Tracer() {
  rtcReleaseScene(static_);
  rtcReleaseDevice(device_);
}

Tracer::Dynamic::Dynamic(const Tracer& tracer, const DynamicSet& set) : set_(set) {
  scene_ = MakeScene(tracer.device(), set.mesh, RTC_BUILD_QUALITY_LOW);
}
Tracer::Dynamic::~Dynamic() { rtcReleaseScene(scene_); }

Hit Tracer::Intersect(const Vec3& org, const Vec3& dir, float tnear, float tfar,
                      const Dynamic* dyn) const {
  Hit h;
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRayHit rh;
  FillRay(rh.ray, org, dir, tnear, tfar);
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(static_, &ctx, &rh);
  if (rh.hit.geomID != RTC_INVALID_GEOMETRY_ID) {
    h = {true, rh.ray.tfar, 0, rh.hit.primID, rh.hit.u, rh.hit.v};
  }
  if (dyn && !dyn->set().mesh.faces.empty()) {
    RTCRayHit rd;
    FillRay(rd.ray, org, dir, tnear, h.valid ? h.t : tfar);
    rd.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rd.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    rtcIntersect1(dyn->handle(), &ctx, &rd);
    if (rd.hit.geomID != RTC_INVALID_GEOMETRY_ID)
      h = {true, rd.ray.tfar, 1, rd.hit.primID, rd.hit.u, rd.hit.v};
  }
  return h;
}

bool Tracer::Occluded(const Vec3& org, const Vec3& dir, float tnear, float tfar,
                      const Dynamic* dyn) const {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRay r;
  FillRay(r, org, dir, tnear, tfar);
  rtcOccluded1(static_, &ctx, &r);
  if (r.tfar < 0) return true;
  if (dyn && !dyn->set().mesh.faces.empty()) {
    FillRay(r, org, dir, tnear, tfar);
    rtcOccluded1(dyn->handle(), &ctx, &r);
    if (r.tfar < 0) return true;
  }
  return false;
}

Vec3 SunDirection(double unix_s, double* elevation_deg, double* azimuth_deg) {
  constexpr double kLat = 22.32, kLon = 114.21;
  const double days = unix_s / 86400.0 - 10957.5;  // days since J2000.0
  const double g = Deg2Rad(std::fmod(357.529 + 0.98560028 * days, 360.0));
  const double q = std::fmod(280.459 + 0.98564736 * days, 360.0);
  const double l = Deg2Rad(q + 1.915 * std::sin(g) + 0.020 * std::sin(2 * g));
  const double e = Deg2Rad(23.439 - 0.00000036 * days);
  const double ra = std::atan2(std::cos(e) * std::sin(l), std::cos(l));
  const double dec = std::asin(std::sin(e) * std::sin(l));
  const double gmst = std::fmod(18.697374558 + 24.06570982441908 * days, 24.0);
  const double ha = Deg2Rad(gmst * 15.0 + kLon) - ra;
  const double lat = Deg2Rad(kLat);
  const double el =
      std::asin(std::sin(lat) * std::sin(dec) + std::cos(lat) * std::cos(dec) * std::cos(ha));
  const double az =
      std::atan2(-std::sin(ha), std::tan(dec) * std::cos(lat) - std::sin(lat) * std::cos(ha));
  double az_deg = std::fmod(Rad2Deg(az) + 360.0, 360.0);
  const double el_deg = std::max(8.0, Rad2Deg(el));  // keep daylight even for odd inputs
  if (elevation_deg) *elevation_deg = el_deg;
  if (azimuth_deg) *azimuth_deg = az_deg;
  return DirectionFromAzEl(az_deg, el_deg);
}

Look CampaignLook(Platform p, double unix_s) {
  Look l;
  double el = 45;
  l.sun_dir = SunDirection(unix_s, &el);
  // Lower sun: warmer and weaker direct light, relatively more sky.
  const float warm = static_cast<float>(std::clamp((45.0 - el) / 40.0, 0.0, 1.0));
  l.sun = Rgb(2.1f, 2.0f - 0.15f * warm, 1.85f - 0.35f * warm);
  switch (p) {
    case Platform::kAerial:  // November 2016, hazy: cooler, flatter
      l.exposure = 0.85f;
      l.white_balance = Rgb(0.95f, 1.0f, 1.1f);
      l.sky = Rgb(0.5f, 0.58f, 0.72f);
      break;
    case Platform::kMms:  // May 2019, afternoon: warm camera white balance
      l.exposure = 1.0f;
      l.white_balance = Rgb(1.1f, 1.0f, 0.88f);
      break;
    case Platform::kBackpack:  // May 2019, morning, exposed for the shaded alley
      l.exposure = 1.35f;
      l.white_balance = Rgb(0.98f, 1.0f, 1.03f);
      l.read_noise = 0.006f;
      break;
  }
  return l;
}

namespace {

struct ShadeContext {
  const Tracer& tracer;
  const Tracer::Dynamic& dyn;
  const Look& look;
  double pixel_angle;  // radians per pixel
};

Rgb SkyRadiance(const Look& look, const Vec3& d) {
  const float t = static_cast<float>(std::clamp(d.z(), 0.0, 1.0));
  return look.sky_horizon + (look.sky_zenith - look.sky_horizon) * std::sqrt(t);
}

// Orthonormal basis around n for hemisphere sampling.
void Basis(const Vec3& n, Vec3* a, Vec3* b) {
  *a = (std::abs(n.z()) < 0.9 ? Vec3::UnitZ() : Vec3::UnitX()).cross(n).normalized();
  *b = n.cross(*a);
}

struct SampleResult {
  Rgb radiance;
  DynamicKind kind{};  // of the primary hit, if dynamic
  bool dynamic = false;
  bool captured = false;  // radiance is a captured texture's value (Look::textures_are_captured)
};

// `stratum` in [0, 1) is the azimuth fraction of the obscurance ray; the samples of one pixel
// take different strata so that their rays spread over the hemisphere (less noise).
SampleResult Shade(const ShadeContext& c, const Vec3& org, const Vec3& dir, double travelled,
                   int depth, double stratum, Rng& rng) {
  SampleResult out;
  const Hit h = c.tracer.Intersect(org, dir, depth == 0 ? 0.0f : 2e-3f, 1e7f, &c.dyn);
  if (!h.valid) {
    out.radiance = SkyRadiance(c.look, dir);
    return out;
  }
  const Scene& s = h.layer == 0 ? c.tracer.scene() : c.dyn.set().mesh;
  if (h.layer == 1) {
    out.dynamic = true;
    out.kind = c.dyn.set().kind[h.prim];
  }
  const Vec3 p = org + dir * h.t;
  Vec3 n = s.face_normal[h.prim];
  if (n.dot(dir) > 0) n = -n;
  const double cosv = std::max(0.15, -n.dot(dir));
  SurfaceSample ss{p, n, s.face_material[h.prim], s.face_param[h.prim],
                   static_cast<float>((travelled + h.t) * c.pixel_angle / cosv)};
  MaterialResponse m = EvaluateMaterial(c.tracer.scene(), ss);
  if (h.layer == 0 && !s.face_texture.empty() && s.face_texture[h.prim] >= 0) {
    // A textured face of an external scene: its image instead of the procedural material, at
    // the mip level whose texels are as large as the pixel footprint.
    const auto& uv = s.face_uv_px[h.prim];
    const Vec2 px = uv[0] * (1.0 - h.u - h.v) + uv[1] * h.u + uv[2] * h.v;
    const float level = std::log2(std::max(1.f, ss.footprint_m / s.face_texel_m[h.prim]));
    m.albedo = SampleTexture(s.textures[static_cast<size_t>(s.face_texture[h.prim])], px, level);
    m.mirror = 0.f;
    if (c.look.textures_are_captured && depth == 0) {
      out.radiance = m.albedo;
      out.captured = true;
      return out;
    }
  }
  const Vec3 o = p + n * 2e-3;
  // Direct sun with hard shadows.
  Rgb light = Rgb::Zero();
  const double ndl = n.dot(c.look.sun_dir);
  if (ndl > 0 && !c.tracer.Occluded(o, c.look.sun_dir, 0.f, 1e5f, &c.dyn))
    light += c.look.sun * static_cast<float>(ndl);
  // Sky light with one cosine-weighted obscurance ray: alleys and the space under the bridge
  // get darker than open streets.
  {
    Vec3 a, b;
    Basis(n, &a, &b);
    const double r1 = stratum, r2 = rng.Uniform();
    const double phi = 2 * kPi * r1, sr = std::sqrt(r2);
    const Vec3 d = (a * (std::cos(phi) * sr) + b * (std::sin(phi) * sr) + n * std::sqrt(1 - r2));
    // Two nested any-hit tests (cheaper than a closest hit) give a soft fall-off: blocked
    // within 4 m -> 0.25, within 15 m -> 0.6, open -> 1.
    float vis = 1.f;
    if (depth == 0 && c.tracer.Occluded(o, d, 0.f, 15.f, &c.dyn))
      vis = c.tracer.Occluded(o, d, 0.f, 4.f, &c.dyn) ? 0.25f : 0.6f;
    light += c.look.sky * (vis * static_cast<float>(0.75 + 0.25 * n.z()));
  }
  // Light bounced off the sunlit ground onto walls.
  light +=
      c.look.sun * static_cast<float>(0.06 * std::max(0.0, c.look.sun_dir.z()) * (1.0 - n.z()));
  Rgb col = m.albedo.cwiseProduct(light);
  if (m.mirror > 0 && depth == 0) {
    const double cosi = -n.dot(dir);
    const float fresnel =
        m.mirror + (1.f - m.mirror) * static_cast<float>(std::pow(1.0 - cosi, 5.0));
    const Vec3 rdir = dir + n * (2.0 * cosi);
    const SampleResult refl = Shade(c, o, rdir, travelled + h.t, depth + 1, 0.0, rng);
    col = col * (1.f - fresnel) + refl.radiance * fresnel;
  }
  out.radiance = col;
  return out;
}

inline uint8_t ToByte(float linear) {
  const float x = std::clamp(linear, 0.f, 1.f);
  const float srgb = x <= 0.0031308f ? 12.92f * x : 1.055f * std::pow(x, 1.f / 2.4f) - 0.055f;
  return static_cast<uint8_t>(std::lround(std::clamp(srgb, 0.f, 1.f) * 255.f));
}

}  // namespace

RenderOutput RenderImage(const Tracer& tracer, const Tracer::Dynamic& dyn, const Camera& cam,
                         const Look& look, double vignetting, uint64_t seed, uint64_t image_id) {
  const int w = cam.k.width, h = cam.k.height;
  RenderOutput out;
  out.image.create(h, w, CV_8UC3);
  out.moving = cv::Mat::zeros(h, w, CV_8U);
  out.rig = cv::Mat::zeros(h, w, CV_8U);
  const ShadeContext ctx{tracer, dyn, look, 1.0 / cam.k.MeanFocal()};
  const int axis = std::max(1, static_cast<int>(std::lround(std::sqrt(look.samples_per_pixel))));
  const double r2max = cam.k.cx * cam.k.cx + cam.k.cy * cam.k.cy;
  // Undistorted normalised coordinates at every pixel corner; samples interpolate bilinearly.
  // Distortion is smooth, so the error at one-pixel spacing is far below 1e-4 px, and one
  // Newton solve per corner replaces one per sample.
  std::vector<Vec2> corners(static_cast<size_t>(w + 1) * (h + 1));
  tbb::parallel_for(tbb::blocked_range<int>(0, h + 1), [&](const tbb::blocked_range<int>& rows) {
    for (int y = rows.begin(); y < rows.end(); ++y)
      for (int x = 0; x <= w; ++x)
        corners[static_cast<size_t>(y) * (w + 1) + x] =
            cam.k.Undistort({(x - cam.k.cx) / cam.k.fx, (y - cam.k.cy) / cam.k.fy});
  });
  auto ray_dir = [&](int x, int y, double fx, double fy) {
    const Vec2& a = corners[static_cast<size_t>(y) * (w + 1) + x];
    const Vec2& b = corners[static_cast<size_t>(y) * (w + 1) + x + 1];
    const Vec2& c = corners[static_cast<size_t>(y + 1) * (w + 1) + x];
    const Vec2& d = corners[static_cast<size_t>(y + 1) * (w + 1) + x + 1];
    const Vec2 xy = (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy;
    return Vec3((cam.pose.world_from_cam * Vec3(xy.x(), xy.y(), 1.0)).normalized());
  };
  tbb::parallel_for(tbb::blocked_range<int>(0, h), [&](const tbb::blocked_range<int>& rows) {
    for (int y = rows.begin(); y < rows.end(); ++y) {
      uint8_t* row = out.image.ptr<uint8_t>(y);
      for (int x = 0; x < w; ++x) {
        Rng rng(seed, Stream::kPixel, image_id, static_cast<uint64_t>(y) * w + x);
        // Samples on captured textures are output values already; the others get the camera.
        Rgb sum = Rgb::Zero(), sum_captured = Rgb::Zero();
        int n_captured = 0;
        bool moving = false, rig = false;
        for (int sy = 0; sy < axis; ++sy) {
          for (int sx = 0; sx < axis; ++sx) {
            const double fu = (sx + rng.Uniform()) / axis, fv = (sy + rng.Uniform()) / axis;
            const double stratum = (sy * axis + sx + rng.Uniform()) / (axis * axis);
            const SampleResult r =
                Shade(ctx, cam.pose.center, ray_dir(x, y, fu, fv), 0, 0, stratum, rng);
            if (r.captured) {
              sum_captured += r.radiance;
              ++n_captured;
            } else {
              sum += r.radiance;
            }
            if (r.dynamic) (r.kind == DynamicKind::kMoving ? moving : rig) = true;
          }
        }
        const int n_samples = axis * axis, n_lit = n_samples - n_captured;
        Rgb c = sum / static_cast<float>(std::max(1, n_lit));
        const double du = x + 0.5 - cam.k.cx, dv = y + 0.5 - cam.k.cy;
        const float vig = static_cast<float>(1.0 - vignetting * (du * du + dv * dv) / r2max);
        c = c.cwiseProduct(look.white_balance) * (look.exposure * vig);
        for (int k = 0; k < 3; ++k) {
          // Filmic shoulder so sunlit white paint does not clip, then sensor noise.
          float lin = 1.f - std::exp(-1.25f * c[k]);
          const float sigma =
              std::sqrt(look.shot_noise * std::max(lin, 0.f) + look.read_noise * look.read_noise);
          lin += static_cast<float>(rng.Normal()) * sigma;
          if (n_captured > 0) lin = (lin * n_lit + sum_captured[k]) / n_samples;
          row[3 * x + (2 - k)] = ToByte(lin);  // BGR
        }
        if (moving) out.moving.at<uint8_t>(y, x) = 255;
        if (rig) out.rig.at<uint8_t>(y, x) = 255;
      }
    }
  });
  return out;
}

cv::Mat RenderCoverage(const Tracer& tracer, const Tracer::Dynamic& dyn, const Camera& cam,
                       DynamicKind kind, int n) {
  const int w = cam.k.width, h = cam.k.height;
  cv::Mat out = cv::Mat::zeros(h, w, CV_8U);
  tbb::parallel_for(tbb::blocked_range<int>(0, h), [&](const tbb::blocked_range<int>& rows) {
    for (int y = rows.begin(); y < rows.end(); ++y) {
      for (int x = 0; x < w; ++x) {
        bool hit = false;
        for (int sy = 0; sy < n && !hit; ++sy) {
          for (int sx = 0; sx < n && !hit; ++sx) {
            const Vec3 d = cam.RayDirection(x + (sx + 0.5) / n, y + (sy + 0.5) / n);
            // The dynamic set alone: the rig is always nearer than the city.
            RTCIntersectContext ctx;
            rtcInitIntersectContext(&ctx);
            RTCRayHit rh;
            FillRay(rh.ray, cam.pose.center, d, 0.f, 1e7f);
            rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
            rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
            rtcIntersect1(dyn.handle(), &ctx, &rh);
            hit = rh.hit.geomID != RTC_INVALID_GEOMETRY_ID && dyn.set().kind[rh.hit.primID] == kind;
          }
        }
        if (hit) out.at<uint8_t>(y, x) = 255;
      }
    }
  });
  return out;
}

}  // namespace citymesh::sim
