#include "worker/texture/visibility.h"

#include <embree3/rtcore.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <limits>

namespace citymesh::texture {
namespace {

// Embree calls this from C code, so it must not throw; an Embree error is a broken invariant
// (out of memory or a bad buffer), after which no visibility answer can be trusted.
void EmbreeError(void*, RTCError code, const char* str) {
  std::fprintf(stderr, "texture: Embree error %d: %s\n", static_cast<int>(code), str);
  std::abort();
}

RTCRay MakeRay(const Eigen::Vector3d& from, const Eigen::Vector3d& unit_dir, float tfar) {
  RTCRay ray;
  ray.org_x = static_cast<float>(from.x());
  ray.org_y = static_cast<float>(from.y());
  ray.org_z = static_cast<float>(from.z());
  ray.dir_x = static_cast<float>(unit_dir.x());
  ray.dir_y = static_cast<float>(unit_dir.y());
  ray.dir_z = static_cast<float>(unit_dir.z());
  ray.tnear = 0.f;
  ray.tfar = tfar;
  ray.time = 0.f;
  ray.mask = 0xFFFFFFFFu;
  ray.id = 0;
  ray.flags = 0;
  return ray;
}

}  // namespace

Visibility::Visibility(const dense::TriangleMesh& mesh) {
  device_ = rtcNewDevice(nullptr);
  if (device_ == nullptr) {
    std::fprintf(stderr, "texture: cannot create an Embree device\n");
    std::abort();
  }
  rtcSetDeviceErrorFunction(device_, EmbreeError, nullptr);
  scene_ = rtcNewScene(device_);
  RTCGeometry g = rtcNewGeometry(device_, RTC_GEOMETRY_TYPE_TRIANGLE);
  float* v = static_cast<float*>(
      rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float),
                              std::max<size_t>(1, mesh.vertices.size())));
  for (size_t i = 0; i < mesh.vertices.size(); ++i) {
    for (int k = 0; k < 3; ++k) v[3 * i + k] = static_cast<float>(mesh.vertices[i][k]);
  }
  unsigned* f = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), mesh.faces.size()));
  for (size_t i = 0; i < mesh.faces.size(); ++i) {
    for (int k = 0; k < 3; ++k) f[3 * i + k] = mesh.faces[i][k];
  }
  rtcCommitGeometry(g);
  rtcAttachGeometry(scene_, g);
  rtcReleaseGeometry(g);
  rtcCommitScene(scene_);
}

Visibility::~Visibility() {
  rtcReleaseScene(scene_);
  rtcReleaseDevice(device_);
}

bool Visibility::Visible(const Eigen::Vector3d& from, const Eigen::Vector3d& to) const {
  const Eigen::Vector3d d = to - from;
  const double length = d.norm();
  if (!(length > 0)) return true;
  const double stop = length - std::max(0.01, 1e-4 * length);
  if (stop <= 0) return true;
  RTCIntersectContext context;
  rtcInitIntersectContext(&context);
  RTCRay ray = MakeRay(from, d / length, static_cast<float>(stop));
  rtcOccluded1(scene_, &context, &ray);
  // Embree sets tfar to −inf when the ray is occluded.
  return ray.tfar >= 0.f;
}

double Visibility::FirstHit(const Eigen::Vector3d& from, const Eigen::Vector3d& dir) const {
  RTCIntersectContext context;
  rtcInitIntersectContext(&context);
  RTCRayHit hit;
  hit.ray = MakeRay(from, dir, std::numeric_limits<float>::infinity());
  hit.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  hit.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(scene_, &context, &hit);
  if (hit.hit.geomID == RTC_INVALID_GEOMETRY_ID) return std::numeric_limits<double>::infinity();
  return hit.ray.tfar;
}

}  // namespace citymesh::texture
