#include "worker/dense/stereo/depth_map.h"

#include <bit>
#include <cstring>
#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "opencv2/imgcodecs.hpp"

namespace citymesh::dense {
namespace fs = std::filesystem;

static_assert(std::endian::native == std::endian::little,
              "the COLMAP map format is little-endian; add byte swapping for this platform");

nlohmann::json DepthMap::MetadataJson() const {
  nlohmann::json rows = nlohmann::json::array();
  for (int r = 0; r < 3; ++r) {
    rows.push_back({world_from_cam(r, 0), world_from_cam(r, 1), world_from_cam(r, 2)});
  }
  return {{"format", std::string(kDepthMapFormat)},
          {"image", image},
          {"platform", std::string(api::PlatformName(platform))},
          {"width", width},
          {"height", height},
          {"fx", fx},
          {"fy", fy},
          {"cx", cx},
          {"cy", cy},
          {"world_from_cam", rows},
          {"center", {center.x(), center.y(), center.z()}},
          {"neighbors", neighbors},
          {"valid_fraction", valid_fraction},
          {"gsd_m", gsd_m}};
}

fs::path DepthMapPath(const fs::path& output_dir, const std::string& image,
                      const std::string& suffix) {
  return output_dir / "depth" / (image + suffix);
}

absl::Status WriteColmapFloatMap(const fs::path& path, const cv::Mat& map) {
  if (map.empty() || map.depth() != CV_32F) {
    return absl::InvalidArgumentError(absl::StrCat(path.string(), ": map must be float32"));
  }
  std::ofstream out(path, std::ios::binary);
  if (!out) return absl::InternalError(absl::StrCat("cannot create ", path.string()));
  const int channels = map.channels();
  out << map.cols << "&" << map.rows << "&" << channels << "&";
  std::vector<cv::Mat> planes;
  cv::split(map, planes);
  for (const cv::Mat& plane : planes) {
    const cv::Mat c = plane.isContinuous() ? plane : plane.clone();
    out.write(reinterpret_cast<const char*>(c.ptr<float>()),
              static_cast<std::streamsize>(c.total() * sizeof(float)));
  }
  out.flush();
  if (!out) return absl::InternalError(absl::StrCat("cannot write ", path.string()));
  return absl::OkStatus();
}

absl::StatusOr<cv::Mat> ReadColmapFloatMap(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path.string()));
  long values[3] = {0, 0, 0};
  for (long& v : values) {
    std::string field;
    if (!std::getline(in, field, '&')) {
      return absl::InvalidArgumentError(absl::StrCat(path.string(), ": truncated header"));
    }
    try {
      size_t used = 0;
      v = std::stol(field, &used);
      if (used != field.size()) throw std::invalid_argument(field);
    } catch (const std::exception&) {
      return absl::InvalidArgumentError(
          absl::StrCat(path.string(), ": bad header field '", field, "'"));
    }
  }
  const long w = values[0], h = values[1], c = values[2];
  if (w <= 0 || h <= 0 || c <= 0 || c > 4 || w * h > (1L << 28)) {
    return absl::InvalidArgumentError(
        absl::StrCat(path.string(), ": implausible size ", w, "x", h, "x", c));
  }
  std::vector<cv::Mat> planes;
  for (long k = 0; k < c; ++k) {
    cv::Mat plane(static_cast<int>(h), static_cast<int>(w), CV_32F);
    in.read(reinterpret_cast<char*>(plane.ptr<float>()),
            static_cast<std::streamsize>(w * h * sizeof(float)));
    if (in.gcount() != static_cast<std::streamsize>(w * h * sizeof(float))) {
      return absl::InvalidArgumentError(absl::StrCat(path.string(), ": truncated data"));
    }
    planes.push_back(plane);
  }
  cv::Mat out;
  cv::merge(planes, out);
  return out;
}

absl::Status WriteDepthMap(const fs::path& output_dir, const DepthMap& map) {
  const cv::Size size(map.width, map.height);
  if (map.depth.type() != CV_32FC1 || map.depth.size() != size || map.sigma.type() != CV_32FC1 ||
      map.sigma.size() != size) {
    return absl::InvalidArgumentError(absl::StrCat(
        map.image, ": depth and sigma must be float32 of ", map.width, "x", map.height));
  }
  if (!map.color.empty() && (map.color.type() != CV_8UC3 || map.color.size() != size)) {
    return absl::InvalidArgumentError(
        absl::StrCat(map.image, ": color must be 8-bit BGR of ", map.width, "x", map.height));
  }
  const fs::path json_path = DepthMapPath(output_dir, map.image, ".json");
  std::error_code ec;
  fs::create_directories(json_path.parent_path(), ec);
  if (ec) {
    return absl::InternalError(
        absl::StrCat("cannot create ", json_path.parent_path().string(), ": ", ec.message()));
  }
  if (absl::Status st =
          WriteColmapFloatMap(DepthMapPath(output_dir, map.image, ".depth.bin"), map.depth);
      !st.ok()) {
    return st;
  }
  if (absl::Status st =
          WriteColmapFloatMap(DepthMapPath(output_dir, map.image, ".sigma.bin"), map.sigma);
      !st.ok()) {
    return st;
  }
  if (!map.color.empty()) {
    const fs::path png = DepthMapPath(output_dir, map.image, ".color.png");
    if (!cv::imwrite(png.string(), map.color)) {
      return absl::InternalError(absl::StrCat("cannot write ", png.string()));
    }
  }
  std::ofstream out(json_path);
  out << map.MetadataJson().dump(1) << "\n";
  out.flush();
  if (!out) return absl::InternalError(absl::StrCat("cannot write ", json_path.string()));
  return absl::OkStatus();
}

absl::StatusOr<DepthMap> ReadDepthMap(const fs::path& output_dir, const std::string& image) {
  const fs::path json_path = DepthMapPath(output_dir, image, ".json");
  std::ifstream in(json_path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", json_path.string()));
  DepthMap map;
  try {
    const nlohmann::json j = nlohmann::json::parse(in);
    if (j.at("format").get<std::string>() != kDepthMapFormat) {
      return absl::InvalidArgumentError(
          absl::StrCat(json_path.string(), ": format is not ", std::string(kDepthMapFormat)));
    }
    map.image = j.at("image").get<std::string>();
    const auto platform = api::ParsePlatform(j.at("platform").get<std::string>());
    if (!platform) {
      return absl::InvalidArgumentError(absl::StrCat(json_path.string(), ": unknown platform"));
    }
    map.platform = *platform;
    map.width = j.at("width").get<int>();
    map.height = j.at("height").get<int>();
    map.fx = j.at("fx").get<double>();
    map.fy = j.at("fy").get<double>();
    map.cx = j.at("cx").get<double>();
    map.cy = j.at("cy").get<double>();
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) {
        map.world_from_cam(r, c) = j.at("world_from_cam").at(r).at(c).get<double>();
      }
      map.center[r] = j.at("center").at(r).get<double>();
    }
    map.neighbors = j.at("neighbors").get<std::vector<std::string>>();
    map.valid_fraction = j.at("valid_fraction").get<double>();
    map.gsd_m = j.at("gsd_m").get<double>();
  } catch (const nlohmann::json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(json_path.string(), ": ", e.what()));
  }
  for (auto [suffix, target] :
       {std::pair{".depth.bin", &map.depth}, std::pair{".sigma.bin", &map.sigma}}) {
    absl::StatusOr<cv::Mat> m = ReadColmapFloatMap(DepthMapPath(output_dir, image, suffix));
    if (!m.ok()) return m.status();
    if (m->channels() != 1 || m->cols != map.width || m->rows != map.height) {
      return absl::InvalidArgumentError(absl::StrCat(image, suffix, ": not ", map.width, "x",
                                                     map.height, "x1 as the .json says"));
    }
    *target = *m;
  }
  const fs::path png = DepthMapPath(output_dir, image, ".color.png");
  if (fs::exists(png)) {
    map.color = cv::imread(png.string(), cv::IMREAD_COLOR);
    if (map.color.size() != cv::Size(map.width, map.height)) {
      return absl::InvalidArgumentError(absl::StrCat(png.string(), ": wrong size"));
    }
  }
  return map;
}

}  // namespace citymesh::dense
