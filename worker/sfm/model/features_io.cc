#include "worker/sfm/model/features_io.h"

#include "absl/strings/str_cat.h"
#include "worker/core/task_dir.h"
#include "worker/sfm/model/binary_io.h"

namespace citymesh::sfm {
namespace {
constexpr std::string_view kMagic = "CMSIFT01";
}

std::string FeaturesArtifactName(const std::string& image_file) {
  return "features/" + image_file + ".sift";
}

absl::Status WriteFeatures(const std::filesystem::path& path, const ImageFeatures& features) {
  if (features.descriptors.size() != features.size() * ImageFeatures::kDescriptorDim) {
    return absl::InternalError(absl::StrCat(path.string(), ": ", features.descriptors.size(),
                                            " descriptor bytes for ", features.size(),
                                            " keypoints"));
  }
  std::string out(kMagic);
  out.reserve(out.size() + 16 + features.size() * (16 + ImageFeatures::kDescriptorDim));
  internal::Append(out, static_cast<uint32_t>(features.width));
  internal::Append(out, static_cast<uint32_t>(features.height));
  internal::Append(out, static_cast<uint32_t>(features.size()));
  internal::Append(out, static_cast<uint32_t>(ImageFeatures::kDescriptorDim));
  for (const Keypoint& k : features.keypoints) {
    internal::Append(out, k.x);
    internal::Append(out, k.y);
    internal::Append(out, k.scale);
    internal::Append(out, k.orientation);
  }
  out.append(reinterpret_cast<const char*>(features.descriptors.data()),
             features.descriptors.size());
  return core::WriteFileAtomically(path, out);
}

absl::StatusOr<ImageFeatures> ReadFeatures(const std::filesystem::path& path) {
  absl::StatusOr<std::string> data = core::ReadFileToString(path);
  if (!data.ok()) return data.status();
  auto bad = [&](const std::string& why) {
    return absl::InvalidArgumentError(
        absl::StrCat(path.string(), ": not a features file (", why, ")"));
  };
  if (data->compare(0, kMagic.size(), kMagic) != 0) return bad("bad magic");
  internal::Reader reader(std::string_view(*data).substr(kMagic.size()));
  uint32_t width = 0, height = 0, count = 0, dim = 0;
  if (!reader.Read(&width) || !reader.Read(&height) || !reader.Read(&count) || !reader.Read(&dim)) {
    return bad("truncated header");
  }
  if (dim != ImageFeatures::kDescriptorDim) return bad("descriptor size is not 128");
  if (reader.remaining() != static_cast<size_t>(count) * (16 + dim)) {
    return bad("size does not match the keypoint count");
  }
  ImageFeatures features;
  features.width = static_cast<int>(width);
  features.height = static_cast<int>(height);
  features.keypoints.resize(count);
  for (Keypoint& k : features.keypoints) {
    reader.Read(&k.x);
    reader.Read(&k.y);
    reader.Read(&k.scale);
    reader.Read(&k.orientation);
  }
  features.descriptors.resize(static_cast<size_t>(count) * dim);
  reader.ReadBytes(features.descriptors.data(), features.descriptors.size());
  return features;
}

}  // namespace citymesh::sfm
