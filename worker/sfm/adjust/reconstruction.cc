#include "worker/sfm/adjust/reconstruction.h"

#include <algorithm>
#include <cmath>
#include <unordered_map>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace citymesh::sfm {

int Reconstruction::NumRegistered() const {
  return static_cast<int>(std::count_if(images.begin(), images.end(),
                                        [](const ReconImage& image) { return image.registered; }));
}

size_t Reconstruction::NumObservations() const {
  size_t n = 0;
  for (const Point3D& point : points) n += point.track.size();
  return n;
}

Eigen::Vector3d ChooseLocalOrigin(const api::Block& block) {
  if (block.images.empty()) return Eigen::Vector3d::Zero();
  Eigen::Vector3d origin;
  for (int axis = 0; axis < 3; ++axis) {
    std::vector<double> values;
    values.reserve(block.images.size());
    for (const api::Image& image : block.images) values.push_back(image.center[axis]);
    std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
    origin[axis] = std::round(values[values.size() / 2]);
  }
  return origin;
}

absl::StatusOr<Reconstruction> ReconstructionFromBlock(const api::Block& block,
                                                       const Eigen::Vector3d& origin) {
  Reconstruction rec;
  rec.crs = block.crs;
  rec.origin = origin;
  std::unordered_map<std::string, int> sensor_index, image_index;
  for (const api::Sensor& sensor : block.sensors) {
    sensor_index[sensor.id] = static_cast<int>(rec.sensors.size());
    ReconSensor s;
    s.sensor = sensor;
    s.intrinsics = Intrinsics::FromSensor(sensor);
    s.calibration = s.intrinsics;
    rec.sensors.push_back(std::move(s));
  }
  for (size_t i = 0; i < block.images.size(); ++i) {
    const api::Image& in = block.images[i];
    auto it = sensor_index.find(in.sensor);
    if (it == sensor_index.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat("/images/", i, "/sensor: unknown sensor '", in.sensor, "'"));
    }
    image_index[in.file] = static_cast<int>(i);
    ReconImage image;
    image.block_image = static_cast<int>(i);
    image.file = in.file;
    image.sensor = it->second;
    image.platform = rec.sensors[it->second].sensor.platform;
    image.rig = rec.sensors[it->second].sensor.rig;
    image.time = in.time.value_or("");
    image.prior_center = in.center - origin;
    image.prior_center_sigma_m = in.center_sigma_m;
    image.prior_world_from_cam = in.world_from_cam;
    image.prior_rotation_sigma_deg = in.rotation_sigma_deg;
    image.pose.center = image.prior_center;
    image.pose.world_from_cam = in.world_from_cam;
    rec.images.push_back(std::move(image));
  }
  for (size_t g = 0; g < block.gcps.size(); ++g) {
    const api::Gcp& in = block.gcps[g];
    ReconGcp gcp;
    gcp.id = in.id;
    gcp.role = in.role;
    gcp.xyz = in.xyz - origin;
    gcp.sigma_m = in.sigma_m;
    for (size_t o = 0; o < in.observations.size(); ++o) {
      auto it = image_index.find(in.observations[o].image);
      if (it == image_index.end()) {
        return absl::InvalidArgumentError(absl::StrCat("/gcps/", g, "/observations/", o,
                                                       "/image: unknown image '",
                                                       in.observations[o].image, "'"));
      }
      gcp.observations.push_back(
          {it->second, Eigen::Vector2d(in.observations[o].u, in.observations[o].v)});
    }
    rec.gcps.push_back(std::move(gcp));
  }
  return rec;
}

api::Block AdjustedBlock(const Reconstruction& rec, const api::Block& block) {
  api::Block out = block;
  for (size_t s = 0; s < rec.sensors.size() && s < out.sensors.size(); ++s) {
    out.sensors[s] = rec.sensors[s].intrinsics.ToSensor(out.sensors[s]);
  }
  for (const ReconImage& image : rec.images) {
    if (!image.registered || image.block_image < 0 ||
        image.block_image >= static_cast<int>(out.images.size())) {
      continue;
    }
    api::Image& o = out.images[image.block_image];
    o.center = image.pose.center + rec.origin;
    o.world_from_cam = image.pose.world_from_cam;
  }
  return out;
}

std::optional<Eigen::Vector2d> ReprojectionResidual(const Reconstruction& rec, int image,
                                                    const Eigen::Vector2d& uv_px,
                                                    const Eigen::Vector3d& xyz) {
  const auto projected = ProjectWorldPoint(rec.IntrinsicsOf(image), rec.images[image].pose, xyz);
  if (!projected) return std::nullopt;
  return *projected - uv_px;
}

nlohmann::json ReprojectionStats::ToJson() const {
  nlohmann::json j = {{"observations", observations}, {"rmse_px", rmse_px}, {"max_px", max_px}};
  j["by_platform"] = nlohmann::json::object();
  for (const auto& [platform, count] : observations_by_platform) {
    j["by_platform"][platform] = {{"observations", count},
                                  {"rmse_px", rmse_px_by_platform.at(platform)}};
  }
  return j;
}

ReprojectionStats ComputeReprojectionStats(const Reconstruction& rec) {
  constexpr double kBehindCameraPx = 1e6;
  ReprojectionStats stats;
  double sum_sq = 0;
  std::map<std::string, double> sum_sq_by_platform;
  for (const Point3D& point : rec.points) {
    for (const Observation& obs : point.track) {
      if (obs.image < 0 || obs.image >= static_cast<int>(rec.images.size()) ||
          !rec.images[obs.image].registered) {
        continue;
      }
      const auto residual = ReprojectionResidual(rec, obs.image, obs.uv_px, point.xyz);
      const double e2 = residual ? residual->squaredNorm() : kBehindCameraPx * kBehindCameraPx;
      const std::string platform(api::PlatformName(rec.images[obs.image].platform));
      ++stats.observations;
      sum_sq += e2;
      stats.max_px = std::max(stats.max_px, std::sqrt(e2));
      ++stats.observations_by_platform[platform];
      sum_sq_by_platform[platform] += e2;
    }
  }
  if (stats.observations > 0) stats.rmse_px = std::sqrt(sum_sq / stats.observations);
  for (const auto& [platform, count] : stats.observations_by_platform) {
    stats.rmse_px_by_platform[platform] = std::sqrt(sum_sq_by_platform[platform] / count);
  }
  return stats;
}

void UpdatePointErrors(Reconstruction& rec) {
  for (Point3D& point : rec.points) {
    double sum = 0;
    int n = 0;
    for (const Observation& obs : point.track) {
      if (!rec.images[obs.image].registered) continue;
      const auto residual = ReprojectionResidual(rec, obs.image, obs.uv_px, point.xyz);
      sum += residual ? residual->norm() : 1e6;
      ++n;
    }
    point.error_px = n > 0 ? sum / n : 0;
  }
}

std::map<std::string, int> RegisteredByPlatform(const Reconstruction& rec) {
  std::map<std::string, int> out;
  for (const ReconImage& image : rec.images) {
    int& n = out[std::string(api::PlatformName(image.platform))];
    if (image.registered) ++n;
  }
  return out;
}

}  // namespace citymesh::sfm
