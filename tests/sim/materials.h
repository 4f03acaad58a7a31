// Procedural materials with detail from metres down to millimetres, so that features exist both
// at 6 cm (aerial) and at 1 cm (terrestrial) ground sampling distance. Every pattern is a pure
// function of the surface point in world coordinates: the same spot looks the same from every
// camera (multi-view consistency), and octaves finer than the pixel footprint are faded out
// (anti-aliasing without supersampling textures).
#pragma once

#include <Eigen/Core>
#include <cstdint>

#include "tests/sim/scene.h"

namespace citymesh::sim {

using Rgb = Eigen::Vector3f;  // linear reflectance / radiance

struct SurfaceSample {
  Vec3 p;  // local frame
  Vec3 n;  // unit normal, facing the viewer
  Material material;
  uint32_t param;     // Scene::face_param or the moving object's parameter
  float footprint_m;  // size of one pixel on the surface
};

struct MaterialResponse {
  Rgb albedo;          // diffuse reflectance
  float mirror = 0.f;  // specular reflectance at normal incidence (glass), Fresnel added later
};

MaterialResponse EvaluateMaterial(const Scene& scene, const SurfaceSample& s);

// Flags carried in the high bits of the parameter.
constexpr uint32_t kParamNoWindows = 1u << 24;  // parapet bands: no window grid
constexpr uint32_t kParamCarGlass = 1u << 25;   // car cabins: tinted windows

}  // namespace citymesh::sim
