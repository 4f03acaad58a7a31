#include "tests/sim/lidar.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <cmath>

#include "tests/sim/random.h"

namespace citymesh::sim {

std::vector<LidarPoint> ScanReference(const Survey& survey, const Tracer& tracer,
                                      const LidarOptions& opt, uint64_t seed) {
  // Scanner poses: sampled along consecutive stations of the same platform run (stations
  // farther apart than a few spacings belong to different runs and are not joined).
  struct ScanPose {
    Vec3 origin;
    double yaw;
    uint8_t platform;
  };
  std::vector<ScanPose> poses;
  for (size_t i = 0; i + 1 < survey.stations.size(); ++i) {
    const Station& a = survey.stations[i];
    const Station& b = survey.stations[i + 1];
    if (a.platform == Platform::kAerial || a.platform != b.platform) continue;
    const double gap = (b.position - a.position).head<2>().norm();
    if (gap > 10.0 || b.distance_m - a.distance_m > 10.0) continue;
    const double h = a.platform == Platform::kMms ? 2.6 : 2.15;
    const int n = std::max(1, static_cast<int>(std::ceil(gap / opt.profile_spacing_m)));
    for (int k = 0; k < n; ++k) {
      const double f = static_cast<double>(k) / n;
      const Vec3 p = a.position + (b.position - a.position) * f;
      const double yaw =
          std::atan2(b.position.y() - a.position.y(), b.position.x() - a.position.x());
      poses.push_back(
          {p + Vec3(0, 0, h), yaw, a.platform == Platform::kMms ? uint8_t{1} : uint8_t{2}});
    }
  }
  const int per_profile = static_cast<int>(std::lround(360.0 / opt.angle_step_deg));
  // Two crossed profile planes per pose: normals at ±45° from the direction of travel, so
  // façades are hit both ahead of and behind the platform.
  std::vector<std::vector<LidarPoint>> per_pose(poses.size());
  tbb::parallel_for(tbb::blocked_range<size_t>(0, poses.size()), [&](const auto& range) {
    for (size_t i = range.begin(); i < range.end(); ++i) {
      const ScanPose& sp = poses[i];
      Rng rng(seed, Stream::kLidar, i);
      for (int plane = 0; plane < 2; ++plane) {
        const double nyaw = sp.yaw + (plane == 0 ? 1 : -1) * kPi / 4;
        const Vec3 normal(std::cos(nyaw), std::sin(nyaw), 0);
        const Vec3 a = normal.cross(Vec3::UnitZ()).normalized();
        for (int k = 0; k < per_profile; ++k) {
          const double ang = Deg2Rad(k * opt.angle_step_deg);
          const Vec3 d = (a * std::cos(ang) + Vec3::UnitZ() * std::sin(ang)).normalized();
          const Hit h = tracer.Intersect(sp.origin, d, 0.3f, static_cast<float>(opt.max_range_m));
          const double noise = rng.Normal(opt.range_sigma_m);
          if (!h.valid) continue;
          const double r = h.t + noise;
          per_pose[i].push_back({sp.origin + d * r, sp.platform,
                                 static_cast<uint8_t>(tracer.scene().face_material[h.prim]),
                                 static_cast<float>(r)});
        }
      }
    }
  });
  std::vector<LidarPoint> out;
  for (auto& v : per_pose) out.insert(out.end(), v.begin(), v.end());
  return out;
}

}  // namespace citymesh::sim
