// The only translation unit with Ceres cost functors (autodiff templates are slow to compile).
#include "worker/sfm/adjust/bundle_adjustment.h"

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <memory>
#include <unordered_map>

#include "absl/strings/str_cat.h"

namespace citymesh::sfm {
namespace {

constexpr double kDegToRad = M_PI / 180.0;

// ---------------------------------------------------------------- cost functors
// Quaternions are Ceres' [w, x, y, z], unit norm (kept by QuaternionManifold).

// (projection of a camera-axes point − measured pixel) / σ: the residual of both tie-point
// costs below.
template <typename T>
void WhitenedReprojection(const T* k, const T* cam, const Eigen::Vector2d& uv, double inv_sigma,
                          T* r) {
  T uv_proj[2];
  ProjectCamPoint(k, cam, uv_proj);
  r[0] = (uv_proj[0] - T(uv.x())) * T(inv_sigma);
  r[1] = (uv_proj[1] - T(uv.y())) * T(inv_sigma);
}

struct ReprojectionCost {
  // Blocks: cam_from_world q (4), centre (3), intrinsics (9), point (3).
  ReprojectionCost(const Eigen::Vector2d& uv, double inv_sigma) : uv(uv), inv_sigma(inv_sigma) {}
  template <typename T>
  bool operator()(const T* q_cw, const T* center, const T* k, const T* x, T* r) const {
    const T d[3] = {x[0] - center[0], x[1] - center[1], x[2] - center[2]};
    T cam[3];
    ceres::UnitQuaternionRotatePoint(q_cw, d, cam);
    WhitenedReprojection(k, cam, uv, inv_sigma, r);
    return true;
  }
  static ceres::CostFunction* Create(const Eigen::Vector2d& uv, double inv_sigma) {
    return new ceres::AutoDiffCostFunction<ReprojectionCost, 2, 4, 3, 9, 3>(
        new ReprojectionCost(uv, inv_sigma));
  }
  Eigen::Vector2d uv;
  double inv_sigma;
};

struct RigReprojectionCost {
  // Blocks: rig_from_world q (4), rig origin in world (3), cam_from_rig q (4), camera centre in
  // rig axes (3), intrinsics (9), point (3).
  RigReprojectionCost(const Eigen::Vector2d& uv, double inv_sigma) : uv(uv), inv_sigma(inv_sigma) {}
  template <typename T>
  bool operator()(const T* q_rw, const T* c_r, const T* q_cr, const T* c_in_rig, const T* k,
                  const T* x, T* r) const {
    const T d[3] = {x[0] - c_r[0], x[1] - c_r[1], x[2] - c_r[2]};
    T rig[3];
    ceres::UnitQuaternionRotatePoint(q_rw, d, rig);
    const T e[3] = {rig[0] - c_in_rig[0], rig[1] - c_in_rig[1], rig[2] - c_in_rig[2]};
    T cam[3];
    ceres::UnitQuaternionRotatePoint(q_cr, e, cam);
    WhitenedReprojection(k, cam, uv, inv_sigma, r);
    return true;
  }
  static ceres::CostFunction* Create(const Eigen::Vector2d& uv, double inv_sigma) {
    return new ceres::AutoDiffCostFunction<RigReprojectionCost, 2, 4, 3, 4, 3, 9, 3>(
        new RigReprojectionCost(uv, inv_sigma));
  }
  Eigen::Vector2d uv;
  double inv_sigma;
};

// (x − prior) / σ per axis: GNSS centres of independent images and control GCPs.
struct PositionPriorCost {
  PositionPriorCost(const Eigen::Vector3d& prior, const Eigen::Vector3d& inv_sigma)
      : prior(prior), inv_sigma(inv_sigma) {}
  template <typename T>
  bool operator()(const T* x, T* r) const {
    for (int i = 0; i < 3; ++i) r[i] = (x[i] - T(prior[i])) * T(inv_sigma[i]);
    return true;
  }
  static ceres::CostFunction* Create(const Eigen::Vector3d& prior,
                                     const Eigen::Vector3d& inv_sigma) {
    return new ceres::AutoDiffCostFunction<PositionPriorCost, 3, 3>(
        new PositionPriorCost(prior, inv_sigma));
  }
  Eigen::Vector3d prior, inv_sigma;
};

// GNSS centre of a camera on a rig: C = C_rig + R_rig_from_worldᵀ · c_in_rig.
struct RigCenterPriorCost {
  RigCenterPriorCost(const Eigen::Vector3d& prior, const Eigen::Vector3d& inv_sigma)
      : prior(prior), inv_sigma(inv_sigma) {}
  template <typename T>
  bool operator()(const T* q_rw, const T* c_r, const T* c_in_rig, T* r) const {
    const T q_wr[4] = {q_rw[0], -q_rw[1], -q_rw[2], -q_rw[3]};
    T offset[3];
    ceres::UnitQuaternionRotatePoint(q_wr, c_in_rig, offset);
    for (int i = 0; i < 3; ++i) r[i] = (c_r[i] + offset[i] - T(prior[i])) * T(inv_sigma[i]);
    return true;
  }
  static ceres::CostFunction* Create(const Eigen::Vector3d& prior,
                                     const Eigen::Vector3d& inv_sigma) {
    return new ceres::AutoDiffCostFunction<RigCenterPriorCost, 3, 4, 3, 3>(
        new RigCenterPriorCost(prior, inv_sigma));
  }
  Eigen::Vector3d prior, inv_sigma;
};

// Angle-axis of q · q_prior⁻¹ over σ: the attitude prior on cam_from_world.
template <typename T>
void RotationResidual(const T* q_cw, const Eigen::Quaterniond& prior_cw, double inv_sigma_rad,
                      T* r) {
  const T prior_inv[4] = {T(prior_cw.w()), T(-prior_cw.x()), T(-prior_cw.y()), T(-prior_cw.z())};
  T delta[4];
  ceres::QuaternionProduct(q_cw, prior_inv, delta);
  if (delta[0] < T(0)) {  // the shorter way round: q and −q are the same rotation
    for (T& c : delta) c = -c;
  }
  T angle_axis[3];
  ceres::QuaternionToAngleAxis(delta, angle_axis);
  for (int i = 0; i < 3; ++i) r[i] = angle_axis[i] * T(inv_sigma_rad);
}

struct RotationPriorCost {
  RotationPriorCost(const Eigen::Quaterniond& prior_cw, double inv_sigma_rad)
      : prior_cw(prior_cw), inv_sigma_rad(inv_sigma_rad) {}
  template <typename T>
  bool operator()(const T* q_cw, T* r) const {
    RotationResidual(q_cw, prior_cw, inv_sigma_rad, r);
    return true;
  }
  static ceres::CostFunction* Create(const Eigen::Quaterniond& prior_cw, double inv_sigma_rad) {
    return new ceres::AutoDiffCostFunction<RotationPriorCost, 3, 4>(
        new RotationPriorCost(prior_cw, inv_sigma_rad));
  }
  Eigen::Quaterniond prior_cw;
  double inv_sigma_rad;
};

struct RigRotationPriorCost {
  RigRotationPriorCost(const Eigen::Quaterniond& prior_cw, double inv_sigma_rad)
      : prior_cw(prior_cw), inv_sigma_rad(inv_sigma_rad) {}
  template <typename T>
  bool operator()(const T* q_rw, const T* q_cr, T* r) const {
    T q_cw[4];
    ceres::QuaternionProduct(q_cr, q_rw, q_cw);
    RotationResidual(q_cw, prior_cw, inv_sigma_rad, r);
    return true;
  }
  static ceres::CostFunction* Create(const Eigen::Quaterniond& prior_cw, double inv_sigma_rad) {
    return new ceres::AutoDiffCostFunction<RigRotationPriorCost, 3, 4, 4>(
        new RigRotationPriorCost(prior_cw, inv_sigma_rad));
  }
  Eigen::Quaterniond prior_cw;
  double inv_sigma_rad;
};

// Calibration prior; a weight of 0 leaves the parameter free of prior.
struct IntrinsicsPriorCost {
  using Params = std::array<double, Intrinsics::kNumParams>;
  IntrinsicsPriorCost(const Params& prior, const Params& inv_sigma)
      : prior(prior), inv_sigma(inv_sigma) {}
  template <typename T>
  bool operator()(const T* k, T* r) const {
    for (int i = 0; i < Intrinsics::kNumParams; ++i) r[i] = (k[i] - T(prior[i])) * T(inv_sigma[i]);
    return true;
  }
  static ceres::CostFunction* Create(const Params& prior, const Params& inv_sigma) {
    return new ceres::AutoDiffCostFunction<IntrinsicsPriorCost, Intrinsics::kNumParams,
                                           Intrinsics::kNumParams>(
        new IntrinsicsPriorCost(prior, inv_sigma));
  }
  Params prior, inv_sigma;
};

// ---------------------------------------------------------------- parameters

using Quat = std::array<double, 4>;  // [w, x, y, z]
using Vec3 = std::array<double, 3>;

Quat ToCeres(const Eigen::Quaterniond& q) { return {q.w(), q.x(), q.y(), q.z()}; }
Eigen::Quaterniond FromCeres(const Quat& q) {
  return Eigen::Quaterniond(q[0], q[1], q[2], q[3]).normalized();
}
Vec3 ToArray(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }
Eigen::Vector3d FromArray(const Vec3& v) { return {v[0], v[1], v[2]}; }

bool Finite(double x) { return std::isfinite(x); }

// Rig structure: which images share a station, and each camera's extrinsic.
struct RigLayout {
  struct Station {
    std::vector<int> images;
    Quat q_rw;
    Vec3 c_r;
  };
  struct Camera {  // one sensor on a rig
    int sensor = -1;
    bool reference = false;  // the rig's frame: identity extrinsic, held fixed
    Quat q_cr = {1, 0, 0, 0};
    Vec3 c_in_rig = {0, 0, 0};
  };
  std::vector<Station> stations;
  std::vector<Camera> cameras;
  std::unordered_map<int, int> station_of_image, camera_of_sensor;
};

double Median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

// The extrinsics come from the priors' relative poses, not from the current poses: an image with
// no tie-point observation is not in the problem, so its pose is whatever an earlier step left
// (often its GNSS prior, metres from its station mates). A station starts from its best-observed
// camera.
RigLayout BuildRigLayout(const Reconstruction& rec) {
  RigLayout layout;
  std::vector<int> observations(rec.images.size(), 0);
  for (const Point3D& p : rec.points) {
    for (const Observation& o : p.track) ++observations[o.image];
  }
  // Stations by (rig, time); reference sensor = smallest sensor index of the rig.
  std::map<std::string, std::vector<int>> station_images;
  std::map<std::string, int> reference_sensor;
  for (size_t i = 0; i < rec.images.size(); ++i) {
    const ReconImage& image = rec.images[i];
    if (!image.registered || image.rig.empty() || image.time.empty()) continue;
    station_images[image.rig + '\n' + image.time].push_back(static_cast<int>(i));
    auto [it, inserted] = reference_sensor.try_emplace(image.rig, image.sensor);
    if (!inserted) it->second = std::min(it->second, image.sensor);
  }
  // Extrinsics: median of the priors' relative poses to the reference camera.
  std::map<int, std::vector<std::pair<Eigen::Quaterniond, Eigen::Vector3d>>> relative;
  for (const auto& [key, images] : station_images) {
    const std::string rig = key.substr(0, key.find('\n'));
    const int ref_sensor = reference_sensor[rig];
    int ref = -1;
    for (int i : images) {
      if (rec.images[i].sensor == ref_sensor) ref = i;
    }
    if (ref < 0) continue;
    const ReconImage& r = rec.images[ref];
    for (int i : images) {
      const ReconImage& image = rec.images[i];
      if (image.sensor == ref_sensor) continue;
      relative[image.sensor].push_back(
          {Eigen::Quaterniond(image.prior_world_from_cam.transpose() * r.prior_world_from_cam),
           r.prior_world_from_cam.transpose() * (image.prior_center - r.prior_center)});
    }
  }
  for (const auto& [rig, sensor] : reference_sensor) {
    layout.camera_of_sensor[sensor] = static_cast<int>(layout.cameras.size());
    layout.cameras.push_back({sensor, true, {1, 0, 0, 0}, {0, 0, 0}});
  }
  for (auto& [sensor, rel] : relative) {
    RigLayout::Camera camera;
    camera.sensor = sensor;
    const Eigen::Quaterniond first = rel.front().first;
    Eigen::Vector4d q_median;
    Eigen::Vector3d c_median;
    for (int axis = 0; axis < 4; ++axis) {
      std::vector<double> values;
      for (const auto& [q, c] : rel) {
        const double sign = q.dot(first) < 0 ? -1.0 : 1.0;  // same hemisphere before the median
        values.push_back(sign * q.coeffs()[axis]);
      }
      q_median[axis] = Median(values);
    }
    for (int axis = 0; axis < 3; ++axis) {
      std::vector<double> values;
      for (const auto& [q, c] : rel) values.push_back(c[axis]);
      c_median[axis] = Median(values);
    }
    Eigen::Quaterniond q;
    q.coeffs() = q_median.normalized();  // Eigen coeffs order x y z w
    camera.q_cr = ToCeres(q);
    camera.c_in_rig = ToArray(c_median);
    layout.camera_of_sensor[sensor] = static_cast<int>(layout.cameras.size());
    layout.cameras.push_back(camera);
  }
  // Stations whose images all have an extrinsic; others stay independent images.
  for (const auto& [key, images] : station_images) {
    RigLayout::Station station;
    for (int i : images) {
      if (layout.camera_of_sensor.count(rec.images[i].sensor)) station.images.push_back(i);
    }
    if (station.images.empty()) continue;
    // Rig pose from the best-observed camera: world_from_rig = world_from_cam · cam_from_rig.
    const int best = *std::max_element(station.images.begin(), station.images.end(),
                                       [&](int a, int b) { return observations[a] < observations[b]; });
    const ReconImage& image = rec.images[best];
    const RigLayout::Camera& camera = layout.cameras[layout.camera_of_sensor[image.sensor]];
    const Eigen::Matrix3d cam_from_rig = FromCeres(camera.q_cr).toRotationMatrix();
    const Eigen::Matrix3d world_from_rig = image.pose.world_from_cam * cam_from_rig;
    const Eigen::Vector3d c_r = image.pose.center - world_from_rig * FromArray(camera.c_in_rig);
    station.q_rw = ToCeres(Eigen::Quaterniond(world_from_rig.transpose()));
    station.c_r = ToArray(c_r);
    const int s = static_cast<int>(layout.stations.size());
    for (int i : station.images) layout.station_of_image[i] = s;
    layout.stations.push_back(std::move(station));
  }
  return layout;
}

ceres::LossFunction* MakeLoss(const BundleOptions& options) {
  const double scale = options.loss_scale_px / options.observation_sigma_px;
  switch (options.loss) {
    case RobustLoss::kNone:
      return nullptr;
    case RobustLoss::kHuber:
      return new ceres::HuberLoss(scale);
    case RobustLoss::kCauchy:
      return new ceres::CauchyLoss(scale);
  }
  return nullptr;
}

class ProgressCallback : public ceres::IterationCallback {
 public:
  ProgressCallback(Progress& progress, int pass, int passes, int max_iterations)
      : progress_(progress), pass_(pass), passes_(passes), max_iterations_(max_iterations) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary& s) override {
    const double within = std::min(1.0, static_cast<double>(s.iteration) / max_iterations_);
    progress_.Report((pass_ + within) / passes_,
                     absl::StrCat("bundle adjustment pass ", pass_ + 1, " iteration ", s.iteration,
                                  " cost ", s.cost));
    return ceres::SOLVER_CONTINUE;
  }

 private:
  Progress& progress_;
  int pass_, passes_, max_iterations_;
};

struct PassResult {
  ceres::Solver::Summary ceres;
  std::string gauge;
  int adjusted_images = 0, stations = 0, rig_cameras = 0, points = 0;
  size_t observations = 0, gcp_observations = 0;
  int control_points = 0, center_priors = 0, rotation_priors = 0;
};

// Builds the problem from the reconstruction, solves it and writes the result back.
absl::StatusOr<PassResult> SolvePass(const BundleOptions& options, Reconstruction& rec,
                                     Progress& progress, int pass, int passes) {
  PassResult result;
  const RigLayout rig = options.rig_constraint ? BuildRigLayout(rec) : RigLayout();

  // Parameter storage, sized before any pointer is handed to Ceres.
  const size_t n_images = rec.images.size();
  std::vector<Quat> image_q(n_images);
  std::vector<Vec3> image_c(n_images);
  for (size_t i = 0; i < n_images; ++i) {
    image_q[i] = ToCeres(Eigen::Quaterniond(rec.images[i].pose.world_from_cam.transpose()));
    image_c[i] = ToArray(rec.images[i].pose.center);
  }
  std::vector<RigLayout::Station> stations = rig.stations;
  std::vector<RigLayout::Camera> cameras = rig.cameras;
  std::vector<std::array<double, Intrinsics::kNumParams>> intrinsics(rec.sensors.size());
  for (size_t s = 0; s < rec.sensors.size(); ++s) {
    std::copy(rec.sensors[s].intrinsics.params,
              rec.sensors[s].intrinsics.params + Intrinsics::kNumParams, intrinsics[s].begin());
  }
  std::vector<Vec3> points(rec.points.size());
  for (size_t p = 0; p < rec.points.size(); ++p) points[p] = ToArray(rec.points[p].xyz);
  std::vector<Vec3> gcps(rec.gcps.size());
  for (size_t g = 0; g < rec.gcps.size(); ++g) {
    gcps[g] = ToArray(rec.gcps[g].estimated.value_or(rec.gcps[g].xyz));
  }

  ceres::Problem problem;
  auto ordering = std::make_shared<ceres::ParameterBlockOrdering>();
  std::vector<bool> sensor_used(rec.sensors.size(), false);
  std::vector<bool> station_used(stations.size(), false), camera_used(cameras.size(), false);
  std::vector<bool> image_used(n_images, false);
  ceres::LossFunction* loss = MakeLoss(options);
  const double inv_sigma_px = 1.0 / options.observation_sigma_px;

  // Adds the reprojection residual of world point `x` in image i; returns false if unusable.
  auto add_reprojection = [&](int i, const Eigen::Vector2d& uv, double inv_sigma,
                              ceres::LossFunction* l, double* x) {
    const ReconImage& image = rec.images[i];
    double* k = intrinsics[image.sensor].data();
    sensor_used[image.sensor] = true;
    image_used[i] = true;
    auto station = rig.station_of_image.find(i);
    if (station != rig.station_of_image.end()) {
      const int cam = rig.camera_of_sensor.at(image.sensor);
      station_used[station->second] = camera_used[cam] = true;
      problem.AddResidualBlock(RigReprojectionCost::Create(uv, inv_sigma), l,
                               stations[station->second].q_rw.data(),
                               stations[station->second].c_r.data(), cameras[cam].q_cr.data(),
                               cameras[cam].c_in_rig.data(), k, x);
    } else {
      problem.AddResidualBlock(ReprojectionCost::Create(uv, inv_sigma), l, image_q[i].data(),
                               image_c[i].data(), k, x);
    }
  };

  for (size_t p = 0; p < rec.points.size(); ++p) {
    int n = 0;
    for (const Observation& o : rec.points[p].track) n += rec.images[o.image].registered ? 1 : 0;
    if (n < 2) continue;  // a point seen once constrains nothing
    for (const Observation& o : rec.points[p].track) {
      if (!rec.images[o.image].registered) continue;
      add_reprojection(o.image, o.uv_px, inv_sigma_px, loss, points[p].data());
      ++result.observations;
    }
    ordering->AddElementToGroup(points[p].data(), 0);
    ++result.points;
  }
  if (options.use_control_points) {
    for (size_t g = 0; g < rec.gcps.size(); ++g) {
      const ReconGcp& gcp = rec.gcps[g];
      if (gcp.role != api::GcpRole::kControl) continue;
      int n = 0;
      for (const GcpImageObservation& o : gcp.observations) {
        if (!rec.images[o.image].registered) continue;
        add_reprojection(o.image, o.uv_px, 1.0 / options.gcp_sigma_px, nullptr, gcps[g].data());
        ++n;
      }
      if (n == 0) continue;
      result.gcp_observations += n;
      const Eigen::Vector3d inv_sigma = gcp.sigma_m.cwiseMax(1e-4).cwiseInverse();
      problem.AddResidualBlock(PositionPriorCost::Create(gcp.xyz, inv_sigma), nullptr,
                               gcps[g].data());
      ordering->AddElementToGroup(gcps[g].data(), 0);
      ++result.control_points;
    }
  }

  // GNSS/IMU priors of every image taking part.
  if (options.use_pose_priors) {
    for (size_t i = 0; i < n_images; ++i) {
      if (!image_used[i]) continue;
      const ReconImage& image = rec.images[i];
      auto station = rig.station_of_image.find(static_cast<int>(i));
      const bool on_rig = station != rig.station_of_image.end();
      const Eigen::Vector3d& s = image.prior_center_sigma_m;
      if (Finite(s.x()) && Finite(s.y()) && Finite(s.z()) && s.minCoeff() > 0) {
        const Eigen::Vector3d inv_sigma = s.cwiseMax(options.min_center_sigma_m).cwiseInverse();
        if (on_rig) {
          const int cam = rig.camera_of_sensor.at(image.sensor);
          problem.AddResidualBlock(RigCenterPriorCost::Create(image.prior_center, inv_sigma),
                                   nullptr, stations[station->second].q_rw.data(),
                                   stations[station->second].c_r.data(),
                                   cameras[cam].c_in_rig.data());
        } else {
          problem.AddResidualBlock(PositionPriorCost::Create(image.prior_center, inv_sigma),
                                   nullptr, image_c[i].data());
        }
        ++result.center_priors;
      }
      const double rs = image.prior_rotation_sigma_deg;
      if (Finite(rs) && rs > 0) {
        const double inv_sigma_rad =
            1.0 / (std::max(rs, options.min_rotation_sigma_deg) * kDegToRad);
        const Eigen::Quaterniond prior_cw(image.prior_world_from_cam.transpose());
        if (on_rig) {
          const int cam = rig.camera_of_sensor.at(image.sensor);
          problem.AddResidualBlock(RigRotationPriorCost::Create(prior_cw, inv_sigma_rad), nullptr,
                                   stations[station->second].q_rw.data(), cameras[cam].q_cr.data());
        } else {
          problem.AddResidualBlock(RotationPriorCost::Create(prior_cw, inv_sigma_rad), nullptr,
                                   image_q[i].data());
        }
        ++result.rotation_priors;
      }
    }
  }

  // Pose blocks: manifolds and elimination order.
  std::vector<double*> pose_quats, pose_centers;  // for the gauge
  std::vector<Eigen::Vector3d> pose_center_values;
  for (size_t i = 0; i < n_images; ++i) {
    if (!image_used[i] || rig.station_of_image.count(static_cast<int>(i))) continue;
    problem.SetManifold(image_q[i].data(), new ceres::QuaternionManifold);
    ordering->AddElementToGroup(image_q[i].data(), 1);
    ordering->AddElementToGroup(image_c[i].data(), 1);
    pose_quats.push_back(image_q[i].data());
    pose_centers.push_back(image_c[i].data());
    pose_center_values.push_back(FromArray(image_c[i]));
    ++result.adjusted_images;
  }
  for (size_t s = 0; s < stations.size(); ++s) {
    if (!station_used[s]) continue;
    problem.SetManifold(stations[s].q_rw.data(), new ceres::QuaternionManifold);
    ordering->AddElementToGroup(stations[s].q_rw.data(), 1);
    ordering->AddElementToGroup(stations[s].c_r.data(), 1);
    pose_quats.push_back(stations[s].q_rw.data());
    pose_centers.push_back(stations[s].c_r.data());
    pose_center_values.push_back(FromArray(stations[s].c_r));
    ++result.stations;
    result.adjusted_images += static_cast<int>(stations[s].images.size());
  }
  for (size_t c = 0; c < cameras.size(); ++c) {
    if (!camera_used[c]) continue;
    ordering->AddElementToGroup(cameras[c].q_cr.data(), 1);
    ordering->AddElementToGroup(cameras[c].c_in_rig.data(), 1);
    ++result.rig_cameras;
    if (cameras[c].reference) {
      problem.SetParameterBlockConstant(cameras[c].q_cr.data());
      problem.SetParameterBlockConstant(cameras[c].c_in_rig.data());
    } else {
      problem.SetManifold(cameras[c].q_cr.data(), new ceres::QuaternionManifold);
      // Held to the calibration the layout started from (rig.cameras keeps it; `cameras` is
      // what the solver moves).
      problem.AddResidualBlock(
          RotationPriorCost::Create(FromCeres(rig.cameras[c].q_cr),
                                    1.0 / (options.rig_extrinsic_sigma_deg * kDegToRad)),
          nullptr, cameras[c].q_cr.data());
      problem.AddResidualBlock(
          PositionPriorCost::Create(FromArray(rig.cameras[c].c_in_rig),
                                    Eigen::Vector3d::Constant(1.0 / options.rig_extrinsic_sigma_m)),
          nullptr, cameras[c].c_in_rig.data());
    }
  }
  if (result.observations == 0) delete loss;  // no residual took ownership
  if (pose_quats.empty()) {
    return absl::FailedPreconditionError("bundle adjustment: no registered image has observations");
  }

  // Interior orientation.
  for (size_t s = 0; s < rec.sensors.size(); ++s) {
    if (!sensor_used[s]) continue;
    double* k = intrinsics[s].data();
    ordering->AddElementToGroup(k, 1);
    std::vector<int> fixed;
    const auto group = [&](bool refine, std::initializer_list<int> indices) {
      if (!options.refine_intrinsics || !refine) fixed.insert(fixed.end(), indices);
    };
    group(options.refine_focal, {0, 1});
    group(options.refine_principal_point, {2, 3});
    group(options.refine_radial, {4, 5, 6});
    group(options.refine_tangential, {7, 8});
    if (fixed.size() == static_cast<size_t>(Intrinsics::kNumParams)) {
      problem.SetParameterBlockConstant(k);
      continue;
    }
    if (!fixed.empty()) {
      problem.SetManifold(k, new ceres::SubsetManifold(Intrinsics::kNumParams, fixed));
    }
    IntrinsicsPriorCost::Params prior, inv_sigma;
    const double sigmas[Intrinsics::kNumParams] = {options.focal_sigma_px,
                                                   options.focal_sigma_px,
                                                   options.principal_point_sigma_px,
                                                   options.principal_point_sigma_px,
                                                   options.radial_sigma,
                                                   options.radial_sigma,
                                                   options.radial_sigma,
                                                   options.tangential_sigma,
                                                   options.tangential_sigma};
    bool any = false;
    for (int i = 0; i < Intrinsics::kNumParams; ++i) {
      prior[i] = rec.sensors[s].calibration.params[i];
      const bool is_fixed = std::find(fixed.begin(), fixed.end(), i) != fixed.end();
      inv_sigma[i] = (!is_fixed && sigmas[i] > 0) ? 1.0 / sigmas[i] : 0.0;
      any = any || inv_sigma[i] > 0;
    }
    if (any) problem.AddResidualBlock(IntrinsicsPriorCost::Create(prior, inv_sigma), nullptr, k);
  }

  // Gauge.
  if (result.center_priors >= 3 || result.control_points >= 3) {
    result.gauge = result.control_points >= 3
                       ? absl::StrCat(result.control_points, " control points",
                                      result.center_priors ? " and GNSS centre priors" : "")
                       : absl::StrCat(result.center_priors, " GNSS centre priors");
  } else {
    problem.SetParameterBlockConstant(pose_quats.front());
    problem.SetParameterBlockConstant(pose_centers.front());
    size_t far = 0;
    double far_distance = -1;
    for (size_t j = 1; j < pose_center_values.size(); ++j) {
      const double d = (pose_center_values[j] - pose_center_values.front()).norm();
      if (d > far_distance) far_distance = d, far = j;
    }
    result.gauge = "first pose fixed";
    if (far > 0) {
      int axis;
      (pose_center_values[far] - pose_center_values.front()).cwiseAbs().maxCoeff(&axis);
      std::vector<int> others;
      for (int a = 0; a < 3; ++a) {
        if (a != axis) others.push_back(a);
      }
      // Fix only the dominant coordinate: it holds the distance, the other two stay free.
      problem.SetManifold(pose_centers[far], new ceres::SubsetManifold(3, {axis}));
      result.gauge = absl::StrCat("first pose fixed, scale from the distance to a pose ",
                                  far_distance, " m away (one coordinate fixed)");
    }
  }

  // Solver.
  const int pose_blocks = static_cast<int>(pose_quats.size());
  ceres::Solver::Options solver;
  // Steps whose linear solve fails (a nearly singular system early on, poses metres off) are
  // retried with more damping; allow more of them in a row than Ceres' default 5.
  solver.max_num_consecutive_invalid_steps = 50;
  BundleLinearSolver choice = options.linear_solver;
  if (choice == BundleLinearSolver::kAuto) {
    choice = pose_blocks <= options.dense_schur_max_poses    ? BundleLinearSolver::kDenseSchur
             : pose_blocks <= options.sparse_schur_max_poses ? BundleLinearSolver::kSparseSchur
                                                             : BundleLinearSolver::kIterativeSchur;
  }
  switch (choice) {
    case BundleLinearSolver::kAuto:
    case BundleLinearSolver::kDenseSchur:
      solver.linear_solver_type = ceres::DENSE_SCHUR;
      break;
    case BundleLinearSolver::kSparseSchur:
      solver.linear_solver_type = ceres::SPARSE_SCHUR;
      solver.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
      break;
    case BundleLinearSolver::kIterativeSchur:
      solver.linear_solver_type = ceres::ITERATIVE_SCHUR;
      solver.preconditioner_type = ceres::SCHUR_JACOBI;
      break;
  }
  solver.linear_solver_ordering = ordering;
  solver.max_num_iterations = options.max_iterations;
  solver.num_threads = options.num_threads;
  solver.function_tolerance = options.function_tolerance;
  solver.gradient_tolerance = options.gradient_tolerance;
  solver.parameter_tolerance = options.parameter_tolerance;
  solver.logging_type = ceres::SILENT;
  ProgressCallback callback(progress, pass, passes, options.max_iterations);
  solver.callbacks.push_back(&callback);
  std::string error;
  if (!solver.IsValid(&error)) return absl::InternalError(absl::StrCat("ceres options: ", error));
  ceres::Solve(solver, &problem, &result.ceres);
  if (!result.ceres.IsSolutionUsable()) {
    return absl::InternalError(absl::StrCat("bundle adjustment failed: ", result.ceres.message));
  }

  // Write back; every camera of an adjusted station follows it, with or without observations
  // of its own (its extrinsic is known from the other stations or the priors).
  for (size_t i = 0; i < n_images; ++i) {
    ReconImage& image = rec.images[i];
    auto station = rig.station_of_image.find(static_cast<int>(i));
    const bool follows_station =
        station != rig.station_of_image.end() && station_used[station->second];
    if (!image_used[i] && !follows_station) continue;
    if (station != rig.station_of_image.end()) {
      const RigLayout::Station& st = stations[station->second];
      const RigLayout::Camera& cam = cameras[rig.camera_of_sensor.at(image.sensor)];
      const Eigen::Matrix3d rig_from_world = FromCeres(st.q_rw).toRotationMatrix();
      const Eigen::Matrix3d cam_from_rig = FromCeres(cam.q_cr).toRotationMatrix();
      image.pose.world_from_cam = (cam_from_rig * rig_from_world).transpose();
      image.pose.center = FromArray(st.c_r) + rig_from_world.transpose() * FromArray(cam.c_in_rig);
    } else {
      image.pose.world_from_cam = FromCeres(image_q[i]).toRotationMatrix().transpose();
      image.pose.center = FromArray(image_c[i]);
    }
  }
  for (size_t s = 0; s < rec.sensors.size(); ++s) {
    std::copy(intrinsics[s].begin(), intrinsics[s].end(), rec.sensors[s].intrinsics.params);
  }
  for (size_t p = 0; p < rec.points.size(); ++p) rec.points[p].xyz = FromArray(points[p]);
  if (options.use_control_points) {
    for (size_t g = 0; g < rec.gcps.size(); ++g) {
      if (rec.gcps[g].role == api::GcpRole::kControl && problem.HasParameterBlock(gcps[g].data())) {
        rec.gcps[g].estimated = FromArray(gcps[g]);
      }
    }
  }
  return result;
}

}  // namespace

const char* BundleLinearSolverName(BundleLinearSolver solver) {
  switch (solver) {
    case BundleLinearSolver::kAuto:
      return "auto";
    case BundleLinearSolver::kDenseSchur:
      return "DENSE_SCHUR";
    case BundleLinearSolver::kSparseSchur:
      return "SPARSE_SCHUR";
    case BundleLinearSolver::kIterativeSchur:
      return "ITERATIVE_SCHUR";
  }
  return "unknown";
}

absl::Status BundleOptions::Check() const {
  auto positive = [](double v, const char* name) {
    return v > 0 && std::isfinite(v)
               ? absl::OkStatus()
               : absl::InvalidArgumentError(absl::StrCat(name, ": must be positive and finite"));
  };
  for (auto [v, name] : {std::pair{observation_sigma_px, "observation_sigma_px"},
                         {loss_scale_px, "loss_scale_px"},
                         {gcp_sigma_px, "gcp_sigma_px"},
                         {min_center_sigma_m, "min_center_sigma_m"},
                         {min_rotation_sigma_deg, "min_rotation_sigma_deg"},
                         {rig_extrinsic_sigma_m, "rig_extrinsic_sigma_m"},
                         {rig_extrinsic_sigma_deg, "rig_extrinsic_sigma_deg"}}) {
    if (absl::Status s = positive(v, name); !s.ok()) return s;
  }
  for (auto [v, name] : {std::pair{focal_sigma_px, "focal_sigma_px"},
                         {principal_point_sigma_px, "principal_point_sigma_px"},
                         {radial_sigma, "radial_sigma"},
                         {tangential_sigma, "tangential_sigma"}}) {
    if (!(std::isfinite(v) && v >= 0)) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, ": must be finite and not negative (0 = no prior on the group)"));
    }
  }
  if (!(filter_max_error_px >= 0)) {
    return absl::InvalidArgumentError("filter_max_error_px: must not be negative (0 disables)");
  }
  if (passes < 1) return absl::InvalidArgumentError("passes: must be at least 1");
  if (max_iterations < 1) return absl::InvalidArgumentError("max_iterations: must be at least 1");
  if (num_threads < 1) return absl::InvalidArgumentError("num_threads: must be at least 1");
  if (dense_schur_max_poses < 0 || sparse_schur_max_poses < dense_schur_max_poses) {
    return absl::InvalidArgumentError(
        "sparse_schur_max_poses: must be at least dense_schur_max_poses (both ≥ 0)");
  }
  if (!(function_tolerance > 0 && gradient_tolerance > 0 && parameter_tolerance > 0)) {
    return absl::InvalidArgumentError("function/gradient/parameter_tolerance: must be positive");
  }
  if (absl::Status s = check_triangulation.Check(); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("check_triangulation.", s.message()));
  }
  return absl::OkStatus();
}

namespace {

nlohmann::json ToJson(const std::vector<GcpResidual>& residuals) {
  nlohmann::json out = nlohmann::json::array();
  for (const GcpResidual& r : residuals) {
    nlohmann::json j = {{"id", r.id}, {"observations", r.observations}, {"estimated", r.estimated}};
    if (r.estimated) {
      j["delta_m"] = {r.delta_m.x(), r.delta_m.y(), r.delta_m.z()};
      j["sigma_m"] = {r.sigma_m.x(), r.sigma_m.y(), r.sigma_m.z()};
    }
    out.push_back(std::move(j));
  }
  return out;
}

nlohmann::json ToJson(const GcpRmse& r) {
  return {{"points", r.points},
          {"rmse_3d_m", r.rmse_3d_m},
          {"rmse_horizontal_m", r.rmse_horizontal_m},
          {"rmse_vertical_m", r.rmse_vertical_m},
          {"expected_rmse_3d_m", r.expected_rmse_3d_m}};
}

}  // namespace

nlohmann::json BundleSummary::ToJson() const {
  return {{"images", images},
          {"adjusted_images", adjusted_images},
          {"registered_by_platform", registered_by_platform},
          {"rig_stations", rig_stations},
          {"rig_cameras", rig_cameras},
          {"points", points},
          {"observations", observations},
          {"gcp_observations", gcp_observations},
          {"control_points", control_points},
          {"check_points", check_points},
          {"center_priors", center_priors},
          {"rotation_priors", rotation_priors},
          {"gauge", gauge},
          {"ceres",
           {{"linear_solver", linear_solver},
            {"termination", termination},
            {"initial_cost", initial_cost},
            {"final_cost", final_cost},
            {"iterations", iterations},
            {"passes", passes},
            {"seconds", solver_seconds},
            {"brief_report", brief_report}}},
          {"seconds", seconds},
          {"reprojection_before", before.ToJson()},
          {"reprojection_after", after.ToJson()},
          {"filtered", filtered.ToJson()},
          {"control", citymesh::sfm::ToJson(control)},
          {"control_residuals", citymesh::sfm::ToJson(control_residuals)},
          {"check", citymesh::sfm::ToJson(check)},
          {"check_residuals", citymesh::sfm::ToJson(check_residuals)},
          {"warnings", warnings}};
}

absl::StatusOr<BundleSummary> RunBundleAdjustment(const BundleOptions& options, Reconstruction& rec,
                                                  Progress& progress) {
  if (absl::Status status = options.Check(); !status.ok()) return status;
  const auto start = std::chrono::steady_clock::now();
  BundleSummary summary;
  summary.images = static_cast<int>(rec.images.size());
  if (rec.NumRegistered() == 0) {
    return absl::FailedPreconditionError("bundle adjustment: no registered image");
  }
  summary.before = ComputeReprojectionStats(rec);
  for (const ReconGcp& gcp : rec.gcps) {
    int n = 0;
    for (const GcpImageObservation& o : gcp.observations) n += rec.images[o.image].registered;
    if (n < 2) {
      summary.warnings.push_back(absl::StrCat("GCP ", gcp.id, " (",
                                              std::string(api::GcpRoleName(gcp.role)),
                                              ") is observed in ", n, " registered image(s)"));
    }
  }

  const int passes = options.filter_max_error_px > 0 ? options.passes : 1;
  for (int pass = 0; pass < passes; ++pass) {
    absl::StatusOr<PassResult> result = SolvePass(options, rec, progress, pass, passes);
    if (!result.ok()) return result.status();
    const ceres::Solver::Summary& c = result->ceres;
    if (pass == 0) summary.initial_cost = c.initial_cost;
    summary.final_cost = c.final_cost;
    summary.iterations += static_cast<int>(c.iterations.size()) - 1;
    summary.solver_seconds += c.total_time_in_seconds;
    summary.linear_solver = ceres::LinearSolverTypeToString(c.linear_solver_type_used);
    summary.termination = ceres::TerminationTypeToString(c.termination_type);
    summary.brief_report = c.BriefReport();
    summary.gauge = result->gauge;
    summary.adjusted_images = result->adjusted_images;
    summary.rig_stations = result->stations;
    summary.rig_cameras = result->rig_cameras;
    summary.points = result->points;
    summary.observations = result->observations;
    summary.gcp_observations = result->gcp_observations;
    summary.control_points = result->control_points;
    summary.center_priors = result->center_priors;
    summary.rotation_priors = result->rotation_priors;
    ++summary.passes;
    if (pass + 1 < passes) {
      const FilterSummary f = FilterObservations(
          {.max_reprojection_error_px = options.filter_max_error_px, .min_angle_deg = 0.0}, rec);
      summary.filtered.observations_removed += f.observations_removed;
      summary.filtered.points_removed += f.points_removed;
      if (f.observations_removed == 0) break;  // nothing changed: another pass would too
    }
  }
  UpdatePointErrors(rec);
  summary.after = ComputeReprojectionStats(rec);
  summary.registered_by_platform = RegisteredByPlatform(rec);

  for (const ReconGcp& gcp : rec.gcps) {
    if (gcp.role != api::GcpRole::kControl) continue;
    GcpResidual r;
    r.id = gcp.id;
    for (const GcpImageObservation& o : gcp.observations)
      r.observations += rec.images[o.image].registered;
    if (options.use_control_points && gcp.estimated) {
      r.estimated = true;
      r.delta_m = *gcp.estimated - gcp.xyz;
    }
    summary.control_residuals.push_back(std::move(r));
  }
  summary.control = ComputeGcpRmse(summary.control_residuals);
  // Check points only now, from the adjusted orientation: they never entered the problem.
  summary.check_residuals =
      TriangulateGcps(options.check_triangulation, rec, api::GcpRole::kCheck, options.gcp_sigma_px);
  summary.check_points = static_cast<int>(summary.check_residuals.size());
  summary.check = ComputeGcpRmse(summary.check_residuals);
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  progress.Report(1.0, absl::StrCat("bundle adjustment done: ", summary.after.rmse_px, " px RMSE"));
  return summary;
}

}  // namespace citymesh::sfm
