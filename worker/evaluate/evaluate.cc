#include "worker/evaluate/evaluate.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>

#include "absl/strings/str_cat.h"
#include "api/schemas.h"
#include "worker/core/task_dir.h"
#include "worker/dense/cloud/cloud.h"
#include "worker/evaluate/cmd_cloud.h"
#include "worker/evaluate/pose_error.h"
#include "worker/evaluate/reference_cloud.h"
#include "worker/evaluate/regions.h"
#include "worker/evaluate/report_html.h"
#include "worker/evaluate/stage_resources.h"
#include "worker/evaluate/surface_distance.h"

namespace citymesh::evaluate {
namespace {

absl::Status Prefixed(const absl::Status& status, const std::string& prefix) {
  return absl::Status(status.code(), prefix + std::string(status.message()));
}

absl::StatusOr<nlohmann::json> ReadJson(const std::filesystem::path& path) {
  if (!std::filesystem::exists(path)) {
    return absl::FailedPreconditionError(path.string() + ": missing from the result");
  }
  absl::StatusOr<nlohmann::json> json = core::ReadJsonFile(path);
  if (!json.ok()) return Prefixed(json.status(), path.string() + ": ");
  return json;
}

absl::StatusOr<Eigen::Vector3d> Vector3(const nlohmann::json& j, const std::string& where) {
  if (!j.is_array() || j.size() != 3 || !j[0].is_number() || !j[1].is_number() ||
      !j[2].is_number()) {
    return absl::InvalidArgumentError(where + ": expected an array of 3 numbers");
  }
  return Eigen::Vector3d(j[0].get<double>(), j[1].get<double>(), j[2].get<double>());
}

nlohmann::json StatsJson(const DistanceStats& stats, bool with_histogram) {
  nlohmann::json json = stats.ToJson();
  if (!with_histogram) {
    json.erase("histogram");
    json.erase("histogram_max_m");
    json.erase("above_histogram");
  }
  return json;
}

// The sfm stage's figures (worker/sfm/reconstruct SfmSummary::ToJson) in the report's shape.
nlohmann::json SfmSection(const nlohmann::json& sfm) {
  nlohmann::json out = nlohmann::json::object();
  nlohmann::json images = nlohmann::json::object();
  const nlohmann::json totals = sfm.value("images_by_platform", nlohmann::json::object());
  const nlohmann::json registered = sfm.value("registered_by_platform", nlohmann::json::object());
  for (const auto& [platform, total] : totals.items()) {
    images[platform] = {{"total", total}, {"registered", registered.value(platform, 0)}};
  }
  out["images"] = images;
  out["reprojection_rmse_px"] = sfm.value("reprojection_rmse_px", 0.0);
  out["reprojection_rmse_px_by_platform"] =
      sfm.value("reprojection_rmse_px_by_platform", nlohmann::json::object());
  out["tie_points"] = sfm.value("points", 0);
  out["observations"] = sfm.value("observations", 0);
  out["cross_platform_links"] = sfm.value("cross_links", 0);
  out["terrestrial_images_linked"] = sfm.value("terrestrial_images_linked", 0);
  // Check points: triangulated by the sfm stage from their image observations with the adjusted
  // orientation, never used in the adjustment, so they measure the georeference.
  nlohmann::json points = nlohmann::json::array();
  for (const nlohmann::json& p : sfm.value("check_points", nlohmann::json::array())) {
    if (!p.value("estimated", false) || !p.contains("d_xyz_m")) continue;
    const nlohmann::json& d = p["d_xyz_m"];
    const double dx = d.at(0).get<double>(), dy = d.at(1).get<double>(), dz = d.at(2).get<double>();
    points.push_back({{"id", p.value("id", "")},
                      {"observations", p.value("observations", 0)},
                      {"dx_m", dx},
                      {"dy_m", dy},
                      {"dz_m", dz},
                      {"horizontal_m", std::hypot(dx, dy)},
                      {"vertical_m", std::abs(dz)},
                      {"d3_m", std::sqrt(dx * dx + dy * dy + dz * dz)}});
  }
  const auto rmse = [](const nlohmann::json& r, nlohmann::json points) {
    return nlohmann::json{{"count", r.value("points", 0)},
                          {"rmse_m", r.value("rmse_3d_m", 0.0)},
                          {"rmse_horizontal_m", r.value("rmse_horizontal_m", 0.0)},
                          {"rmse_vertical_m", r.value("rmse_vertical_m", 0.0)},
                          {"points", std::move(points)}};
  };
  out["check_points"] = rmse(sfm.value("check", nlohmann::json::object()), points);
  out["control_points"] =
      rmse(sfm.value("control", nlohmann::json::object()), nlohmann::json::array());
  return out;
}

// Adjusted poses in block coordinates: the sfm stage's last step file.
absl::StatusOr<std::vector<CameraPose>> AdjustedPoses(const std::filesystem::path& result_dir) {
  const std::filesystem::path file = result_dir / "sfm" / "steps" / "final.json";
  absl::StatusOr<nlohmann::json> json = ReadJson(file);
  if (!json.ok()) return json.status();
  absl::StatusOr<std::vector<CameraPose>> poses = PosesOfSfmStep(*json);
  if (!poses.ok()) return Prefixed(poses.status(), file.string() + ": ");
  return poses;
}

}  // namespace

absl::Status EvaluateOptions::Check() const {
  if (!(histogram_max_m > 0)) return absl::InvalidArgumentError("histogram_max_m: must be > 0");
  if (histogram_bins < 1 || histogram_bins > 1000) {
    return absl::InvalidArgumentError("histogram_bins: must be within 1..1000");
  }
  if (!(colour_ramp_max_m > 0)) {
    return absl::InvalidArgumentError("colour_ramp_max_m: must be > 0");
  }
  if (glb_max_points < 0) return absl::InvalidArgumentError("glb_max_points: must be >= 0");
  if (plot_width_px < 320 || plot_width_px > 4096) {
    return absl::InvalidArgumentError("plot_width_px: must be within 320..4096");
  }
  return absl::OkStatus();
}

nlohmann::json EvaluateSummary::ToJson() const {
  return {{"reference_points", reference_points},
          {"regions", regions},
          {"overall_mean_m", overall_mean_m},
          {"seconds", seconds}};
}

absl::StatusOr<EvaluateSummary> RunEvaluate(const EvaluateOptions& options,
                                            const EvaluateInputs& inputs, Progress& progress) {
  const auto start = std::chrono::steady_clock::now();
  if (absl::Status s = options.Check(); !s.ok()) return s;
  if (inputs.block == nullptr) return absl::InvalidArgumentError("RunEvaluate: no block");
  const api::Block& block = *inputs.block;
  // Without a reference cloud the report still holds the SfM figures, the GCP residuals, the
  // truth scores and the stage times; only the cloud-to-mesh part (and cmd.*) is left out.
  const bool has_reference = block.reference.has_value();
  const std::filesystem::path& result = inputs.result_dir;

  // Frame: block CRS = local + origin.
  const std::filesystem::path origin_file = result / "sfm" / "origin.json";
  absl::StatusOr<nlohmann::json> origin_json = ReadJson(origin_file);
  if (!origin_json.ok()) return origin_json.status();
  absl::StatusOr<Eigen::Vector3d> origin =
      Vector3(origin_json->value("origin", nlohmann::json()), origin_file.string() + ": /origin");
  if (!origin.ok()) return origin.status();
  absl::StatusOr<nlohmann::json> sfm_json = ReadJson(result / "sfm.json");
  if (!sfm_json.ok()) return sfm_json.status();

  nlohmann::json report = {{"format", "citymesh-report/1"},
                           {"block", block.name},
                           {"crs", block.crs},
                           {"origin", {(*origin)[0], (*origin)[1], (*origin)[2]}}};
  if (!inputs.job.empty()) report["job"] = inputs.job;
  // The platforms whose images took part (job option "platforms"): what a comparison of jobs
  // (api/comparison.h) labels its columns with.
  report["platforms"] = nlohmann::json::array();
  for (api::Platform p : api::BlockPlatforms(block)) {
    report["platforms"].push_back(std::string(api::PlatformName(p)));
  }
  report["sfm"] = SfmSection(*sfm_json);
  progress.Report(0.02, "reading the mesh and the reference cloud");

  // Mesh in block coordinates (doubles), so the reference points need no shift.
  absl::StatusOr<dense::TriangleMesh> mesh = dense::ReadMeshPly(result / "mesh.ply");
  if (!mesh.ok()) return mesh.status();
  for (Eigen::Vector3d& v : mesh->vertices) v += *origin;
  absl::StatusOr<std::vector<Eigen::Vector3d>> reference = std::vector<Eigen::Vector3d>();
  absl::StatusOr<std::vector<double>> distances = std::vector<double>();
  if (has_reference) {
    const std::filesystem::path reference_file = inputs.dataset_dir / block.reference->file;
    reference = ReadReferenceCloud(reference_file);
    if (!reference.ok()) return reference.status();
    if (reference->empty()) {
      return absl::FailedPreconditionError(reference_file.string() + ": no points");
    }
    progress.Report(0.1, "cloud-to-mesh distances");
    absl::StatusOr<std::unique_ptr<SurfaceDistanceIndex>> index =
        SurfaceDistanceIndex::Build(*mesh);
    if (!index.ok()) return Prefixed(index.status(), (result / "mesh.ply").string() + ": ");
    distances = (*index)->Distances(*reference);
    if (!distances.ok()) return Prefixed(distances.status(), reference_file.string() + ": ");
  }
  progress.Report(0.5, "statistics per region");

  const DistanceStats overall =
      ComputeDistanceStats(*distances, options.histogram_max_m, options.histogram_bins);
  const std::vector<NamedBox> boxes = RegionsOf(block);
  const std::vector<RegionDistances> regions =
      has_reference ? DistancesByRegion(*reference, *distances, boxes, options.histogram_max_m,
                                        options.histogram_bins)
                    : std::vector<RegionDistances>();
  nlohmann::json regions_json = nlohmann::json::array();
  for (const RegionDistances& r : regions) {
    regions_json.push_back(
        {{"name", r.region.name},
         {"min", {r.region.box.min[0], r.region.box.min[1], r.region.box.min[2]}},
         {"max", {r.region.box.max[0], r.region.box.max[1], r.region.box.max[2]}},
         {"cmd", StatsJson(r.stats, true)}});
  }
  report["mesh"] = {{"vertices", mesh->vertices.size()},
                    {"faces", mesh->faces.size()},
                    {"regions", regions_json}};
  if (has_reference) {
    report["mesh"]["reference"] = {{"file", block.reference->file}, {"points", reference->size()}};
    report["mesh"]["overall"] = StatsJson(overall, true);
  } else {
    report["mesh"]["note"] = "the block has no reference cloud: no cloud-to-mesh distances";
  }

  // The coloured cloud in the local frame.
  std::vector<Eigen::Vector3f> local(reference->size());
  for (size_t i = 0; i < local.size(); ++i) local[i] = ((*reference)[i] - *origin).cast<float>();
  const std::string origin_text = absl::StrCat((*origin)[0], " ", (*origin)[1], " ", (*origin)[2]);
  nlohmann::json artifacts = nlohmann::json::object();
  if (has_reference && options.write_cmd_ply) {
    if (absl::Status s = WriteCmdPly(
            inputs.output_dir / "cmd.ply", local, *distances, options.colour_ramp_max_m,
            {"citymesh cmd: reference points, unsigned distance to the mesh in metres",
             "local frame: block CRS " + block.crs + " = local + origin " + origin_text,
             "colour ramp 0 (blue) .. " + std::to_string(options.colour_ramp_max_m) + " m (red)"});
        !s.ok()) {
      return s;
    }
    artifacts["cmd_ply"] = "cmd.ply";
  }
  if (has_reference && options.write_cmd_glb) {
    const size_t step =
        options.glb_max_points > 0 && local.size() > static_cast<size_t>(options.glb_max_points)
            ? (local.size() + options.glb_max_points - 1) / options.glb_max_points
            : 1;
    std::vector<Eigen::Vector3f> kept;
    std::vector<std::array<uint8_t, 3>> colours;
    for (size_t i = 0; i < local.size(); i += step) {
      kept.push_back(local[i]);
      colours.push_back(DistanceColour((*distances)[i], options.colour_ramp_max_m));
    }
    absl::StatusOr<std::vector<uint8_t>> glb =
        EncodePointsGlb(kept, colours,
                        {{"crs", block.crs},
                         {"origin", report["origin"]},
                         {"colour_ramp_max_m", options.colour_ramp_max_m}});
    if (!glb.ok()) return glb.status();
    if (absl::Status s = core::WriteFileAtomically(
            inputs.output_dir / "cmd.glb",
            std::string_view(reinterpret_cast<const char*>(glb->data()), glb->size()));
        !s.ok()) {
      return s;
    }
    artifacts["cmd_glb"] = "cmd.glb";
    report["mesh"]["reference"]["glb_points"] = kept.size();
  }
  progress.Report(0.6, "against the truth");

  // Simulator truth: poses, the fused cloud and the mesh against the true surface.
  std::vector<CameraPose> adjusted;
  if (absl::StatusOr<std::vector<CameraPose>> poses = AdjustedPoses(result); poses.ok()) {
    adjusted = std::move(*poses);
  }
  const std::filesystem::path& truth = inputs.truth_dir;
  if (!truth.empty()) {
    absl::StatusOr<nlohmann::json> cameras_json = ReadJson(truth / "cameras.json");
    if (!cameras_json.ok()) return cameras_json.status();
    absl::StatusOr<api::Block> cameras = api::ParseTruthCameras(*cameras_json);
    if (!cameras.ok()) return Prefixed(cameras.status(), (truth / "cameras.json").string() + ": ");
    if (adjusted.empty()) {
      return absl::FailedPreconditionError(
          (result / "sfm" / "steps" / "final.json").string() +
          ": missing or without registered images, so poses cannot be scored against the truth");
    }
    // A block without control points has an arbitrary datum: compare shapes, not placement.
    bool has_control = false;
    for (const api::Gcp& g : block.gcps) has_control |= g.role == api::GcpRole::kControl;
    absl::StatusOr<PoseErrorSummary> poses =
        ComparePoses(adjusted, PosesOfBlock(*cameras), {.align_similarity = !has_control});
    if (!poses.ok()) return poses.status();
    nlohmann::json truth_json = nlohmann::json::object();
    for (const auto& [platform, e] : poses->platforms) {
      if (platform == "all") continue;
      truth_json[platform] = {
          {"images", e.estimated_images},          {"true_images", e.true_images},
          {"center_rmse_m", e.center_rmse_m},      {"center_median_m", e.center_median_m},
          {"center_max_m", e.center_max_m},        {"rotation_rmse_deg", e.rotation_rmse_deg},
          {"rotation_max_deg", e.rotation_max_deg}};
    }
    report["sfm"]["truth"] = truth_json;
    report["sfm"]["truth_aligned_by_similarity"] = !has_control;

    absl::StatusOr<dense::TriangleMesh> true_mesh = dense::ReadMeshPly(truth / "mesh.ply");
    if (!true_mesh.ok()) return true_mesh.status();
    absl::StatusOr<std::unique_ptr<SurfaceDistanceIndex>> true_index =
        SurfaceDistanceIndex::Build(*true_mesh);
    if (!true_index.ok())
      return Prefixed(true_index.status(), (truth / "mesh.ply").string() + ": ");
    absl::StatusOr<std::vector<double>> vertex_d = (*true_index)->Distances(mesh->vertices);
    if (!vertex_d.ok()) return vertex_d.status();
    const DistanceStats vertex_stats = ComputeDistanceStats(*vertex_d);
    const AxisBox extent = UnionBox(boxes);
    const double area = boxes.empty() ? MeshArea(*mesh) : MeshAreaInBox(*mesh, extent);
    const double true_area =
        boxes.empty() ? MeshArea(*true_mesh) : MeshAreaInBox(*true_mesh, extent);
    report["mesh"]["truth"] = {{"vertex_mean_m", vertex_stats.mean},
                               {"vertex_median_m", vertex_stats.median},
                               {"vertex_p90_m", vertex_stats.p90},
                               {"area_m2", area},
                               {"true_area_m2", true_area},
                               {"area_ratio", true_area > 0 ? area / true_area : 0.0}};
    if (std::filesystem::exists(result / "dense.ply")) {
      absl::StatusOr<dense::DenseCloud> cloud = dense::ReadCloudPly(result / "dense.ply");
      if (!cloud.ok()) return cloud.status();
      std::vector<Eigen::Vector3d> points;
      points.reserve(cloud->points.size());
      for (const dense::CloudPoint& p : cloud->points) {
        points.push_back(p.position.cast<double>() + *origin);
      }
      absl::StatusOr<std::vector<double>> cloud_d = (*true_index)->Distances(points);
      if (!cloud_d.ok()) return cloud_d.status();
      nlohmann::json per_platform = nlohmann::json::object();
      for (const auto& [platform, stats] : DistancesByPlatform(*cloud, *cloud_d)) {
        per_platform[platform] = StatsJson(stats, false);
      }
      report["cloud"] = {{"points", points.size()}, {"truth", per_platform}};
    }
  }
  progress.Report(0.8, "stage times, plots and report");

  // Time and peak memory per stage, from the summaries in the result.
  std::vector<StageResources> stages = CollectStageResources(result);
  nlohmann::json stages_json = nlohmann::json::array();
  for (const StageResources& s : stages) {
    if (s.name != "evaluate") stages_json.push_back(s.ToJson());
  }
  if (inputs.measure_self) {
    nlohmann::json self = ProcessResources(start);
    self["name"] = "evaluate";
    self["tasks"] = 1;
    stages_json.push_back(self);
  }
  report["stages"] = stages_json;

  if (options.write_html) {
    // The heat maps draw at most ~2 M points (every k-th): a city's LiDAR would take minutes to
    // splat, and a 960-pixel plot shows no more.
    const size_t plot_step = std::max<size_t>(1, (reference->size() + 1999999) / 2000000);
    std::vector<Eigen::Vector3d> plot_points;
    std::vector<double> plot_distances;
    for (size_t i = 0; i < reference->size(); i += plot_step) {
      plot_points.push_back((*reference)[i]);
      plot_distances.push_back((*distances)[i]);
    }
    ReportFigures figures;
    if (has_reference) {
      figures.histogram_png =
          HistogramPng(overall, options.colour_ramp_max_m, options.plot_width_px);
      figures.region_bars_png =
          RegionBarsPng(regions, options.colour_ramp_max_m, options.plot_width_px);
      figures.top_view_png =
          TopViewPng(plot_points, plot_distances, options.colour_ramp_max_m, options.plot_width_px);
    }
    std::vector<ViewCamera> cameras;
    for (const CameraPose& pose : adjusted) {
      for (const api::Image& image : block.images) {
        if (image.file != pose.file) continue;
        if (const api::Sensor* sensor = api::FindSensor(block, image.sensor)) {
          cameras.push_back({pose.file, *sensor, pose.world_from_cam, pose.center});
        }
      }
    }
    if (std::optional<ViewCamera> street =
            has_reference ? ChooseStreetCamera(cameras, plot_points) : std::nullopt) {
      figures.street_view_png = CameraViewPng(
          plot_points, plot_distances, options.colour_ramp_max_m, *street, options.plot_width_px);
      figures.street_view_caption = "Reference points seen through the adjusted camera of " +
                                    street->image + " (" +
                                    std::string(api::PlatformName(street->sensor.platform)) + ").";
      report["mesh"]["street_view_image"] = street->image;
    }
    artifacts["report_html"] = "report.html";
    report["artifacts"] = artifacts;
    if (absl::Status s = core::WriteFileAtomically(inputs.output_dir / "report.html",
                                                   RenderReportHtml(report, figures));
        !s.ok()) {
      return s;
    }
  } else {
    report["artifacts"] = artifacts;
  }
  // The schema is the contract portals rely on: a report that breaks it is our bug, caught here
  // rather than by the reader.
  if (absl::Status s = api::ValidateAgainstSchema("report", report); !s.ok()) {
    return absl::InternalError("report.json does not satisfy report.schema.json: " +
                               std::string(s.message()));
  }
  if (absl::Status s = core::WriteFileAtomically(inputs.output_dir / "report.json", report.dump(2));
      !s.ok()) {
    return s;
  }
  progress.Report(1.0, "report written");

  EvaluateSummary summary;
  summary.report = std::move(report);
  summary.reference_points = static_cast<int64_t>(reference->size());
  summary.regions = static_cast<int>(regions.size());
  summary.overall_mean_m = overall.mean;
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

}  // namespace citymesh::evaluate
