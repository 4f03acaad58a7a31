#include "worker/evaluate/pose_error.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <unordered_map>

#include "absl/status/status.h"

namespace citymesh::evaluate {
namespace {

double AngleDeg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  const double c = std::clamp(((a.transpose() * b).trace() - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * 180.0 / M_PI;
}

struct Accumulator {
  PlatformPoseError error;
  std::vector<double> center_errors;
  double center_sq = 0, rotation_sq = 0;
  void Add(double center_m, double rotation_deg) {
    ++error.estimated_images;
    center_errors.push_back(center_m);
    center_sq += center_m * center_m;
    rotation_sq += rotation_deg * rotation_deg;
    error.center_max_m = std::max(error.center_max_m, center_m);
    error.rotation_max_deg = std::max(error.rotation_max_deg, rotation_deg);
  }
  PlatformPoseError Finish() {
    if (error.estimated_images > 0) {
      const double n = error.estimated_images;
      error.center_rmse_m = std::sqrt(center_sq / n);
      error.rotation_rmse_deg = std::sqrt(rotation_sq / n);
      std::nth_element(center_errors.begin(), center_errors.begin() + center_errors.size() / 2,
                       center_errors.end());
      error.center_median_m = center_errors[center_errors.size() / 2];
    }
    return error;
  }
};

Eigen::Vector3d ReadVector(const nlohmann::json& j) {
  return {j.at(0).get<double>(), j.at(1).get<double>(), j.at(2).get<double>()};
}

}  // namespace

std::vector<CameraPose> PosesOfBlock(const api::Block& block) {
  std::vector<CameraPose> poses;
  for (const api::Image& image : block.images) {
    const api::Sensor* sensor = api::FindSensor(block, image.sensor);
    poses.push_back({image.file, sensor ? std::string(api::PlatformName(sensor->platform)) : "",
                     image.center, image.world_from_cam});
  }
  return poses;
}

absl::StatusOr<std::vector<CameraPose>> PosesOfSfmStep(const nlohmann::json& step) {
  if (step.value("format", "") != "citymesh-sfm-step/1") {
    return absl::InvalidArgumentError("/format: expected \"citymesh-sfm-step/1\"");
  }
  std::vector<CameraPose> poses;
  const nlohmann::json images = step.value("images", nlohmann::json::array());
  for (size_t i = 0; i < images.size(); ++i) {
    const nlohmann::json& image = images[i];
    try {
      if (!image.value("registered", true)) continue;
      CameraPose pose{image.at("file").get<std::string>(), image.value("platform", ""),
                      ReadVector(image.at("center")), Eigen::Matrix3d::Identity()};
      for (int r = 0; r < 3; ++r) {
        pose.world_from_cam.row(r) = ReadVector(image.at("world_from_cam").at(r)).transpose();
      }
      poses.push_back(std::move(pose));
    } catch (const nlohmann::json::exception& e) {
      return absl::InvalidArgumentError("/images/" + std::to_string(i) + ": " + e.what());
    }
  }
  return poses;
}

nlohmann::json PoseErrorSummary::ToJson() const {
  nlohmann::json json = {{"similarity_scale", similarity_scale}};
  for (const auto& [name, e] : platforms) {
    json["platforms"][name] = {
        {"true_images", e.true_images},          {"estimated_images", e.estimated_images},
        {"center_rmse_m", e.center_rmse_m},      {"center_median_m", e.center_median_m},
        {"center_max_m", e.center_max_m},        {"rotation_rmse_deg", e.rotation_rmse_deg},
        {"rotation_max_deg", e.rotation_max_deg}};
  }
  return json;
}

absl::StatusOr<PoseErrorSummary> ComparePoses(const std::vector<CameraPose>& estimate,
                                              const std::vector<CameraPose>& truth,
                                              const PoseErrorOptions& options) {
  std::unordered_map<std::string, const CameraPose*> by_file;
  for (const CameraPose& e : estimate) by_file[e.file] = &e;
  std::vector<std::pair<const CameraPose*, const CameraPose*>> matched;  // (estimate, truth)
  for (const CameraPose& t : truth) {
    if (auto it = by_file.find(t.file); it != by_file.end()) matched.push_back({it->second, &t});
  }
  if (matched.empty()) {
    return absl::InvalidArgumentError("no estimated image has a true pose (file names differ?)");
  }
  // x_true ≈ scale · rotation · x_estimate + translation.
  Eigen::Matrix4d transform = Eigen::Matrix4d::Identity();
  if (options.align_similarity) {
    if (matched.size() < 3) {
      return absl::InvalidArgumentError("similarity alignment needs at least 3 matched images");
    }
    Eigen::Matrix3Xd from(3, matched.size()), to(3, matched.size());
    for (size_t i = 0; i < matched.size(); ++i) {
      from.col(i) = matched[i].first->center;
      to.col(i) = matched[i].second->center;
    }
    transform = Eigen::umeyama(from, to, /*with_scaling=*/true);
  }
  const Eigen::Matrix3d scaled_rotation = transform.topLeftCorner<3, 3>();
  const double scale = std::cbrt(scaled_rotation.determinant());
  const Eigen::Matrix3d rotation = scaled_rotation / scale;

  PoseErrorSummary summary;
  summary.similarity_scale = scale;
  std::map<std::string, Accumulator> accumulators;
  for (const CameraPose& t : truth) {
    ++accumulators[t.platform].error.true_images;
    ++accumulators["all"].error.true_images;
  }
  for (const auto& [e, t] : matched) {
    const Eigen::Vector3d center = scaled_rotation * e->center + transform.topRightCorner<3, 1>();
    const double center_m = (center - t->center).norm();
    const double rotation_deg = AngleDeg(rotation * e->world_from_cam, t->world_from_cam);
    accumulators[t->platform].Add(center_m, rotation_deg);
    accumulators["all"].Add(center_m, rotation_deg);
  }
  for (auto& [name, accumulator] : accumulators) summary.platforms[name] = accumulator.Finish();
  return summary;
}

}  // namespace citymesh::evaluate
