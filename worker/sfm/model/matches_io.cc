#include "worker/sfm/model/matches_io.h"

#include "absl/strings/str_cat.h"
#include "worker/core/task_dir.h"
#include "worker/sfm/model/binary_io.h"

namespace citymesh::sfm {
namespace {
constexpr std::string_view kMagic = "CMMATCH1";
}

std::string_view PairKindName(PairKind kind) {
  switch (kind) {
    case PairKind::kAerial:
      return "aerial";
    case PairKind::kTerrestrial:
      return "terrestrial";
    case PairKind::kCross:
      return "cross";
  }
  return "unknown";
}

absl::Status WriteMatches(const std::filesystem::path& path,
                          const std::vector<PairMatches>& pairs) {
  std::string out(kMagic);
  internal::Append(out, static_cast<uint32_t>(pairs.size()));
  for (const PairMatches& p : pairs) {
    internal::Append(out, static_cast<int32_t>(p.image_a));
    internal::Append(out, static_cast<int32_t>(p.image_b));
    internal::Append(out, static_cast<uint8_t>(p.kind));
    internal::Append(out, p.putative);
    internal::Append(out, static_cast<uint32_t>(p.matches.size()));
    for (const FeatureMatch& m : p.matches) {
      internal::Append(out, m.feature_a);
      internal::Append(out, m.feature_b);
    }
  }
  return core::WriteFileAtomically(path, out);
}

absl::StatusOr<std::vector<PairMatches>> ReadMatches(const std::filesystem::path& path) {
  absl::StatusOr<std::string> data = core::ReadFileToString(path);
  if (!data.ok()) return data.status();
  auto bad = [&](const std::string& why) {
    return absl::InvalidArgumentError(
        absl::StrCat(path.string(), ": not a matches file (", why, ")"));
  };
  if (data->compare(0, kMagic.size(), kMagic) != 0) return bad("bad magic");
  internal::Reader reader(std::string_view(*data).substr(kMagic.size()));
  uint32_t count = 0;
  if (!reader.Read(&count)) return bad("truncated header");
  std::vector<PairMatches> pairs;
  // Each pair takes at least 17 bytes: a huge count in a short file is malformed, not a reason
  // to reserve gigabytes.
  if (static_cast<size_t>(count) * 17 > reader.remaining()) return bad("pair count too large");
  pairs.reserve(count);
  for (uint32_t i = 0; i < count; ++i) {
    PairMatches p;
    int32_t a = 0, b = 0;
    uint8_t kind = 0;
    uint32_t n = 0;
    if (!reader.Read(&a) || !reader.Read(&b) || !reader.Read(&kind) || !reader.Read(&p.putative) ||
        !reader.Read(&n)) {
      return bad(absl::StrCat("truncated at pair ", i));
    }
    if (kind > static_cast<uint8_t>(PairKind::kCross))
      return bad(absl::StrCat("pair ", i, " kind"));
    if (a < 0 || b < 0 || a == b) return bad(absl::StrCat("pair ", i, " image indices"));
    if (static_cast<size_t>(n) * 8 > reader.remaining()) {
      return bad(absl::StrCat("truncated at pair ", i));
    }
    p.image_a = a, p.image_b = b, p.kind = static_cast<PairKind>(kind);
    p.matches.resize(n);
    for (FeatureMatch& m : p.matches) {
      reader.Read(&m.feature_a);
      reader.Read(&m.feature_b);
    }
    pairs.push_back(std::move(p));
  }
  if (reader.remaining() != 0) return bad("trailing bytes");
  return pairs;
}

}  // namespace citymesh::sfm
