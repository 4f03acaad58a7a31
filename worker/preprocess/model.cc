// ReadModel: the sfm stage's COLMAP model joined with the block.
#include <map>

#include "absl/strings/str_cat.h"
#include "worker/dense/cloud/ply.h"
#include "worker/dense/stereo/dense.h"
#include "worker/preprocess/preprocess.h"
#include "worker/sfm/adjust/colmap_model.h"

namespace citymesh::preprocess {

absl::StatusOr<Model> ReadModel(const api::Block& block, const std::filesystem::path& model_dir,
                                bool aerial_surface) {
  absl::StatusOr<sfm::ColmapModel> colmap = sfm::ReadColmapText(model_dir);
  if (!colmap.ok()) return colmap.status();
  std::map<int, sfm::Intrinsics> intrinsics;
  for (const sfm::ColmapCamera& c : colmap->cameras) {
    absl::StatusOr<sfm::Intrinsics> k = dense::IntrinsicsFromColmap(c);
    if (!k.ok()) return k.status();
    intrinsics[c.id] = *k;
  }
  Model model;
  std::map<int64_t, int> point_index;
  for (const sfm::ColmapPoint3D& p : colmap->points) {
    point_index[p.id] = static_cast<int>(model.points.size());
    model.points.push_back({.xyz = p.xyz, .views = {}});
  }
  for (const sfm::ColmapImage& im : colmap->images) {
    const api::Image* image = api::FindImage(block, im.name);
    const api::Sensor* sensor = image ? api::FindSensor(block, image->sensor) : nullptr;
    if (image == nullptr || sensor == nullptr || !intrinsics.count(im.camera_id)) {
      return absl::InvalidArgumentError(
          absl::StrCat(model_dir.string(), "/images.txt: image ", im.name,
                       " is not in the block, or its sensor or camera is unknown"));
    }
    ModelView view;
    view.file = im.name;
    view.sensor = sensor->id;
    view.platform = sensor->platform;
    view.time = image->time;
    view.intrinsics = intrinsics.at(im.camera_id);
    view.pose = im.ToPose();
    const int v = static_cast<int>(model.views.size());
    for (const sfm::ColmapPoint2D& p2 : im.points2d) {
      if (p2.point3d_id < 0) continue;
      auto it = point_index.find(p2.point3d_id);
      if (it == point_index.end()) continue;
      view.observations.emplace_back(p2.xy, it->second);
      model.points[it->second].views.push_back(v);
    }
    model.views.push_back(std::move(view));
  }
  // The dense aerial surface, when the sfm stage computed one (older results have none); only
  // select uses it (on small7 it is 870,000 points).
  const std::filesystem::path surface_file = model_dir / "aerial_surface.ply";
  std::error_code ec;
  if (aerial_surface && std::filesystem::exists(surface_file, ec)) {
    absl::StatusOr<dense::PlyTable> ply = dense::ReadPly(surface_file);
    if (!ply.ok()) return ply.status();
    for (const char* name : {"x", "y", "z", "nx", "ny", "nz"}) {
      if (!ply->Has(name)) {
        return absl::InvalidArgumentError(
            absl::StrCat(surface_file.string(), ": no vertex property ", name));
      }
    }
    const auto& v = ply->vertex;
    for (size_t i = 0; i < ply->num_vertices; ++i) {
      model.aerial_surface.push_back({v.at("x")[i], v.at("y")[i], v.at("z")[i]});
      model.aerial_surface_toward.push_back({v.at("nx")[i], v.at("ny")[i], v.at("nz")[i]});
    }
  }
  return model;
}

}  // namespace citymesh::preprocess
