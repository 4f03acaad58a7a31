// The pre-processing stages (DESIGN.md §3, paper 2.2, issue 7): `select`, `equalize`, `mask`.
// All three run after `sfm` on its COLMAP model (local frame) and drive `dense` and `texture`:
//
//   select    façade/roof planes by RANSAC on the aerial cloud (sparse tie points and the sfm
//             stage's dense aerial surface) resampled to ~1 m,
//             with corners; per plane the images to keep by the paper's criteria, cheapest
//             first (each rejecting before the next runs). Output select/selection.json.
//   equalize  histogram specification of every terrestrial platform to the aerial reference
//             histogram, per RGB channel, as per-image lookup tables (3×256) that dense and
//             texture apply on load; the images stay untouched. Output equalize/luts.json.
//   mask      platform masks (manifest) combined with moving-object masks detected from
//             multi-view inconsistency between consecutive stations of one camera, gated to
//             the region where moving objects are likely (rays below the horizon). Output
//             mask/<image file>.png (255 = usable) only for images with detected pixels.
//
// Why after sfm: selection needs the sparse aerial cloud; the colour statistics are taken on
// surface points both aerial and terrestrial images see (the same surface, so the histograms
// differ by the platforms' colour response only, not by content): the tie points that link
// the platforms; moving objects need geometry. `features` therefore reads only the manifest's
// platform masks and stays reusable per dataset (its reuse key is its own options member only;
// see api/pipeline.cc).
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "opencv2/core.hpp"
#include "worker/core/progress.h"
#include "worker/sfm/model/camera.h"

namespace citymesh::preprocess {

// ---------------------------------------------------------------------------------------------
// The adjusted model as the three stages use it.

struct ModelView {
  std::string file;
  std::string sensor;
  api::Platform platform = api::Platform::kAerial;
  std::optional<std::string> time;
  sfm::Intrinsics intrinsics;  // full resolution, distortion kept
  sfm::Pose pose;              // local frame
  // Triangulated observations: pixel ((0, 0) = top-left corner) and index into ModelPoints.
  std::vector<std::pair<Eigen::Vector2d, int>> observations;
};

struct ModelPoint {
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();  // local frame
  std::vector<int> views;                         // indices into ModelViews
};

struct Model {
  std::vector<ModelView> views;
  std::vector<ModelPoint> points;
  // The sfm stage's dense aerial surface (sfm/aerial_surface.ply; empty when absent): points
  // and per point the unit direction to the cameras that measured it.
  std::vector<Eigen::Vector3d> aerial_surface, aerial_surface_toward;
};

// Reads model_dir (cameras.txt, images.txt, points3D.txt, and with `aerial_surface`
// aerial_surface.ply when present) and joins it with the block (sensor, platform, time).
// InvalidArgument naming the image when it is not in the block, or the file when
// aerial_surface.ply is malformed.
absl::StatusOr<Model> ReadModel(const api::Block& block, const std::filesystem::path& model_dir,
                                bool aerial_surface = false);

// ---------------------------------------------------------------------------------------------
// select: planes

struct PlaneOptions {
  double sample_spacing_m = 1.0;      // voxel size of the resampled aerial cloud (paper: 1 m)
  double distance_threshold_m = 0.3;  // RANSAC inlier distance
  int ransac_iterations = 2000;
  // A plane (one connected piece of the inliers, cells of connect_cell_m in the plane) needs
  // this many resampled points; extraction stops at the first RANSAC model with fewer inliers.
  // The dense aerial surface has holes on façades: with 2 m cells small7's façades broke into
  // pieces (37 of the 70 observable ones found, 45 with 4 m, 52 with 6 m, where pieces of
  // coplanar neighbouring buildings begin to join).
  int min_points = 20;
  double connect_cell_m = 4.0;
  int max_planes = 500;  // per kind (façades; roofs and ground); small7 has 229 façade pieces
  // A resampled point is a façade candidate when its local normal (PCA of its 3×3×3 cells) is
  // within this of horizontal, a roof / ground candidate within this of vertical.
  double normal_split_deg = 30.0;
  absl::Status Check() const;
};

struct Plane {
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // unit, towards the cameras that see it
  double d = 0;                                       // normal·X = d, local frame
  bool facade = false;                                // vertical; else horizontal (roof, ground)
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  std::array<Eigen::Vector3d, 4> corners;             // rectangle of the inliers' extent
  std::vector<Eigen::Vector3d> points;                // resampled inliers
};

// points: the aerial cloud; toward_cameras: per point the unit mean direction to the cameras
// that observe it (orients façade normals outwards). RANSAC held to vertical / horizontal
// planes (planes.cc says why not PCL's), iterative extraction.
std::vector<Plane> FindPlanes(const PlaneOptions& options,
                              const std::vector<Eigen::Vector3d>& points,
                              const std::vector<Eigen::Vector3d>& toward_cameras,
                              std::vector<Eigen::Vector3d>* resampled = nullptr);

// ---------------------------------------------------------------------------------------------
// select: images

struct SelectOptions {
  // false: every image is kept (the ablation). Off by default for now: the e2e run with
  // selection on lost every backpack depth map (session 5, when the sparse cloud found 9 % of
  // the façades; with the dense aerial surface 76 % of those two aerial stations see on tiny7b,
  // 74 % on small7), and the selection ablation on small has not been measured; see issue 7.
  bool enabled = false;
  PlaneOptions planes;
  // Aerial: ≥ min_corners_inside of the 4 corners inside the image; unoccluded: at least
  // min_unoccluded_fraction of the plane's points inside the image are the nearest surface
  // (z-buffer of the resampled cloud on cells of occlusion_cell_px, tolerance
  // max(occlusion_tolerance_m, 2 % of the depth)).
  int min_corners_inside = 3;
  double min_unoccluded_fraction = 0.5;
  int occlusion_cell_px = 8;
  double occlusion_tolerance_m = 1.0;
  // Terrestrial: plane centre within max_distance_m; optical axis within max_view_angle_deg of
  // the plane's inward normal; ≥ min_points_inside_fraction of the plane's points inside.
  double max_distance_m = 40.0;
  double max_view_angle_deg = 60.0;
  double min_points_inside_fraction = 0.10;
  // A terrestrial image that sees fewer than this many points of the aerial cloud looks at
  // something the aerial images do not cover (a narrow alley): selection has nothing to judge
  // it by, and it is kept ("uncovered") instead of losing that part of the model.
  int min_covered_points = 20;
  // Likewise when less than this share of the image's own tie points (what it does see) lies on
  // a plane (within 1 m of it, inside its rectangle grown by 1 m): the aerial cloud holds the
  // roofs and façades around it, so the first rule does not fire, but not the wall in front of
  // it (the street canyon's lower façades, the alley's walls). On tiny7b these were the MMS left
  // and the backpack side cameras; without them the selection ablation's mesh lost its façades.
  double min_plane_share = 0.5;
  absl::Status Check() const;
};

// The criteria in test order; an image failing one for a plane is not tested further for it.
inline constexpr const char* kAerialCriteria[] = {"visible_side", "corners_inside", "unoccluded"};
inline constexpr const char* kTerrestrialCriteria[] = {"distance", "view_angle", "points_inside"};

struct ImageSelection {
  std::string file;
  std::string platform;
  bool kept = false;
  std::vector<int> planes;  // planes it is kept for
  // Kept: "" (or "uncovered", see min_covered_points). Rejected: the criterion it failed
  // for the plane it came furthest with.
  std::string reason;
};

struct SelectSummary {
  bool enabled = true;
  int aerial_points = 0, aerial_surface_points = 0, resampled_points = 0;
  std::vector<Plane> planes;
  std::vector<std::vector<std::string>> kept_per_plane;
  std::vector<ImageSelection> images;
  int images_kept = 0, images_rejected = 0, images_uncovered = 0;
  // (plane, image) pairs rejected by each criterion, and images by their reason.
  std::map<std::string, int> pair_rejections, image_rejections;
  double seconds = 0;
  nlohmann::json ToJson(const Eigen::Vector3d& origin) const;  // selection.json
};

absl::StatusOr<SelectSummary> RunSelect(const SelectOptions& options, const Model& model,
                                        Progress& progress);

// selection.json → the kept image files; nullopt when the file is missing or selection was
// disabled (everything kept). InvalidArgument naming the file when malformed.
absl::StatusOr<std::optional<std::set<std::string>>> ReadSelection(
    const std::filesystem::path& file);

// ---------------------------------------------------------------------------------------------
// equalize

using ColourLut = cv::Mat;  // 1×256 CV_8UC3 (BGR), applied with cv::LUT

struct EqualizeOptions {
  bool enabled = true;
  // Where the colour pairs come from (mean over footprint_m around the pixel in every view):
  // "links": the tie points whose track joins aerial and terrestrial images (the sfm stage's
  // cross-platform links), at their observed pixels; falls back to "surface_points" when the
  // model has fewer than min_link_points of them;
  // "surface_points": sparse points that an aerial and a terrestrial image both see by
  // projection (inside, not behind the view's nearest sparse surface);
  // "images": histograms of whole images (every sample_step_px-th pixel), the paper's way.
  // Held-out mean ΔE76 (see `EqualizeSummary`): tiny7b links 12.9 → 4.1 (−68 %, 533 links),
  // surface_points 19.8 → 18.9 (−5 %); small7 links 12.1 → 7.0 (−42 %; median 4.2: the MMS
  // links on the road carry the campaigns' different shadows and cars), surface_points −12 %.
  std::string source = "links";
  int min_link_points = 50;
  int min_link_track_length = 2;  // observations in the track, aerial and terrestrial together
  // "platform": one table per terrestrial platform (the campaign's exposure and white balance);
  // "image": one per image, from its own samples, falling back to its platform's table with
  // fewer than min_image_samples. Measured on tiny7 with "surface_points" (held-out ΔE76):
  // image −7 %, platform +6 %, source "images" +16 %.
  std::string scope = "image";
  int sample_step_px = 4;
  // Surface points: colour = mean over a square of this size on the surface in each view.
  double footprint_m = 0.5;
  int min_image_samples = 300;
  absl::Status Check() const;
};

// Held-out ΔE76 between the aerial and the terrestrial colours of surface points.
struct DeltaE76Figure {
  int points = 0;
  double before = 0, after = 0, after_median = 0, reduction = 0;
};

struct EqualizeSummary {
  bool enabled = true;
  std::string source, scope;
  std::string source_used;  // source, or "surface_points" after a fallback
  int link_points = 0;       // tie points with aerial and terrestrial observations
  int surface_points = 0;    // sparse points seen by aerial and terrestrial images (pairs used)
  std::map<std::string, int> samples_per_platform;
  // Mean CIE ΔE76 between the aerial and the terrestrial colour of held-out tie points (every
  // other point; the tables for this figure are fitted on the others), before and after.
  double delta_e76_before = 0, delta_e76_after = 0, delta_e76_reduction = 0;
  double delta_e76_after_median = 0;
  std::map<std::string, DeltaE76Figure> delta_e76_by_platform;  // the same per platform
  int evaluation_points = 0;
  int images = 0;
  double seconds = 0;
  nlohmann::json ToJson() const;
};

// Histogram specification: the monotone table mapping `source` onto `reference` (counts).
std::array<uint8_t, 256> SpecifyHistogram(const std::array<double, 256>& source,
                                          const std::array<double, 256>& reference);

absl::StatusOr<EqualizeSummary> RunEqualize(const EqualizeOptions& options,
                                            const api::Block& block,
                                            const std::filesystem::path& dataset_dir,
                                            const Model& model,
                                            std::map<std::string, ColourLut>* luts,
                                            Progress& progress);

absl::Status WriteLuts(const std::filesystem::path& file,
                       const std::map<std::string, ColourLut>& luts);
// Empty map when the file does not exist.
absl::StatusOr<std::map<std::string, ColourLut>> ReadLuts(const std::filesystem::path& file);

// ---------------------------------------------------------------------------------------------
// mask

struct MaskOptions {
  // false: only the platform masks (nothing written). Off by default for now: on tiny7 the
  // detection reaches recall 0.32 at precision 0.28 (MMS) / 0.02 (backpack), so it masks more
  // static surface than moving objects.
  bool moving_objects = false;
  // Working resolution (longer side) of the comparison.
  int max_image_size_px = 640;
  // Neighbour views: the same camera at the nearest earlier and later station, at most
  // max_neighbor_distance_m away.
  double max_neighbor_distance_m = 10.0;
  // Static depth per pixel: median depth of the image's tie points on cells of depth_cell_px
  // (working resolution), holes filled from neighbouring cells, bilinear in between.
  int depth_cell_px = 12;
  // A pixel is inconsistent when its colour (CIE Lab, 3×3 blur) differs by more than
  // colour_threshold (ΔE76) from every neighbour's colour warped through the static depth.
  double colour_threshold = 25.0;
  // Likely region: rays at most this far above the horizon (cars and pedestrians stand on the
  // street below the camera).
  double max_ray_elevation_deg = 3.0;
  int open_px = 2;              // morphological opening radius (speckle)
  int close_px = 4;             // closing radius (fills the object)
  int min_region_px = 60;       // smaller connected regions are dropped (working resolution)
  int dilate_px = 2;            // grown by this much at the end
  absl::Status Check() const;
};

struct MaskImageSummary {
  std::string file;
  int neighbors = 0;
  double moving_fraction = 0;  // of the image's pixels
};

struct MaskSummary {
  bool moving_objects = true;
  int images = 0;             // terrestrial images examined
  int images_compared = 0;    // with at least one neighbour
  int masks_written = 0;
  double mean_moving_fraction = 0;
  std::vector<MaskImageSummary> per_image;
  double seconds = 0;
  nlohmann::json ToJson() const;
};

// Writes output_dir/mask/<image file>.png (platform mask ∧ not moving; 255 = usable).
absl::StatusOr<MaskSummary> RunMask(const MaskOptions& options, const api::Block& block,
                                    const std::filesystem::path& dataset_dir, const Model& model,
                                    const std::filesystem::path& output_dir, Progress& progress);

// The moving-object mask (255 = moving) of view `ref` from its neighbour views, at working
// resolution `work`; exposed for tests.
cv::Mat DetectMoving(const MaskOptions& options, const Model& model, int ref,
                     const std::vector<int>& neighbors, const cv::Mat& ref_bgr,
                     const std::vector<cv::Mat>& neighbor_bgr, double scale);

// Points the block's images at the pre-processing masks: image.mask = absolute path of
// mask_dir/<file>.png for every image that has one (dense and texture read image.mask first).
void ApplyMasks(const std::filesystem::path& mask_dir, api::Block* block);

}  // namespace citymesh::preprocess
