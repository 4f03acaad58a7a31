// Stage adapters of the dense stages (dense, fuse, mesh): job options → Options, task directory
// → Inputs, summary → DIR/outputs/<stage>.json and the task summary.
#include <iostream>

#include "absl/strings/str_cat.h"
#include "worker/dense/fuse/fuse.h"
#include "worker/dense/stereo/dense.h"
#include "worker/dense/stereo/depth_map.h"
#include "worker/dense/cloud/point_index.h"
#include "worker/export/export.h"
#include "worker/mesh/mesh.h"
#include "worker/stages/job_options.h"
#include "worker/stages/preprocess_stages.h"
#include "worker/stages/registry.h"
#include "worker/stages/stage_io.h"

namespace citymesh::stages {
namespace {

// The images whose depth maps the dense tasks wrote: every artifacts/depth/<image>.json.
std::vector<std::string> DepthMapImages(const std::filesystem::path& artifacts_dir) {
  std::vector<std::string> images;
  const std::filesystem::path root = artifacts_dir / "depth";
  std::error_code ec;
  if (!std::filesystem::is_directory(root, ec)) return images;
  for (auto it = std::filesystem::recursive_directory_iterator(root, ec);
       !ec && it != std::filesystem::recursive_directory_iterator(); it.increment(ec)) {
    const std::string path = it->path().lexically_relative(root).generic_string();
    if (it->is_regular_file() && path.size() > 5 && path.ends_with(".json")) {
      images.push_back(path.substr(0, path.size() - 5));
    }
  }
  std::sort(images.begin(), images.end());
  return images;
}

dense::FuseView ToFuseView(const dense::DepthMap& map) {
  dense::FuseView view;
  view.image = map.image;
  view.platform = map.platform;
  view.width = map.width;
  view.height = map.height;
  view.fx = map.fx;
  view.fy = map.fy;
  view.cx = map.cx;
  view.cy = map.cy;
  view.world_from_cam = map.world_from_cam;
  view.center = map.center;
  const size_t n = static_cast<size_t>(map.width) * map.height;
  view.depth_m.assign(map.depth.ptr<float>(), map.depth.ptr<float>() + n);
  if (!map.sigma.empty()) view.sigma_m.assign(map.sigma.ptr<float>(), map.sigma.ptr<float>() + n);
  if (!map.color.empty()) {
    view.rgb.resize(n);
    for (int row = 0; row < map.height; ++row) {
      const cv::Vec3b* bgr = map.color.ptr<cv::Vec3b>(row);
      for (int col = 0; col < map.width; ++col) {
        view.rgb[row * map.width + col] = {bgr[col][2], bgr[col][1], bgr[col][0]};
      }
    }
  }
  return view;
}

// Per vertex of the mesh, the colour of the nearest fused point: a coloured model until the
// texture stage lands (and for portals that show vertex colours).
absl::StatusOr<std::vector<std::array<uint8_t, 3>>> VertexColours(
    const std::filesystem::path& mesh_file, const std::filesystem::path& cloud_file) {
  absl::StatusOr<dense::TriangleMesh> mesh = dense::ReadMeshPly(mesh_file);
  if (!mesh.ok()) return mesh.status();
  absl::StatusOr<dense::DenseCloud> cloud = dense::ReadCloudPly(cloud_file);
  if (!cloud.ok()) return cloud.status();
  std::vector<std::array<uint8_t, 3>> colours(mesh->vertices.size(), {160, 160, 160});
  if (cloud->points.empty()) return colours;
  std::vector<Eigen::Vector3f> positions;
  positions.reserve(cloud->points.size());
  for (const dense::CloudPoint& p : cloud->points) positions.push_back(p.position);
  const dense::PointIndex index(positions);
  std::vector<uint32_t> nearest;
  std::vector<float> squared;
  for (size_t i = 0; i < mesh->vertices.size(); ++i) {
    index.Knn(mesh->vertices[i].cast<float>(), 1, &nearest, &squared);
    if (!nearest.empty()) colours[i] = cloud->points[nearest[0]].rgb;
  }
  return colours;
}

}  // namespace

absl::StatusOr<nlohmann::json> RunDenseStage(const core::StageContext& context) {
  dense::DenseOptions options;
  int tasks = 0, views_per_task = 0;  // read by the scheduler (fan-out); accepted here
  absl::Status read =
      JobOptionsReader(context.task.options, "dense")
          .Read("tasks", &tasks)
          .Read("views_per_task", &views_per_task)
          .Read("max_image_size_px", &options.max_image_size_px)
          .Read("max_neighbors", &options.max_neighbors)
          .Read("min_shared_points", &options.min_shared_points)
          .Read("min_triangulation_angle_deg", &options.min_triangulation_angle_deg)
          .Read("max_triangulation_angle_deg", &options.max_triangulation_angle_deg)
          .Read("max_gsd_ratio", &options.max_gsd_ratio)
          .Read("min_agreeing_views", &options.min_agreeing_views)
          .Read("min_agreeing_views_terrestrial", &options.min_agreeing_views_terrestrial)
          .Read("num_paths", &options.sgm.num_paths)
          .Read("p1", &options.sgm.p1)
          .Read("p2", &options.sgm.p2)
          .Read("max_disparities", &options.rectify.max_disparities)
          .Read("disparity_margin", &options.rectify.disparity_margin)
          .Read("sweep_depth_margin", &options.sweep.depth_margin)
          .Read("ground_pass", &options.ground_pass)
          .Read("ground_radius_m", &options.ground_radius_m)
          .Read("ground_search_px", &options.rectify.ground_search_px)
          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  absl::StatusOr<api::Block> block = ReadTaskBlock(context.dir);
  if (!block.ok()) return block.status();
  absl::StatusOr<Preprocessing> pre =
      ReadPreprocessing(context.dir.inputs_dir() / "artifacts", &*block);
  if (!pre.ok()) return pre.status();
  dense::DenseInputs inputs{.block = &*block,
                            .dataset_dir = context.dir.inputs_dir() / "dataset",
                            .model_dir = context.dir.inputs_dir() / "artifacts" / "sfm",
                            .output_dir = context.dir.outputs_dir(),
                            .task_index = context.task.index,
                            .task_count = context.task.count,
                            .selected_images = std::move(pre->selected_images),
                            .colour_luts = std::move(pre->colour_luts)};
  absl::StatusOr<dense::DenseSummary> summary =
      dense::RunDense(options, inputs, context.progress);
  if (!summary.ok()) return summary.status();
  // One summary per task: dense.json for a single task, dense_<i>.json when fanned out.
  const std::string name = context.task.count == 1
                               ? std::string("dense.json")
                               : absl::StrCat("dense_", context.task.index, ".json");
  return WriteSummaryArtifact(context.dir, name, summary->ToJson());
}

absl::StatusOr<nlohmann::json> RunFuseStage(const core::StageContext& context) {
  dense::FuseOptions options;
  absl::Status read = JobOptionsReader(context.task.options, "fuse")
                          .Read("pixel_step", &options.pixel_step)
                          .Read("min_consistent_views", &options.min_consistent_views)
                          .Read("depth_tolerance", &options.depth_tolerance)
                          .Read("sigma_tolerance", &options.sigma_tolerance)
                          .Read("max_candidate_views", &options.max_candidate_views)
                          .Read("terrestrial_depth_conflict", &options.terrestrial_depth_conflict)
                          .Read("min_conflicts_to_remove", &options.min_conflicts_to_remove)
                          .Read("aerial_normal_test", &options.aerial_normal_test)
                          .Read("max_grazing_angle_deg", &options.max_grazing_angle_deg)
                          .Read("max_normal_deviation_deg", &options.max_normal_deviation_deg)
                          .Read("merge_spacing_factor", &options.merge_spacing_factor)
                          .Read("remove_redundant", &options.remove_redundant)
                          .Read("redundancy_cell_m", &options.redundancy_cell_m)
                          .Read("outlier_neighbors", &options.outlier_neighbors)
                          .Read("outlier_std_ratio", &options.outlier_std_ratio)
                          .Read("normal_neighbors", &options.normal_neighbors)
                          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  const std::filesystem::path artifacts = context.dir.inputs_dir() / "artifacts";
  const std::vector<std::string> images = DepthMapImages(artifacts);
  if (images.empty()) {
    return absl::FailedPreconditionError(
        "no depth maps: the dense stage wrote none (see its summary for the reasons)");
  }
  dense::FuseInputs inputs;
  inputs.output_file = context.dir.outputs_dir() / "dense.ply";
  for (size_t i = 0; i < images.size(); ++i) {
    absl::StatusOr<dense::DepthMap> map = dense::ReadDepthMap(artifacts, images[i]);
    if (!map.ok()) return map.status();
    inputs.views.push_back(ToFuseView(*map));
    context.progress.Report(0.1 * (i + 1) / images.size(), "reading depth maps");
  }
  SubProgress fuse_progress(context.progress, 0.1, 1.0);
  absl::StatusOr<dense::FuseSummary> summary = dense::RunFuse(options, inputs, fuse_progress);
  if (!summary.ok()) return summary.status();
  if (summary->points == 0) {
    return absl::FailedPreconditionError(absl::StrCat(
        "fuse: no point survived the filters of ", images.size(), " depth maps: ",
        summary->ToJson().dump()));
  }
  return WriteSummaryArtifact(context.dir, "fuse.json", summary->ToJson());
}

absl::StatusOr<nlohmann::json> RunMeshStage(const core::StageContext& context) {
  mesh::MeshOptions options;
  absl::Status read = JobOptionsReader(context.task.options, "mesh")
                          .Read("depth", &options.depth)
                          .Read("min_depth", &options.min_depth)
                          .Read("max_depth", &options.max_depth)
                          .Read("cell_spacing_ratio", &options.cell_spacing_ratio)
                          .Read("point_weight", &options.point_weight)
                          .Read("samples_per_node", &options.samples_per_node)
                          .Read("threads", &options.threads)
                          .Read("trim", &options.trim)
                          .Read("spacing_neighbors", &options.spacing_neighbors)
                          .Read("max_spacing_ratio", &options.max_spacing_ratio)
                          .Read("trim_distance_factor", &options.trim_distance_factor)
                          .Read("trim_support_points", &options.trim_support_points)
                          .Read("min_component_faces", &options.min_component_faces)
                          .Read("max_tile_points", &options.max_tile_points)
                          .Read("tile_size_m", &options.tile_size_m)
                          .Read("tile_overlap_m", &options.tile_overlap_m)
                          .Read("tile_overlap_spacings", &options.tile_overlap_spacings)
                          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  mesh::MeshInputs inputs{.cloud_file = context.dir.inputs_dir() / "artifacts" / "dense.ply",
                          .output_dir = context.dir.outputs_dir()};
  absl::StatusOr<mesh::MeshSummary> summary = mesh::RunMesh(options, inputs, context.progress);
  if (!summary.ok()) return summary.status();
  return WriteSummaryArtifact(context.dir, "mesh.json", summary->ToJson());
}

absl::StatusOr<nlohmann::json> RunExportStage(const core::StageContext& context) {
  exporter::ExportOptions options;
  absl::Status read = JobOptionsReader(context.task.options, "export")
                          .Read("max_position_error_m", &options.max_position_error_m)
                          .Read("draco_compression_level", &options.draco_compression_level)
                          .Read("max_tile_depth", &options.max_tile_depth)
                          .Read("max_leaf_faces", &options.max_leaf_faces)
                          .Read("write_tiles", &options.write_tiles)
                          .Read("tiles_exact_georeference", &options.tiles_exact_georeference)
                          .Read("write_obj", &options.write_obj)
                          .Finish();
  if (!read.ok()) return read;
  if (absl::Status s = options.Check(); !s.ok()) return absl::InvalidArgumentError(s.message());
  const std::filesystem::path artifacts = context.dir.inputs_dir() / "artifacts";
  exporter::ExportInputs inputs;
  inputs.mesh = artifacts / "mesh.ply";
  for (int lod = 1; std::filesystem::exists(artifacts / absl::StrCat("mesh_lod", lod, ".ply"));
       ++lod) {
    inputs.lods.push_back(artifacts / absl::StrCat("mesh_lod", lod, ".ply"));
  }
  inputs.origin_json = artifacts / "sfm" / "origin.json";
  inputs.output_dir = context.dir.outputs_dir();
  // The texture stage's textured meshes replace mesh.ply and its LODs; without them (texture
  // not run) the mesh is coloured from the fused cloud.
  if (absl::Status s = exporter::ReadTexturedMeshes(artifacts / "texture", &inputs); !s.ok()) {
    return s;
  }
  if (!inputs.textured && std::filesystem::exists(artifacts / "dense.ply")) {
    absl::StatusOr<std::vector<std::array<uint8_t, 3>>> colours =
        VertexColours(inputs.mesh, artifacts / "dense.ply");
    if (!colours.ok()) return colours.status();
    inputs.vertex_rgb = std::move(*colours);
  }
  absl::StatusOr<exporter::ExportSummary> summary =
      exporter::RunExport(options, inputs, context.progress);
  if (!summary.ok()) return summary.status();
  return WriteSummaryArtifact(context.dir, "export.json", summary->ToJson());
}

}  // namespace citymesh::stages
