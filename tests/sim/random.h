// Deterministic random numbers. Every random decision is drawn from a generator seeded by a hash
// of (run seed, purpose, indices), never from a generator shared across threads, so the output is
// byte-identical for one seed however the work is scheduled. We avoid <random>'s distributions
// because their algorithms are implementation-defined.
#pragma once

#include <cmath>
#include <cstdint>
#include <initializer_list>

namespace citymesh::sim {

inline uint64_t SplitMix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

inline uint64_t HashCombine(std::initializer_list<uint64_t> parts) {
  uint64_t h = 0x243F6A8885A308D3ull;
  for (uint64_t p : parts) h = SplitMix64(h ^ SplitMix64(p));
  return h;
}

// Purposes of random streams, so two uses of the same indices never correlate.
enum class Stream : uint64_t {
  kScene = 1,
  kPixel = 2,
  kSensorNoise = 3,
  kGnss = 4,
  kGcp = 5,
  kLidar = 6,
  kMoving = 7,
  kIntrinsics = 8,
};

// xoshiro256** — small, fast, good statistical quality.
class Rng {
 public:
  explicit Rng(uint64_t seed) {
    for (auto& s : s_) s = seed = SplitMix64(seed);
  }
  Rng(uint64_t seed, Stream stream, uint64_t a = 0, uint64_t b = 0, uint64_t c = 0)
      : Rng(HashCombine({seed, static_cast<uint64_t>(stream), a, b, c})) {}

  uint64_t Next() {
    const uint64_t result = Rotl(s_[1] * 5, 7) * 9;
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = Rotl(s_[3], 45);
    return result;
  }
  // Uniform in [0, 1) with 53 random bits.
  double Uniform() { return static_cast<double>(Next() >> 11) * 0x1.0p-53; }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  int UniformInt(int lo, int hi_inclusive) {
    return lo + static_cast<int>(Next() % static_cast<uint64_t>(hi_inclusive - lo + 1));
  }
  bool Bernoulli(double p) { return Uniform() < p; }
  // Standard normal by Box–Muller (one value per call; the second is discarded for simplicity).
  double Normal() {
    double u1 = Uniform();
    if (u1 < 1e-300) u1 = 1e-300;
    const double u2 = Uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }
  double Normal(double sigma) { return sigma * Normal(); }

 private:
  static uint64_t Rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t s_[4];
};

// Stateless hash of lattice coordinates to [0, 1): the basis of procedural noise and of
// per-element variation (brick colour, tile shade) in the materials.
// Cheap on purpose: it runs a few dozen times per shaded sample.
inline uint32_t Hash32(int32_t x, int32_t y, uint32_t salt) {
  uint32_t h = static_cast<uint32_t>(x) * 0x8DA6B343u ^ static_cast<uint32_t>(y) * 0xD8163841u ^
               salt * 0xCB1AB31Fu;
  h ^= h >> 16;
  h *= 0x7FEB352Du;
  h ^= h >> 15;
  h *= 0x846CA68Bu;
  h ^= h >> 16;
  return h;
}
inline float HashToUnit(int32_t x, int32_t y, uint32_t salt) {
  return static_cast<float>(Hash32(x, y, salt) >> 8) * (1.0f / 16777216.0f);
}

}  // namespace citymesh::sim
