// The `dense` stage (DESIGN.md §3, paper 2.3, issue 5 item 1): for every reference image of this
// task, neighbour views chosen from the sparse model, rectification and semi-global matching
// against each (rectify.h, sgm.h), the per-neighbour depths merged into one depth map with a
// per-pixel σ, written as the depth-map files of depth_map.h below output_dir/depth/.
//
// Masked pixels (block masks, 255 = usable, as in the features stage) never get a depth.
// Peak memory of a task is that of one SGM pair, 3·W·H·D bytes of the rectified pair (bounded by
// RectifyOptions::max_sgm_bytes), plus the images of one reference and its neighbours.
#pragma once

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
#include "worker/core/progress.h"
#include "worker/dense/stereo/rectify.h"
#include "worker/dense/stereo/sgm.h"
#include "worker/dense/stereo/sweep.h"
#include "worker/sfm/adjust/colmap_model.h"

namespace citymesh::dense {

struct DenseOptions {
  // Longer side of the matching (and depth) grid; larger images are area-downscaled first.
  // The simulator's 640×480 / 512×384 images run at full size.
  int max_image_size_px = 1600;
  // Neighbour views per reference image, chosen by DenseNeighbors below.
  int max_neighbors = 3;
  int min_shared_points = 15;  // sparse points a neighbour must share with the reference
  // Median triangulation angle of the shared points: below the minimum depth is too noisy,
  // above the maximum the views look too different to match.
  double min_triangulation_angle_deg = 3.0;
  double max_triangulation_angle_deg = 40.0;
  // Angle between the two optical axes: views looking in very different directions (an MMS
  // front camera and a backpack rear camera) see different sides of things even when they share
  // some sparse points.
  double max_view_angle_deg = 60.0;
  // When fewer than max_neighbors views pass the tie-point tests, add views chosen by geometry
  // alone (see DenseNeighbors); their disparity range comes from the reference's own points.
  bool geometric_fallback = true;
  // Neighbour GSD / reference GSD at the shared points must lie in [1/r, r].
  double max_gsd_ratio = 2.5;
  // Axial pairs (baseline within rectify.min_baseline_view_angle_deg of the viewing axis, matched
  // by the plane sweep): their triangulation angle is small by nature (0 at the epipole), while
  // the scale change between the views is what breaks matching; so they get a smaller minimum
  // angle and a tighter GSD ratio. On tiny7, MMS front cameras paired 12 m apart (chosen by the
  // angle) gave a median error of 0.39 m; the next station (2.5 m) is the useful partner.
  double axial_min_triangulation_angle_deg = 1.0;
  double axial_max_gsd_ratio = 1.4;
  // Score factor for a neighbour of the same platform group (aerial vs terrestrial): their
  // images look alike, so matching is more reliable.
  double same_platform_group_bonus = 1.5;
  // A pixel keeps its depth when at least min(min_agreeing_views, neighbours matched) of the
  // per-neighbour depths agree with their median within max(agreement_sigma·σ,
  // agreement_relative·depth). min_agreeing_views holds for aerial references,
  // min_agreeing_views_terrestrial for MMS and backpack ones: street-level neighbours overlap
  // the reference only in part (a side camera 3 m further on shares half its width, a sidewalk
  // 4 m away sits at the edge of every pair's range), so most pixels are seen by one pair only.
  // The fuse stage still requires each point to agree with another depth map
  // (FuseOptions::min_consistent_views), so a point always rests on two independent depth maps.
  // Measured on tiny7b (fuse and mesh defaults): terrestrial 1 instead of 2 gave MMS 50 k → 132 k
  // points and LiDAR→mesh means alley 3.85 → 1.91 m, facade 4.09 → 2.22 m (both 1 for aerial
  // too: aerial median error 78 → 98 mm, which is why aerial keeps 2).
  int min_agreeing_views = 2;
  int min_agreeing_views_terrestrial = 1;
  // Street-level references (MMS, backpack) also match against the ground plane under the
  // camera (rectify.h, ground pass). Its height is the densest 0.25 m band of the heights of the
  // sparse points the reference sees within ground_radius_m (horizontally) and more than 0.5 m
  // below it, refined by the median inside the band: walls spread their points over their
  // height, the ground stacks them in one band, and a percentile was pulled metres down by a
  // few stray points. With fewer than 8 points in the band there is no ground pass.
  bool ground_pass = true;
  double ground_radius_m = 20.0;
  double agreement_sigma = 3.0;
  double agreement_relative = 0.01;
  // Matcher per pair: kRectified = rectification + SGM only (pairs with the baseline within
  // rectify.min_baseline_view_angle_deg of the viewing axis are not chosen); kAuto = those pairs
  // (and pairs whose rectification fails) by the plane sweep of sweep.h, the others rectified;
  // kSweep = the plane sweep for every pair.
  enum class Matcher { kRectified, kAuto, kSweep };
  Matcher matcher = Matcher::kAuto;
  SgmOptions sgm;
  RectifyOptions rectify;
  SweepOptions sweep;

  absl::Status Check() const;  // names the field and the rule it breaks
};

struct DenseInputs {
  const api::Block* block = nullptr;
  std::filesystem::path dataset_dir;  // block.json's folder: images and masks at block paths
  std::filesystem::path model_dir;    // COLMAP text model (sfm/), local frame
  std::filesystem::path output_dir;   // depth/<image file>.* are written below it
  // This task handles the registered images whose index r in the model's image order (as in
  // images.txt) satisfies r % task_count == task_index.
  int task_index = 0;
  int task_count = 1;
  // Pre-processing (issue 7). When set, only these images (the select stage's kept set) are
  // reference or neighbour views. colour_luts: per image file a 1×256 CV_8UC3 table applied
  // with cv::LUT right after the image is read (the equalize stage; images without one are
  // used as they are).
  std::optional<std::set<std::string>> selected_images;
  std::map<std::string, cv::Mat> colour_luts;
};

struct DenseImageSummary {
  std::string image;
  std::string platform;
  int width = 0, height = 0;           // depth grid
  std::vector<std::string> neighbors;  // matched successfully
  std::vector<std::string> skipped;    // "file: reason" of neighbours that failed to match
  // Per matched neighbour (same order as `neighbors`): "sweep" or "rectified", and the share of
  // the grid's usable pixels that pair gave a depth (before the merge).
  std::vector<std::string> matchers;
  std::vector<double> pair_valid_fractions;
  std::vector<double> pair_ground_fractions;  // of those, from the ground pass
  std::optional<double> ground_height_m;      // the ground plane's z, when it had one
  double valid_fraction = 0;
  double gsd_m = 0;
  double seconds = 0;
};

struct DenseSummary {
  int images = 0;             // reference images of this task
  int images_with_depth = 0;  // of those, with a non-empty depth map written
  std::vector<DenseImageSummary> per_image;
  double seconds = 0;
  double seconds_per_megapixel = 0;  // wall time over the depth grids' megapixels
  double peak_memory_mb = 0;         // process peak resident set (VmHWM), 0 when unknown
  nlohmann::json ToJson() const;
};

// Neighbour choice for reference image `ref` (index into model.images): images sharing at least
// min_shared_points sparse points, median triangulation angle within the bounds, optical axes
// within max_view_angle_deg, GSD ratio within bounds, baseline not within
// rectify.min_baseline_view_angle_deg of the viewing direction; ranked by shared points × w(angle)
// / GSD ratio × platform bonus, with w = min(1, angle / 5°) · min(1, (20° / angle)²); then, with
// geometric_fallback and too few of those, views looking the same way (axes within
// max_view_angle_deg / 2) that see the reference's median sparse point near their image centre with
// a triangulation angle within bounds, ranked after the tie-based ones (a reference without
// triangulated observations uses the nearest sparse point in each cell of a coarse grid over its
// image, a cell-resolution z-buffer of the points inside its frustum, for its median scene point
// and its disparity ranges). `platforms` holds one
// platform per model image (same order). Returns model image indices.
std::vector<int> DenseNeighbors(const DenseOptions& options, const sfm::ColmapModel& model,
                                const std::vector<api::Platform>& platforms, int ref);

// The ground height from the heights of sparse points below a street-level camera
// (DenseOptions::ground_pass): the densest window 0.25 m high (any position, so a ground on a
// bin edge is not split), refined by the median inside it; nullopt with fewer than 8 points
// in that window.
std::optional<double> GroundHeight(std::vector<double> heights);

// Intrinsics of a COLMAP camera (FULL_OPENCV, OPENCV, PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL,
// RADIAL); InvalidArgument for other models or non-zero k4..k6.
absl::StatusOr<sfm::Intrinsics> IntrinsicsFromColmap(const sfm::ColmapCamera& camera);

// The block mask of `image` (its own, else its sensor's; empty Mat when neither has one) at
// the working size `work`: area-averaged, so a reduced pixel is usable only if every full-size
// pixel under it is (255 = usable, as the features stage reads masks). The error names the
// image and the mask file.
absl::StatusOr<cv::Mat> ReadMask(const api::Block& block, const api::Image& image,
                                 const std::filesystem::path& dataset_dir, cv::Size full,
                                 cv::Size work);

// An image at the working scale: its camera (ScaleIntrinsics), grey (and, when asked, colour)
// pixels with the dataset's colour LUT applied when it has one, and its mask (ReadMask).
// InvalidArgument when the file cannot be read or its size is not the camera's.
struct LoadedView {
  StereoView view;
  cv::Mat grey, color, mask;
};
absl::StatusOr<LoadedView> LoadView(const api::Block& block, const api::Image& image,
                                    const sfm::Intrinsics& full, const sfm::Pose& pose,
                                    double scale, const std::filesystem::path& dataset_dir,
                                    bool want_color,
                                    const std::map<std::string, cv::Mat>& colour_luts);

absl::StatusOr<DenseSummary> RunDense(const DenseOptions& options, const DenseInputs& inputs,
                                      Progress& progress);

}  // namespace citymesh::dense
