// RunSelect: the paper's image selection (2.2.1) on the planes of the sparse aerial cloud.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <limits>

#include "absl/strings/str_cat.h"
#include "worker/preprocess/preprocess.h"

namespace citymesh::preprocess {
namespace {

bool Inside(const sfm::Intrinsics& k, const Eigen::Vector2d& px) {
  return px.x() >= 0 && px.y() >= 0 && px.x() < k.width && px.y() < k.height;
}

// Coarse z-buffer of the resampled cloud in one view: per cell the nearest depth.
struct ZBuffer {
  int cols = 0, rows = 0, cell = 8;
  std::vector<float> depth;
  float At(const Eigen::Vector2d& px) const {
    const int c = std::clamp(static_cast<int>(px.x() / cell), 0, cols - 1);
    const int r = std::clamp(static_cast<int>(px.y() / cell), 0, rows - 1);
    return depth[r * cols + c];
  }
};

ZBuffer BuildZBuffer(const ModelView& view, const std::vector<Eigen::Vector3d>& cloud, int cell) {
  ZBuffer z;
  z.cell = cell;
  z.cols = (view.intrinsics.width + cell - 1) / cell;
  z.rows = (view.intrinsics.height + cell - 1) / cell;
  z.depth.assign(static_cast<size_t>(z.cols) * z.rows, std::numeric_limits<float>::infinity());
  for (const Eigen::Vector3d& p : cloud) {
    const double depth = view.pose.CamFromWorld(p).z();
    if (!(depth > 0)) continue;
    std::optional<Eigen::Vector2d> px = sfm::ProjectWorldPoint(view.intrinsics, view.pose, p);
    if (!px || !Inside(view.intrinsics, *px)) continue;
    float& slot = z.depth[static_cast<int>(px->y() / cell) * z.cols + static_cast<int>(px->x() / cell)];
    slot = std::min(slot, static_cast<float>(depth));
  }
  return z;
}

// Index of the criterion the (plane, view) pair fails, or the criteria count when it passes.
int TestPair(const SelectOptions& o, const Plane& plane, const ModelView& view,
             const std::vector<Eigen::Vector3d>& cloud, std::optional<ZBuffer>* zbuffer) {
  const Eigen::Vector3d& c = view.pose.center;
  if (view.platform == api::Platform::kAerial) {
    // 1. the camera is on the side the plane faces
    if (plane.normal.dot(c - plane.centre) <= 0) return 0;
    // 2. ≥ 3 of 4 corners project inside
    int inside = 0;
    for (const Eigen::Vector3d& corner : plane.corners) {
      std::optional<Eigen::Vector2d> px = sfm::ProjectWorldPoint(view.intrinsics, view.pose, corner);
      if (px && Inside(view.intrinsics, *px)) ++inside;
    }
    if (inside < o.min_corners_inside) return 1;
    // 3. the plane's points are the nearest surface along their rays
    if (!zbuffer->has_value()) *zbuffer = BuildZBuffer(view, cloud, o.occlusion_cell_px);
    int seen = 0, visible = 0;
    for (const Eigen::Vector3d& p : plane.points) {
      const double depth = view.pose.CamFromWorld(p).z();
      if (!(depth > 0)) continue;
      std::optional<Eigen::Vector2d> px = sfm::ProjectWorldPoint(view.intrinsics, view.pose, p);
      if (!px || !Inside(view.intrinsics, *px)) continue;
      ++seen;
      const double tolerance = std::max(o.occlusion_tolerance_m, 0.02 * depth);
      if (depth <= (*zbuffer)->At(*px) + tolerance) ++visible;
    }
    if (seen == 0 || visible < o.min_unoccluded_fraction * seen) return 2;
    return 3;
  }
  // Terrestrial. 1. distance
  if ((plane.centre - c).norm() > o.max_distance_m) return 0;
  // 2. optical axis near-parallel to the inward normal
  const double cos_angle = view.pose.ViewDirection().dot(-plane.normal);
  if (cos_angle < std::cos(o.max_view_angle_deg * M_PI / 180)) return 1;
  // 3. enough of the plane's points inside the image
  int inside = 0;
  for (const Eigen::Vector3d& p : plane.points) {
    std::optional<Eigen::Vector2d> px = sfm::ProjectWorldPoint(view.intrinsics, view.pose, p);
    if (px && Inside(view.intrinsics, *px)) ++inside;
  }
  if (inside < o.min_points_inside_fraction * plane.points.size()) return 2;
  return 3;
}

// Share of the view's tie points that lie on one of the planes: within 1 m of it and inside its
// rectangle grown by 1 m. 1 when the view has no tie points (nothing to judge by).
double PlaneShare(const std::vector<Plane>& planes, const Model& model, const ModelView& view) {
  if (view.observations.empty()) return 1;
  int on_plane = 0;
  for (const auto& [px, p] : view.observations) {
    const Eigen::Vector3d& x = model.points[p].xyz;
    for (const Plane& plane : planes) {
      if (std::abs(plane.normal.dot(x) - plane.d) > 1.0) continue;
      const Eigen::Vector3d u = (plane.corners[1] - plane.corners[0]).normalized();
      const Eigen::Vector3d v = (plane.corners[3] - plane.corners[0]).normalized();
      const double a = u.dot(x - plane.corners[0]), b = v.dot(x - plane.corners[0]);
      const double length = (plane.corners[1] - plane.corners[0]).norm();
      const double height = (plane.corners[3] - plane.corners[0]).norm();
      if (a >= -1 && a <= length + 1 && b >= -1 && b <= height + 1) {
        ++on_plane;
        break;
      }
    }
  }
  return static_cast<double>(on_plane) / view.observations.size();
}

nlohmann::json Vec(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

}  // namespace

absl::Status SelectOptions::Check() const {
  if (absl::Status s = planes.Check(); !s.ok()) return s;
  if (min_corners_inside < 0 || min_corners_inside > 4) {
    return absl::InvalidArgumentError("min_corners_inside: must be in [0, 4]");
  }
  if (!(min_unoccluded_fraction >= 0 && min_unoccluded_fraction <= 1)) {
    return absl::InvalidArgumentError("min_unoccluded_fraction: must be in [0, 1]");
  }
  if (occlusion_cell_px < 1) return absl::InvalidArgumentError("occlusion_cell_px: must be >= 1");
  if (!(occlusion_tolerance_m >= 0)) {
    return absl::InvalidArgumentError("occlusion_tolerance_m: must be >= 0");
  }
  if (!(max_distance_m > 0)) return absl::InvalidArgumentError("max_distance_m: must be > 0");
  if (!(max_view_angle_deg > 0 && max_view_angle_deg <= 180)) {
    return absl::InvalidArgumentError("max_view_angle_deg: must be in (0, 180]");
  }
  if (!(min_points_inside_fraction >= 0 && min_points_inside_fraction <= 1)) {
    return absl::InvalidArgumentError("min_points_inside_fraction: must be in [0, 1]");
  }
  if (min_covered_points < 0) return absl::InvalidArgumentError("min_covered_points: must be >= 0");
  if (!(min_plane_share >= 0 && min_plane_share <= 1)) {
    return absl::InvalidArgumentError("min_plane_share: must be in [0, 1]");
  }
  return absl::OkStatus();
}

absl::StatusOr<SelectSummary> RunSelect(const SelectOptions& options, const Model& model,
                                        Progress& progress) {
  if (absl::Status s = options.Check(); !s.ok()) return s;
  const auto start = std::chrono::steady_clock::now();
  SelectSummary summary;
  summary.enabled = options.enabled;
  if (!options.enabled) {
    for (const ModelView& v : model.views) {
      summary.images.push_back({.file = v.file,
                                .platform = std::string(api::PlatformName(v.platform)),
                                .kept = true,
                                .planes = {},
                                .reason = "selection disabled"});
    }
    summary.images_kept = static_cast<int>(model.views.size());
    return summary;
  }
  // The aerial cloud: points observed by at least one aerial image.
  std::vector<Eigen::Vector3d> aerial, toward;
  for (const ModelPoint& p : model.points) {
    Eigen::Vector3d dir = Eigen::Vector3d::Zero();
    for (int v : p.views) {
      if (model.views[v].platform == api::Platform::kAerial) {
        dir += (model.views[v].pose.center - p.xyz).normalized();
      }
    }
    if (dir.norm() > 0) {
      aerial.push_back(p.xyz);
      toward.push_back(dir.normalized());
    }
  }
  summary.aerial_points = static_cast<int>(aerial.size());
  // The dense aerial surface, where the sfm stage kept one: the sparse tie points hold few façade
  // points (on tiny7b 7 façades among 38 planes; the obliques see most façades from one or two
  // stations, at 74-196 m), the dense one every wall two stations see.
  aerial.insert(aerial.end(), model.aerial_surface.begin(), model.aerial_surface.end());
  toward.insert(toward.end(), model.aerial_surface_toward.begin(),
                model.aerial_surface_toward.end());
  summary.aerial_surface_points = static_cast<int>(model.aerial_surface.size());
  progress.Report(0.05, "finding planes");
  std::vector<Eigen::Vector3d> cloud;
  summary.planes = FindPlanes(options.planes, aerial, toward, &cloud);
  summary.resampled_points = static_cast<int>(cloud.size());
  summary.kept_per_plane.assign(summary.planes.size(), {});
  progress.Report(0.5, "selecting images");
  for (size_t vi = 0; vi < model.views.size(); ++vi) {
    const ModelView& view = model.views[vi];
    const bool aerial_view = view.platform == api::Platform::kAerial;
    const char* const* names = aerial_view ? kAerialCriteria : kTerrestrialCriteria;
    ImageSelection sel{.file = view.file,
                       .platform = std::string(api::PlatformName(view.platform)),
                       .kept = false,
                       .planes = {},
                       .reason = ""};
    std::optional<ZBuffer> zbuffer;
    int furthest = -1;
    for (size_t pi = 0; pi < summary.planes.size(); ++pi) {
      const int failed = TestPair(options, summary.planes[pi], view, cloud, &zbuffer);
      if (failed == 3) {
        sel.planes.push_back(static_cast<int>(pi));
        summary.kept_per_plane[pi].push_back(view.file);
      } else {
        ++summary.pair_rejections[names[failed]];
        furthest = std::max(furthest, failed);
      }
    }
    sel.kept = !sel.planes.empty();
    if (!sel.kept && !aerial_view) {
      int covered = 0;
      for (const Eigen::Vector3d& p : cloud) {
        if ((p - view.pose.center).norm() > options.max_distance_m) continue;
        std::optional<Eigen::Vector2d> px = sfm::ProjectWorldPoint(view.intrinsics, view.pose, p);
        if (px && Inside(view.intrinsics, *px)) ++covered;
      }
      if (covered < options.min_covered_points ||
          PlaneShare(summary.planes, model, view) < options.min_plane_share) {
        sel.kept = true;
        sel.reason = "uncovered";
        ++summary.images_uncovered;
      }
    }
    if (!sel.kept) {
      sel.reason = furthest >= 0 ? names[furthest] : "no_plane";
      ++summary.image_rejections[sel.reason];
      ++summary.images_rejected;
    } else {
      ++summary.images_kept;
    }
    summary.images.push_back(std::move(sel));
    progress.Report(0.5 + 0.5 * (vi + 1) / model.views.size(), "selecting images");
  }
  summary.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

nlohmann::json SelectSummary::ToJson(const Eigen::Vector3d& origin) const {
  nlohmann::json planes_json = nlohmann::json::array();
  for (size_t i = 0; i < planes.size(); ++i) {
    const Plane& p = planes[i];
    nlohmann::json corners = nlohmann::json::array();
    for (const Eigen::Vector3d& c : p.corners) corners.push_back(Vec(c));
    // The plane in the block CRS too (n·X = d + n·origin), so it compares with survey data.
    planes_json.push_back({{"kind", p.facade ? "facade" : "horizontal"},
                           {"normal", Vec(p.normal)},
                           {"d", p.d},
                           {"d_crs", p.d + p.normal.dot(origin)},
                           {"centre", Vec(p.centre)},
                           {"corners", corners},
                           {"points", p.points.size()},
                           {"kept", kept_per_plane.at(i)}});
  }
  nlohmann::json images_json = nlohmann::json::array();
  for (const ImageSelection& s : images) {
    images_json.push_back(
        {{"file", s.file}, {"platform", s.platform}, {"kept", s.kept}, {"planes", s.planes},
         {"reason", s.reason}});
  }
  return {{"enabled", enabled},
          {"frame", "local (sfm/origin.json)"},
          {"aerial_points", aerial_points},
          {"aerial_surface_points", aerial_surface_points},
          {"resampled_points", resampled_points},
          {"planes_found", planes.size()},
          {"images_kept", images_kept},
          {"images_rejected", images_rejected},
          {"images_uncovered", images_uncovered},
          {"kept_fraction", images.empty() ? 1.0 : double(images_kept) / images.size()},
          {"pair_rejections", pair_rejections},
          {"image_rejections", image_rejections},
          {"seconds", seconds},
          {"planes", planes_json},
          {"images", images_json}};
}

absl::StatusOr<std::optional<std::set<std::string>>> ReadSelection(
    const std::filesystem::path& file) {
  std::error_code ec;
  if (!std::filesystem::exists(file, ec)) return std::optional<std::set<std::string>>();
  try {
    const nlohmann::json j = nlohmann::json::parse(std::ifstream(file));
    if (!j.at("enabled").get<bool>()) return std::optional<std::set<std::string>>();
    std::set<std::string> kept;
    for (const nlohmann::json& im : j.at("images")) {
      if (im.at("kept").get<bool>()) kept.insert(im.at("file").get<std::string>());
    }
    return std::optional<std::set<std::string>>(std::move(kept));
  } catch (const nlohmann::json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(file.string(), ": ", e.what()));
  }
}

}  // namespace citymesh::preprocess
