#include "tests/sim/moving.h"

#include <cmath>

#include "tests/sim/materials.h"
#include "tests/sim/random.h"

namespace citymesh::sim {
namespace {

void Tag(DynamicSet* out, DynamicKind k) { out->kind.resize(out->mesh.faces.size(), k); }

double Wrap(double s, double len) {
  double r = std::fmod(s, len);
  return r < 0 ? r + len : r;
}

// Back and forth between a and b at unit speed parameter s.
double PingPong(double s, double a, double b) {
  const double len = b - a;
  const double r = Wrap(s, 2 * len);
  return a + (r < len ? r : 2 * len - r);
}

}  // namespace

void AddMovingObjects(const Scene& scene, double time_s, const Vec3& camera, double keep_clear_m,
                      double max_range_m, uint64_t seed, DynamicSet* out) {
  auto clear = [&](const Vec3& p) {
    const double d = (p.head<2>() - camera.head<2>()).norm();
    return d >= keep_clear_m && d <= max_range_m;
  };
  // Time relative to a fixed epoch keeps the phase arithmetic well inside double precision.
  const double t = time_s - 1.4e9;
  for (size_t li = 0; li < scene.car_lanes.size(); ++li) {
    const CarLane& lane = scene.car_lanes[li];
    const double len = lane.path.Length();
    for (int k = 0; k < scene.cars_per_lane; ++k) {
      Rng rng(seed, Stream::kMoving, li, static_cast<uint64_t>(k));
      const double s0 = len * (k + 0.6 * rng.Uniform()) / scene.cars_per_lane;
      Vec3 tan;
      const Vec3 p = lane.path.At(Wrap(s0 + lane.speed_mps * t, len), &tan);
      if (!clear(p)) continue;
      const double yaw = std::atan2(tan.y(), tan.x());
      const uint32_t colour = static_cast<uint32_t>(rng.Next() & 0xFFFF);
      AppendOrientedBox(&out->mesh, p + Vec3(0, 0, 0.7), {2.2, 0.88, 0.4}, yaw, Material::kCarPaint,
                        colour);
      AppendOrientedBox(&out->mesh, p - tan * 0.3 + Vec3(0, 0, 1.37), {1.15, 0.8, 0.27}, yaw,
                        Material::kCarPaint, colour | kParamCarGlass);
    }
  }
  auto person = [&](const Vec3& p, double yaw, uint32_t cloth) {
    AppendOrientedBox(&out->mesh, p + Vec3(0, 0, 0.8), {0.14, 0.23, 0.8}, yaw, Material::kPerson,
                      cloth);
    AppendSphere(&out->mesh, p + Vec3(0, 0, 1.72), 0.11, yaw, Material::kSkin, 0);
  };
  for (size_t wi = 0; wi < scene.sidewalk_paths.size(); ++wi) {
    const Path& walk = scene.sidewalk_paths[wi];
    const double len = walk.Length();
    for (int k = 0; k < scene.pedestrians_per_sidewalk; ++k) {
      Rng rng(seed, Stream::kMoving, 1000 + wi, static_cast<uint64_t>(k));
      const double speed = rng.Uniform(1.0, 1.6) * (rng.Bernoulli(0.5) ? 1 : -1);
      const double lateral = rng.Uniform(-0.9, 0.9);
      Vec3 tan;
      const Vec3 c = walk.At(Wrap(len * rng.Uniform() + speed * t, len), &tan);
      const Vec3 p = c + Vec3(-tan.y(), tan.x(), 0) * lateral;
      if (!clear(p)) continue;
      person(p, std::atan2(tan.y(), tan.x()), static_cast<uint32_t>(rng.Next() & 0xFFFF));
    }
  }
  if (!scene.alley_path.points.empty()) {  // one resident walking up and down the alley
    const double len = scene.alley_path.Length();
    Vec3 tan;
    const Vec3 p = scene.alley_path.At(PingPong(1.1 * t, 2.5, len - 1.0), &tan);
    if (clear(p)) person(p + Vec3(-tan.y(), tan.x(), 0) * 0.6, std::atan2(tan.y(), tan.x()), 3);
  }
  Tag(out, DynamicKind::kMoving);
}

void AddRigBody(const Station& st, DynamicSet* out) {
  const Mat3 r = BodyRotation(st);
  const auto at = [&](double x, double y, double z) {
    return Vec3(st.position + r * Vec3(x, y, z));
  };
  if (st.platform == Platform::kMms) {
    AppendOrientedBox(&out->mesh, at(-0.05, 0, 0.7), {2.25, 0.9, 0.35}, st.yaw,
                      Material::kRigVehicle, 0);
    AppendOrientedBox(&out->mesh, at(-0.2, 0, 1.27), {1.1, 0.8, 0.22}, st.yaw,
                      Material::kRigVehicle, 0);
    AppendOrientedBox(&out->mesh, at(0, 0, 1.9), {0.15, 0.15, 0.4}, st.yaw, Material::kMetal, 0);
  } else if (st.platform == Platform::kBackpack) {
    AppendSphere(&out->mesh, at(0.12, 0, 1.7), 0.11, st.yaw, Material::kSkin, 0);
    AppendOrientedBox(&out->mesh, at(0.02, 0, 1.47), {0.12, 0.23, 0.06}, st.yaw,
                      Material::kRigOperator, 0);
    AppendOrientedBox(&out->mesh, at(0.02, 0, 1.15), {0.12, 0.2, 0.28}, st.yaw,
                      Material::kRigOperator, 0);
    AppendOrientedBox(&out->mesh, at(0.02, 0, 0.44), {0.1, 0.16, 0.44}, st.yaw,
                      Material::kRigOperator, 0);
    AppendOrientedBox(&out->mesh, at(-0.2, 0, 1.2), {0.08, 0.17, 0.25}, st.yaw,
                      Material::kRigOperator, 0);
    AppendOrientedBox(&out->mesh, at(-0.15, 0, 1.72), {0.02, 0.02, 0.27}, st.yaw, Material::kMetal,
                      0);
  }
  Tag(out, DynamicKind::kRig);
}

}  // namespace citymesh::sim
