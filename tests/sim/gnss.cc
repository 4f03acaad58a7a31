#include "tests/sim/gnss.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "tests/sim/random.h"

namespace citymesh::sim {

void GnssOptions::Check() const {
  auto positive = [](double v, const char* name) {
    if (!(v > 0)) throw std::invalid_argument(std::string(name) + " must be > 0");
  };
  positive(aerial_sigma_m, "aerial_sigma_m");
  positive(aerial_sigma_z_m, "aerial_sigma_z_m");
  positive(aerial_sigma_deg, "aerial_sigma_deg");
  positive(mms_sigma_min_m, "mms_sigma_min_m");
  positive(mms_heading_sigma_deg, "mms_heading_sigma_deg");
  positive(mms_correlation_m, "mms_correlation_m");
  positive(backpack_sigma_min_m, "backpack_sigma_min_m");
  positive(backpack_heading_sigma_deg, "backpack_heading_sigma_deg");
  if (mms_sigma_max_m < mms_sigma_min_m)
    throw std::invalid_argument("mms_sigma_max_m must be >= mms_sigma_min_m");
  if (backpack_sigma_max_m < backpack_sigma_min_m)
    throw std::invalid_argument("backpack_sigma_max_m must be >= backpack_sigma_min_m");
  if (backpack_drift_m_per_sqrt_m < 0)
    throw std::invalid_argument("backpack_drift_m_per_sqrt_m must be >= 0");
}

namespace {

// Fraction of sky directions above 15° elevation blocked by the city, seen from p: the
// multipath / satellite-visibility proxy of the street canyon.
double CanyonFactor(const Tracer& tracer, const Vec3& p) {
  int blocked = 0, total = 0;
  for (int ring = 0; ring < 3; ++ring) {
    const double el = 15.0 + 22.0 * ring;
    for (int k = 0; k < 16; ++k) {
      const Vec3 d = DirectionFromAzEl(22.5 * k + 7.5 * ring, el);
      blocked += tracer.Occluded(p, d, 0.f, 500.f) ? 1 : 0;
      ++total;
    }
  }
  return static_cast<double>(blocked) / total;
}

}  // namespace

std::vector<InitialEo> PerturbStations(const Survey& survey, const Tracer& tracer,
                                       const GnssOptions& opt, uint64_t seed) {
  opt.Check();
  std::vector<InitialEo> out(survey.stations.size());
  // Gauss–Markov states per platform, advanced in station order (stations are time-ordered
  // within a platform).
  Vec3 bias[3] = {Vec3::Zero(), Vec3::Zero(), Vec3::Zero()};
  Vec3 drift[3] = {Vec3::Zero(), Vec3::Zero(), Vec3::Zero()};
  double heading_bias[3] = {0, 0, 0}, last_dist[3] = {0, 0, 0};
  bool started[3] = {false, false, false};
  for (size_t i = 0; i < survey.stations.size(); ++i) {
    const Station& st = survey.stations[i];
    const int pi = static_cast<int>(st.platform);
    Rng rng(seed, Stream::kGnss, i);
    InitialEo& eo = out[i];
    const Mat3 r_true = BodyRotation(st);
    if (st.platform == Platform::kAerial) {
      const Vec3 e(rng.Normal(opt.aerial_sigma_m), rng.Normal(opt.aerial_sigma_m),
                   rng.Normal(opt.aerial_sigma_z_m));
      const double s = Deg2Rad(opt.aerial_sigma_deg);
      eo.position = st.position + e;
      eo.world_from_body = RotVec(Vec3(rng.Normal(s), rng.Normal(s), rng.Normal(s))) * r_true;
      eo.sigma_m = Vec3(opt.aerial_sigma_m, opt.aerial_sigma_m, opt.aerial_sigma_z_m);
      eo.sigma_deg = opt.aerial_sigma_deg;
      continue;
    }
    const bool mms = st.platform == Platform::kMms;
    eo.canyon = CanyonFactor(tracer, st.position + Vec3(0, 0, 2.5));
    const double lo = mms ? opt.mms_sigma_min_m : opt.backpack_sigma_min_m;
    const double hi = mms ? opt.mms_sigma_max_m : opt.backpack_sigma_max_m;
    const double sigma = lo + (hi - lo) * eo.canyon;
    const double ds = started[pi] ? std::max(0.0, st.distance_m - last_dist[pi]) : 1e9;
    const double phi = std::exp(-ds / opt.mms_correlation_m);
    const double q = std::sqrt(1.0 - phi * phi);
    const Vec3 innovation(rng.Normal(), rng.Normal(), rng.Normal());
    bias[pi] =
        phi * bias[pi] + q * sigma * Vec3(innovation.x(), innovation.y(), 1.5 * innovation.z());
    const double hs = Deg2Rad(mms ? opt.mms_heading_sigma_deg : opt.backpack_heading_sigma_deg);
    heading_bias[pi] = phi * heading_bias[pi] + q * hs * rng.Normal();
    double drift_sigma = 0;
    if (!mms && started[pi]) {
      const double step = opt.backpack_drift_m_per_sqrt_m * std::sqrt(std::min(ds, 50.0));
      drift[pi] += Vec3(rng.Normal(step), rng.Normal(step), rng.Normal(0.5 * step));
      drift_sigma = drift[pi].head<2>().norm();
    }
    started[pi] = true;
    last_dist[pi] = st.distance_m;
    const Vec3 white(rng.Normal(0.1 * sigma), rng.Normal(0.1 * sigma), rng.Normal(0.15 * sigma));
    eo.position = st.position + bias[pi] + drift[pi] + white;
    const double tilt = Deg2Rad(mms ? 0.02 : 0.3);
    eo.world_from_body =
        RotVec(Vec3(rng.Normal(tilt), rng.Normal(tilt), heading_bias[pi] + rng.Normal(0.2 * hs))) *
        r_true;
    const double declared = std::clamp(std::hypot(sigma, drift_sigma), lo, mms ? hi : 2 * hi);
    eo.sigma_m = Vec3(declared, declared, 1.5 * declared);
    eo.sigma_deg = Rad2Deg(hs);
  }
  return out;
}

}  // namespace citymesh::sim
