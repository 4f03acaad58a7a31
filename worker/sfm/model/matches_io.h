// Verified matches between image pairs (stage match → stage sfm) and their file,
// artifacts/matches.bin.
//
// File layout, little-endian: "CMMATCH1", uint32 pair_count; per pair: int32 image_a, image_b,
// uint8 kind, uint32 putative, uint32 count, then count × uint32 {feature_a, feature_b}.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace citymesh::sfm {

// Which blocks a pair joins: within the aerial block, within the terrestrial block (MMS and
// backpack together), or across (aerial ↔ terrestrial).
enum class PairKind : uint8_t { kAerial = 0, kTerrestrial = 1, kCross = 2 };
std::string_view PairKindName(PairKind kind);  // "aerial", "terrestrial", "cross"

struct FeatureMatch {
  uint32_t feature_a = 0, feature_b = 0;  // indices into the images' ImageFeatures
  bool operator==(const FeatureMatch&) const = default;
};

struct PairMatches {
  int image_a = 0, image_b = 0;  // indices into Block::images, image_a != image_b
  PairKind kind = PairKind::kAerial;
  uint32_t putative = 0;              // matches before geometric verification
  std::vector<FeatureMatch> matches;  // geometrically verified
  bool operator==(const PairMatches&) const = default;
};

absl::Status WriteMatches(const std::filesystem::path& path, const std::vector<PairMatches>& pairs);
// InvalidArgument naming the file when it is truncated or malformed.
absl::StatusOr<std::vector<PairMatches>> ReadMatches(const std::filesystem::path& path);

}  // namespace citymesh::sfm
