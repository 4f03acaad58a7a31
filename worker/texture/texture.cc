#include "worker/texture/texture.h"

#include <tbb/parallel_for.h>

#include <chrono>
#include <cmath>
#include <exception>
#include <fstream>
#include <map>
#include <set>

#include "absl/strings/str_cat.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"
#include "worker/dense/stereo/dense.h"
#include "worker/dense/stereo/rectify.h"
#include "worker/export/obj.h"
#include "worker/sfm/adjust/colmap_model.h"

namespace citymesh::texture {
namespace {

namespace fs = std::filesystem;

absl::Status Field(std::string_view field, std::string_view rule) {
  return absl::InvalidArgumentError(
      absl::StrCat("TextureOptions.", std::string(field), " ", std::string(rule)));
}

double Seconds(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

nlohmann::json MeshJson(const MeshTextureSummary& m) {
  return {{"mesh", m.mesh},
          {"faces", m.faces},
          {"faces_textured", m.faces_textured},
          {"mean_candidates_per_face", m.mean_candidates},
          {"rejected_candidates", m.rejected_candidates},
          {"views_used", m.views_used},
          {"potts",
           {{"method", "iterated conditional modes from the best-view labelling"},
            {"iterations", m.potts_iterations},
            {"energy_initial", m.potts_energy_initial},
            {"energy_final", m.potts_energy_final}}},
          {"min_texel_size_m", m.min_texel_size_m},
          {"charts", m.atlas.charts},
          {"solid_charts", m.atlas.solid_charts},
          {"atlases", m.atlas.atlases},
          {"atlas_size_px", m.atlas.atlas_size_px},
          {"texel_fill", m.atlas.texel_fill},
          {"seam_levelling",
           {{"seam_vertices", m.atlas.seam_vertices},
            {"outliers_left_out", m.atlas.seam_outliers},
            {"rms_before", m.atlas.seam_rms_before},
            {"rms_after", m.atlas.seam_rms_after}}},
          {"seam_blending",
           {{"texels", m.atlas.blend_texels},
            {"gaps_left_out", m.atlas.blend_gaps_left_out},
            {"rms_before", m.atlas.blend_rms_before},
            {"rms_after", m.atlas.blend_rms_after}}},
          {"jpeg_bytes", m.atlas.jpeg_bytes},
          {"seconds", m.seconds}};
}

}  // namespace

absl::Status TextureOptions::Check() const {
  if (max_image_size_px < 64) return Field("max_image_size_px", "must be at least 64");
  if (!(min_cos_view_angle >= 0 && min_cos_view_angle < 1)) {
    return Field("min_cos_view_angle", "must be in [0, 1)");
  }
  if (!(max_pose_sigma_px > 0)) return Field("max_pose_sigma_px", "must be > 0");
  if (!(min_texel_size_m >= 0)) return Field("min_texel_size_m", "must be >= 0");
  if (!(smoothness >= 0)) return Field("smoothness", "must be >= 0");
  if (max_potts_iterations < 0) return Field("max_potts_iterations", "must be >= 0");
  if (!(photo_consistency_sigma > 0)) return Field("photo_consistency_sigma", "must be > 0");
  if (!(levelling_smoothness > 0)) return Field("levelling_smoothness", "must be > 0");
  if (blend_width_px < 1 || blend_width_px > 64) return Field("blend_width_px", "must be in 1..64");
  if (!(max_blend_gap > 0)) return Field("max_blend_gap", "must be > 0");
  if (max_atlas_size_px < 64 || max_atlas_size_px > 16384) {
    return Field("max_atlas_size_px", "must be in 64..16384");
  }
  if (padding_px < 0 || padding_px > 64) return Field("padding_px", "must be in 0..64");
  if (jpeg_quality < 1 || jpeg_quality > 100) return Field("jpeg_quality", "must be in 1..100");
  return absl::OkStatus();
}

nlohmann::json TextureSummary::ToJson() const {
  nlohmann::json meshes_json = nlohmann::json::array();
  for (const MeshTextureSummary& m : meshes) meshes_json.push_back(MeshJson(m));
  nlohmann::json j = {{"views", views}, {"meshes", meshes_json}, {"seconds", seconds}};
  if (!meshes.empty()) {
    j["faces"] = meshes[0].faces;
    j["faces_textured"] = meshes[0].faces_textured;
    j["atlases"] = meshes[0].atlas.atlases;
  }
  return j;
}

absl::StatusOr<std::vector<TextureView>> LoadViews(
    const TextureOptions& options, const api::Block& block, const fs::path& dataset_dir,
    const fs::path& model_dir, const std::optional<std::set<std::string>>& selected,
    const std::map<std::string, cv::Mat>& colour_luts) {
  absl::StatusOr<sfm::ColmapModel> model = sfm::ReadColmapText(model_dir);
  if (!model.ok()) return model.status();
  if (selected) {
    std::erase_if(model->images,
                  [&](const sfm::ColmapImage& im) { return !selected->count(im.name); });
  }
  std::map<int, sfm::Intrinsics> intrinsics;
  for (const sfm::ColmapCamera& c : model->cameras) {
    absl::StatusOr<sfm::Intrinsics> k = dense::IntrinsicsFromColmap(c);
    if (!k.ok()) return k.status();
    intrinsics[c.id] = *k;
  }
  // A-posteriori pose σ per image (written by the sfm stage); without the file every pose
  // counts as exact.
  std::map<std::string, std::pair<double, double>> pose_sigma;
  const fs::path sigma_file = model_dir / "image_sigma.json";
  if (fs::exists(sigma_file)) {
    try {
      const nlohmann::json j = nlohmann::json::parse(std::ifstream(sigma_file));
      for (const nlohmann::json& im : j.at("images")) {
        Eigen::Vector3d c, r;
        for (int k = 0; k < 3; ++k) {
          c[k] = im.at("center_sigma_m").at(k).get<double>();
          r[k] = im.at("rotation_sigma_deg").at(k).get<double>();
        }
        pose_sigma[im.at("file").get<std::string>()] = {c.norm(), r.norm() * M_PI / 180};
      }
    } catch (const nlohmann::json::exception& e) {
      return absl::InvalidArgumentError(absl::StrCat(sigma_file.string(), ": ", e.what()));
    }
  }
  std::vector<TextureView> views(model->images.size());
  std::vector<absl::Status> status(views.size());
  tbb::parallel_for(size_t{0}, views.size(), [&](size_t i) {
    const sfm::ColmapImage& im = model->images[i];
    const api::Image* image = api::FindImage(block, im.name);
    const api::Sensor* sensor = image ? api::FindSensor(block, image->sensor) : nullptr;
    if (image == nullptr || sensor == nullptr || !intrinsics.count(im.camera_id)) {
      status[i] = absl::InvalidArgumentError(
          absl::StrCat(model_dir.string(), "/images.txt: image ", im.name,
                       " is not in the block, or its sensor or camera is unknown"));
      return;
    }
    const sfm::Intrinsics& full = intrinsics.at(im.camera_id);
    cv::Mat pixels = cv::imread((dataset_dir / image->file).string(), cv::IMREAD_COLOR);
    if (pixels.empty()) {
      status[i] = absl::InvalidArgumentError(absl::StrCat(image->file, ": cannot read"));
      return;
    }
    if (auto lut = colour_luts.find(image->file); lut != colour_luts.end()) {
      cv::LUT(pixels, lut->second, pixels);
    }
    if (pixels.cols != full.width || pixels.rows != full.height) {
      status[i] = absl::InvalidArgumentError(absl::StrCat(image->file, ": image is ", pixels.cols,
                                                          "x", pixels.rows, ", the model's camera ",
                                                          full.width, "x", full.height));
      return;
    }
    const double scale =
        std::min(1.0, double(options.max_image_size_px) / std::max(full.width, full.height));
    TextureView& view = views[i];
    view.name = im.name;
    view.platform = sensor->platform;
    view.pose = im.ToPose();
    view.intrinsics = dense::ScaleIntrinsics(full, scale);
    const cv::Size work(view.intrinsics.width, view.intrinsics.height);
    if (work != pixels.size()) cv::resize(pixels, pixels, work, 0, 0, cv::INTER_AREA);
    view.image = pixels;
    if (auto it = pose_sigma.find(im.name); it != pose_sigma.end()) {
      view.center_sigma_m = it->second.first;
      view.rotation_sigma_rad = it->second.second;
    }
    absl::StatusOr<cv::Mat> mask =
        dense::ReadMask(block, *image, dataset_dir, cv::Size(full.width, full.height), work);
    if (!mask.ok()) {
      status[i] = mask.status();
      return;
    }
    view.mask = *mask;
  });
  for (const absl::Status& s : status) {
    if (!s.ok()) return s;
  }
  return views;
}

absl::StatusOr<exporter::ExportMesh> TextureMesh(const TextureOptions& options,
                                                 double min_texel_size_m,
                                                 const dense::TriangleMesh& mesh,
                                                 const std::vector<TextureView>& views,
                                                 MeshTextureSummary* summary) {
  const auto start = std::chrono::steady_clock::now();
  const std::vector<std::array<int, 3>> adj = FaceAdjacency(mesh);
  std::vector<std::vector<FaceCandidate>> candidates = FaceCandidates(options, mesh, views);
  summary->faces = static_cast<int>(mesh.faces.size());
  summary->min_texel_size_m = min_texel_size_m;
  if (options.photo_consistency) {
    summary->rejected_candidates = RejectInconsistentCandidates(options, &candidates, views);
  }
  size_t total = 0;
  for (const auto& c : candidates) total += c.size();
  summary->mean_candidates = mesh.faces.empty() ? 0 : double(total) / mesh.faces.size();
  const Labelling labels = SelectViews(options, adj, candidates);
  std::set<int> used;
  for (int v : labels.view) {
    if (v >= 0) ++summary->faces_textured, used.insert(v);
  }
  summary->views_used = static_cast<int>(used.size());
  summary->potts_iterations = labels.iterations;
  summary->potts_energy_initial = labels.energy_initial;
  summary->potts_energy_final = labels.energy_final;
  absl::StatusOr<exporter::ExportMesh> out = BuildTexturedMesh(
      options, min_texel_size_m, mesh, views, adj, candidates, labels, &summary->atlas);
  summary->seconds = Seconds(start);
  return out;
}

absl::StatusOr<TextureSummary> RunTexture(const TextureOptions& options,
                                          const TextureInputs& inputs, Progress& progress) {
  const auto start = std::chrono::steady_clock::now();
  if (absl::Status s = options.Check(); !s.ok()) return s;
  if (inputs.block == nullptr) return absl::InvalidArgumentError("TextureInputs.block is null");
  try {
    progress.Report(0.0, "loading images");
    absl::StatusOr<std::vector<TextureView>> views =
        LoadViews(options, *inputs.block, inputs.dataset_dir, inputs.model_dir,
                  inputs.selected_images, inputs.colour_luts);
    if (!views.ok()) return views.status();
    if (views->empty()) {
      return absl::FailedPreconditionError(
          absl::StrCat(inputs.model_dir.string(), ": the model has no registered image"));
    }
    TextureSummary summary;
    summary.views = static_cast<int>(views->size());
    std::vector<fs::path> meshes = {inputs.mesh};
    if (options.texture_lods) meshes.insert(meshes.end(), inputs.lods.begin(), inputs.lods.end());
    const fs::path dir = inputs.output_dir / "texture";
    std::error_code ec;
    fs::create_directories(dir, ec);
    if (ec) {
      return absl::PermissionDeniedError(
          absl::StrCat("cannot create ", dir.string(), ": ", ec.message()));
    }
    for (size_t k = 0; k < meshes.size(); ++k) {
      progress.Report(0.1 + 0.9 * k / meshes.size(),
                      absl::StrCat("texturing ", meshes[k].filename().string()));
      absl::StatusOr<dense::TriangleMesh> mesh = dense::ReadMeshPly(meshes[k]);
      if (!mesh.ok()) return mesh.status();
      if (mesh->faces.empty()) {
        return absl::InvalidArgumentError(absl::StrCat(meshes[k].string(), ": mesh has no faces"));
      }
      MeshTextureSummary ms;
      const std::string stem = meshes[k].stem().string();  // mesh, mesh_lod1, ...
      ms.mesh = absl::StrCat("texture/", stem, ".obj");
      absl::StatusOr<exporter::ExportMesh> textured =
          TextureMesh(options, options.min_texel_size_m * double(1 << k), *mesh, *views, &ms);
      if (!textured.ok()) {
        return absl::Status(textured.status().code(),
                            absl::StrCat(meshes[k].string(), ": ", textured.status().message()));
      }
      absl::StatusOr<exporter::ObjFiles> obj =
          exporter::WriteObj(*textured, dir / (stem + ".obj"),
                             {"citymesh texture stage: local frame, metres, z up (sfm/origin.json)",
                              absl::StrCat("vertices and faces of ", meshes[k].filename().string(),
                                           " in their order")});
      if (!obj.ok()) return obj.status();
      summary.meshes.push_back(ms);
    }
    summary.seconds = Seconds(start);
    progress.Report(
        1.0, absl::StrCat("texture: ", summary.meshes[0].faces_textured, "/",
                          summary.meshes[0].faces, " faces from ", summary.views, " images"));
    return summary;
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat("texture: OpenCV: ", e.what()));
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("texture: ", e.what()));
  }
}

}  // namespace citymesh::texture
