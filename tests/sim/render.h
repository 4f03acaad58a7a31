// Embree ray tracing of the static city plus a per-image dynamic set, and the camera simulation
// around it: distortion, supersampling, sun + sky with shadows, glass reflections, vignetting,
// white balance, exposure and sensor noise. Output is 8-bit BGR, ready for JPEG.
#pragma once

#include <embree3/rtcore.h>

#include <memory>
#include <opencv2/core.hpp>
#include <string>

#include "tests/sim/materials.h"
#include "tests/sim/moving.h"
#include "tests/sim/platforms.h"
#include "tests/sim/scene.h"

namespace citymesh::sim {

struct Hit {
  bool valid = false;
  float t = 0;
  int layer = -1;  // 0 static scene, 1 dynamic set
  uint32_t prim = 0;
  float u = 0, v = 0;  // barycentric: p = (1 - u - v) * v0 + u * v1 + v * v2
};

// Owns the Embree device and the static scene's BVH; dynamic sets are committed per image.
class Tracer {
 public:
  explicit Tracer(const Scene& scene);
  ~Tracer();
  Tracer(const Tracer&) = delete;
  Tracer& operator=(const Tracer&) = delete;

  class Dynamic {
   public:
    Dynamic(const Tracer& tracer, const DynamicSet& set);
    ~Dynamic();
    Dynamic(const Dynamic&) = delete;
    Dynamic& operator=(const Dynamic&) = delete;
    RTCScene handle() const { return scene_; }
    const DynamicSet& set() const { return set_; }

   private:
    RTCScene scene_ = nullptr;
    const DynamicSet& set_;
  };

  Hit Intersect(const Vec3& org, const Vec3& dir, float tnear, float tfar,
                const Dynamic* dyn = nullptr) const;
  bool Occluded(const Vec3& org, const Vec3& dir, float tnear, float tfar,
                const Dynamic* dyn = nullptr) const;
  const Scene& scene() const { return scene_; }
  RTCDevice device() const { return device_; }

 private:
  const Scene& scene_;
  RTCDevice device_ = nullptr;
  RTCScene static_ = nullptr;
};

// Illumination and camera response of one collection campaign (platform + date).
struct Look {
  Vec3 sun_dir;  // towards the sun, local ENU
  Rgb sun = Rgb(2.0f, 1.95f, 1.8f);
  Rgb sky = Rgb(0.45f, 0.55f, 0.75f);
  Rgb sky_zenith = Rgb(0.25f, 0.4f, 0.75f), sky_horizon = Rgb(0.75f, 0.8f, 0.9f);
  float exposure = 1.0f;
  Rgb white_balance = Rgb(1, 1, 1);
  float read_noise = 0.004f, shot_noise = 0.0004f;
  int samples_per_pixel = 4;  // 2x2 stratified, jittered
  // Photogrammetric textures are photographs: they already hold the light, the shadows and the
  // camera response of the images they were cut from. With this set, a textured face shows its
  // texture as it is (no sun, sky or shadow on it) and the camera adds no white balance,
  // exposure, vignetting, tone curve or noise, so a texel comes out as the byte it was. The
  // simulator's own textured scenes (albedo maps) leave it off.
  bool textures_are_captured = false;
};
// Sun direction for Hong Kong (22.32 N, 114.21 E) at a Unix time (NOAA low-accuracy formulas).
Vec3 SunDirection(double unix_s, double* elevation_deg = nullptr, double* azimuth_deg = nullptr);
Look CampaignLook(Platform p, double unix_s);

struct RenderOutput {
  cv::Mat image;   // CV_8UC3, BGR
  cv::Mat moving;  // CV_8U, 255 where a moving object covers any sample of the pixel
  cv::Mat rig;     // CV_8U, 255 where the platform body covers any sample of the pixel
};

// Renders one image. The random numbers of a pixel depend only on (seed, image_id, pixel), so
// the result is independent of threading.
RenderOutput RenderImage(const Tracer& tracer, const Tracer::Dynamic& dyn, const Camera& camera,
                         const Look& look, double vignetting, uint64_t seed, uint64_t image_id);

// Coverage of the dynamic set's faces of one kind (no shading): platform masks.
cv::Mat RenderCoverage(const Tracer& tracer, const Tracer::Dynamic& dyn, const Camera& camera,
                       DynamicKind kind, int samples_per_axis);

}  // namespace citymesh::sim
