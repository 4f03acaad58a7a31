#include "worker/dense/fuse/fuse.h"

#include <tbb/global_control.h>
#include <tbb/parallel_for.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <mutex>
#include <numeric>
#include <optional>
#include <unordered_map>

#include "absl/strings/str_cat.h"
#include "worker/dense/cloud/point_index.h"

namespace citymesh::dense {
namespace {

constexpr double kPi = 3.14159265358979323846;

bool IsTerrestrial(api::Platform platform) { return platform != api::Platform::kAerial; }

// A point while it is being fused: what the cloud keeps plus what the filters need.
struct WorkPoint {
  Eigen::Vector3f position;
  Eigen::Vector3f normal;     // unit, towards the camera
  Eigen::Vector3f to_camera;  // unit, from the point to the camera(s) that measured it
  std::array<uint8_t, 3> rgb;
  api::Platform platform;
  float sigma_m;
  float spacing_m;  // footprint of one sampled pixel at the point's depth
};

// Pinhole helpers of one view.
struct ViewGeometry {
  const FuseView* view;
  Eigen::Matrix3d cam_from_world;
  Eigen::Vector3d look_at;  // a point on the optical axis at the view's median depth

  float Depth(int row, int col) const { return view->depth_m[row * view->width + col]; }
  float Sigma(int row, int col) const {
    return view->sigma_m.empty() ? 0.f : view->sigma_m[row * view->width + col];
  }
  Eigen::Vector3d BackProject(int row, int col, double depth) const {
    const double xn = (col + 0.5 - view->cx) / view->fx;
    const double yn = (row + 0.5 - view->cy) / view->fy;
    return view->center + view->world_from_cam * (Eigen::Vector3d(xn, yn, 1) * depth);
  }
  // Pixel (row, col) and camera depth of a world point; false when outside or behind.
  bool Project(const Eigen::Vector3d& world, int* row, int* col, double* z) const {
    const Eigen::Vector3d cam = cam_from_world * (world - view->center);
    if (cam.z() <= 1e-6) return false;
    const double u = view->fx * cam.x() / cam.z() + view->cx;
    const double v = view->fy * cam.y() / cam.z() + view->cy;
    if (!(u >= 0 && v >= 0 && u < view->width && v < view->height)) return false;
    *col = static_cast<int>(u);
    *row = static_cast<int>(v);
    *z = cam.z();
    return true;
  }
};

absl::Status CheckView(const FuseView& view) {
  const size_t n = static_cast<size_t>(view.width) * static_cast<size_t>(view.height);
  if (view.width <= 0 || view.height <= 0 || view.depth_m.size() != n) {
    return absl::InvalidArgumentError(absl::StrCat("depth map of ", view.image, ": ",
                                                   view.depth_m.size(), " depths for ",
                                                   view.width, "×", view.height, " pixels"));
  }
  if (!view.sigma_m.empty() && view.sigma_m.size() != n) {
    return absl::InvalidArgumentError(
        absl::StrCat("depth map of ", view.image, ": σ map does not match the depth map size"));
  }
  if (!view.rgb.empty() && view.rgb.size() != n) {
    return absl::InvalidArgumentError(
        absl::StrCat("depth map of ", view.image, ": colour does not match the depth map size"));
  }
  if (!(view.fx > 0 && view.fy > 0) || !view.world_from_cam.allFinite() ||
      !view.center.allFinite() ||
      std::abs(view.world_from_cam.determinant() - 1) > 1e-3) {
    return absl::InvalidArgumentError(
        absl::StrCat("depth map of ", view.image, ": degenerate camera (focal or rotation)"));
  }
  return absl::OkStatus();
}

double MedianDepth(const FuseView& view) {
  std::vector<float> depths;
  for (size_t i = 0; i < view.depth_m.size(); i += 7) {
    if (view.depth_m[i] > 0) depths.push_back(view.depth_m[i]);
  }
  if (depths.empty()) return 0;
  std::nth_element(depths.begin(), depths.begin() + depths.size() / 2, depths.end());
  return depths[depths.size() / 2];
}

// The views a point of view `i` is checked against: those that see the centre of view i's
// footprint, nearest first.
std::vector<int> CandidateViews(const std::vector<ViewGeometry>& views, int i, int max_views) {
  std::vector<std::pair<double, int>> candidates;
  for (int j = 0; j < static_cast<int>(views.size()); ++j) {
    if (j == i) continue;
    int row, col;
    double z;
    if (!views[j].Project(views[i].look_at, &row, &col, &z)) continue;
    candidates.push_back({(views[j].view->center - views[i].view->center).norm(), j});
  }
  std::sort(candidates.begin(), candidates.end());
  std::vector<int> result;
  for (int k = 0; k < std::min<int>(max_views, candidates.size()); ++k) {
    result.push_back(candidates[k].second);
  }
  return result;
}

struct ViewCounts {
  int64_t back_projected = 0, inconsistent = 0, conflict = 0, grazing = 0;
};

// Steps 1–3a of one view.
std::vector<WorkPoint> FuseOneView(const FuseOptions& options,
                                   const std::vector<ViewGeometry>& views, int i,
                                   ViewCounts* counts) {
  const ViewGeometry& ref = views[i];
  const FuseView& view = *ref.view;
  const std::vector<int> candidates = CandidateViews(views, i, options.max_candidate_views);
  const int step = options.pixel_step;
  const double cos_grazing = std::cos(options.max_grazing_angle_deg * kPi / 180);
  std::vector<WorkPoint> points;
  for (int row = step; row + step < view.height; row += step) {
    for (int col = step; col + step < view.width; col += step) {
      const double depth = ref.Depth(row, col);
      if (!(depth > 0)) continue;
      // The normal from the four neighbours at ±step; a depth jump means an occlusion edge,
      // where matching is least reliable, so such pixels make no point.
      const float neighbours[4] = {ref.Depth(row, col - step), ref.Depth(row, col + step),
                                   ref.Depth(row - step, col), ref.Depth(row + step, col)};
      bool smooth = true;
      for (float d : neighbours) {
        if (!(d > 0) || std::abs(d - depth) > 0.05 * depth) smooth = false;
      }
      if (!smooth) continue;
      ++counts->back_projected;
      const Eigen::Vector3d x = ref.BackProject(row, col, depth);
      const Eigen::Vector3d dx =
          ref.BackProject(row, col + step, neighbours[1]) - ref.BackProject(row, col - step, neighbours[0]);
      const Eigen::Vector3d dy =
          ref.BackProject(row + step, col, neighbours[3]) - ref.BackProject(row - step, col, neighbours[2]);
      Eigen::Vector3d normal = dx.cross(dy);
      const Eigen::Vector3d to_camera = (view.center - x).normalized();
      if (normal.norm() < 1e-12) continue;
      normal.normalize();
      if (normal.dot(to_camera) < 0) normal = -normal;

      double sigma = ref.Sigma(row, col);
      if (!(sigma > 0)) sigma = options.depth_tolerance * depth;
      double weight_sum = 1 / (sigma * sigma);
      Eigen::Vector3d weighted = x * weight_sum;
      int agree = 0, conflicts = 0;
      for (int j : candidates) {
        const ViewGeometry& other = views[j];
        int r, c;
        double z;
        if (!other.Project(x, &r, &c, &z)) continue;
        const double d = other.Depth(r, c);
        if (!(d > 0)) continue;
        double other_sigma = other.Sigma(r, c);
        if (!(other_sigma > 0)) other_sigma = options.depth_tolerance * d;
        const double tolerance =
            std::max(options.depth_tolerance * z,
                     options.sigma_tolerance * std::sqrt(sigma * sigma + other_sigma * other_sigma));
        if (std::abs(d - z) <= tolerance) {
          ++agree;
          // Average with the other view's own measurement of this surface point.
          const double w = 1 / (other_sigma * other_sigma);
          weighted += other.BackProject(r, c, d) * w;
          weight_sum += w;
        } else if (z < d - tolerance && IsTerrestrial(view.platform) &&
                   IsTerrestrial(other.view->platform)) {
          ++conflicts;  // x lies in the free space in front of what `other` measured
        }
      }
      if (agree < options.min_consistent_views) {
        ++counts->inconsistent;
        continue;
      }
      if (options.terrestrial_depth_conflict && IsTerrestrial(view.platform) &&
          conflicts >= options.min_conflicts_to_remove) {
        ++counts->conflict;
        continue;
      }
      if (options.aerial_normal_test && !IsTerrestrial(view.platform) &&
          normal.dot(to_camera) < cos_grazing) {
        ++counts->grazing;
        continue;
      }
      WorkPoint p;
      p.position = (weighted / weight_sum).cast<float>();
      p.normal = normal.cast<float>();
      p.to_camera = to_camera.cast<float>();
      const size_t pixel = static_cast<size_t>(row) * view.width + col;
      p.rgb = view.rgb.empty() ? std::array<uint8_t, 3>{128, 128, 128} : view.rgb[pixel];
      p.platform = view.platform;
      p.sigma_m = static_cast<float>(1 / std::sqrt(weight_sum));
      p.spacing_m = static_cast<float>(depth * step / view.fx);
      points.push_back(p);
    }
  }
  return points;
}

std::vector<Eigen::Vector3f> Positions(const std::vector<WorkPoint>& points) {
  std::vector<Eigen::Vector3f> positions(points.size());
  for (size_t i = 0; i < points.size(); ++i) positions[i] = points[i].position;
  return positions;
}

// The normal of the best-fit plane of `neighbours` and the RMS distance to it.
std::pair<Eigen::Vector3f, float> FitPlane(const std::vector<WorkPoint>& points,
                                           const std::vector<uint32_t>& neighbours) {
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (uint32_t n : neighbours) mean += points[n].position.cast<double>();
  mean /= std::max<size_t>(1, neighbours.size());
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
  for (uint32_t n : neighbours) {
    const Eigen::Vector3d d = points[n].position.cast<double>() - mean;
    covariance += d * d.transpose();
  }
  covariance /= std::max<size_t>(1, neighbours.size());
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver(covariance);
  return {solver.eigenvectors().col(0).cast<float>(),
          static_cast<float>(std::sqrt(std::max(0.0, solver.eigenvalues()(0))))};
}

template <typename Keep>
std::vector<WorkPoint> Filter(const std::vector<WorkPoint>& points, const Keep& keep) {
  std::vector<WorkPoint> kept;
  kept.reserve(points.size());
  for (size_t i = 0; i < points.size(); ++i) {
    if (keep(i)) kept.push_back(points[i]);
  }
  return kept;
}

// Step 3b, second half: aerial points whose normal disagrees with the local aerial surface.
std::vector<WorkPoint> AerialNormalTest(const FuseOptions& options,
                                        const std::vector<WorkPoint>& points, int64_t* removed) {
  std::vector<uint32_t> aerial;
  for (size_t i = 0; i < points.size(); ++i) {
    if (!IsTerrestrial(points[i].platform)) aerial.push_back(i);
  }
  std::vector<WorkPoint> aerial_points;
  for (uint32_t i : aerial) aerial_points.push_back(points[i]);
  if (aerial_points.size() < 4) return points;
  const std::vector<Eigen::Vector3f> positions = Positions(aerial_points);
  const PointIndex index(positions);
  const float cos_max = static_cast<float>(std::cos(options.max_normal_deviation_deg * kPi / 180));
  std::vector<char> keep(points.size(), 1);
  tbb::parallel_for(size_t{0}, aerial.size(), [&](size_t a) {
    std::vector<uint32_t> neighbours;
    std::vector<float> distances;
    index.Knn(positions[a], options.normal_neighbors, &neighbours, &distances);
    if (neighbours.size() < 4) return;
    const Eigen::Vector3f normal = FitPlane(aerial_points, neighbours).first;
    if (std::abs(normal.dot(aerial_points[a].normal)) < cos_max) keep[aerial[a]] = 0;
  });
  *removed = std::count(keep.begin(), keep.end(), 0);
  return Filter(points, [&](size_t i) { return keep[i] != 0; });
}

// A grid cell, plus a group that keeps points apart within one cell (platform and normal
// orientation when merging; 0 when every point of the cell counts together).
struct CellKey {
  int64_t x, y, z;
  int group;
  bool operator==(const CellKey& o) const {
    return x == o.x && y == o.y && z == o.z && group == o.group;
  }
};
struct CellKeyHash {
  size_t operator()(const CellKey& k) const {
    return static_cast<size_t>(k.x * 73856093) ^ static_cast<size_t>(k.y * 19349663) ^
           static_cast<size_t>(k.z * 83492791) ^ static_cast<size_t>(k.group * 2654435761u);
  }
};
CellKey KeyOf(const Eigen::Vector3f& p, double cell, int group) {
  return {static_cast<int64_t>(std::floor(p.x() / cell)),
          static_cast<int64_t>(std::floor(p.y() / cell)),
          static_cast<int64_t>(std::floor(p.z() / cell)), group};
}

// Step 4: points of one platform in one cell of the platform's spacing become one point, the
// σ-weighted mean (normals summed, so opposite sides of a thin wall are not mixed: cells with
// opposed normals are split by the sign of the normal's dominant axis).
std::vector<WorkPoint> MergePerPlatform(const std::vector<WorkPoint>& points,
                                        const std::array<double, 3>& cell, int64_t* merged) {
  struct Accumulator {
    Eigen::Vector3d position = Eigen::Vector3d::Zero();
    Eigen::Vector3f normal = Eigen::Vector3f::Zero(), to_camera = Eigen::Vector3f::Zero();
    Eigen::Vector3d rgb = Eigen::Vector3d::Zero();
    double weight = 0;
    float spacing = 0;
    int count = 0;
    api::Platform platform = api::Platform::kAerial;
  };
  std::unordered_map<CellKey, Accumulator, CellKeyHash> cells;
  cells.reserve(points.size() / 2);
  for (const WorkPoint& p : points) {
    const int platform = static_cast<int>(p.platform);
    int side = 0;
    p.normal.cwiseAbs().maxCoeff(&side);
    const int orientation = platform * 8 + side * 2 + (p.normal[side] < 0 ? 1 : 0);
    Accumulator& a = cells[KeyOf(p.position, cell[platform], orientation)];
    const double w = 1.0 / (static_cast<double>(p.sigma_m) * p.sigma_m + 1e-12);
    a.position += p.position.cast<double>() * w;
    a.weight += w;
    a.normal += p.normal;
    a.to_camera += p.to_camera;
    a.rgb += Eigen::Vector3d(p.rgb[0], p.rgb[1], p.rgb[2]);
    a.spacing = std::max(a.spacing, p.spacing_m);
    a.platform = p.platform;
    ++a.count;
  }
  std::vector<WorkPoint> result;
  result.reserve(cells.size());
  for (const auto& [key, a] : cells) {
    WorkPoint p;
    p.position = (a.position / a.weight).cast<float>();
    p.normal = a.normal.normalized();
    p.to_camera = a.to_camera.normalized();
    const Eigen::Vector3d rgb = a.rgb / a.count;
    p.rgb = {static_cast<uint8_t>(std::lround(rgb[0])), static_cast<uint8_t>(std::lround(rgb[1])),
             static_cast<uint8_t>(std::lround(rgb[2]))};
    p.platform = a.platform;
    p.sigma_m = static_cast<float>(1 / std::sqrt(a.weight));
    p.spacing_m = a.spacing;
    result.push_back(p);
  }
  *merged = static_cast<int64_t>(points.size() - result.size());
  return result;
}

// Step 5: in a cell covered by aerial and terrestrial points, keep the group whose points are
// more accurate (median σ) and lie on a smoother surface (RMS off the cell's best plane).
std::vector<WorkPoint> RemoveRedundant(const std::vector<WorkPoint>& points, double cell,
                                       int64_t* removed_aerial, int64_t* removed_terrestrial) {
  std::unordered_map<CellKey, std::array<std::vector<uint32_t>, 2>, CellKeyHash> cells;
  for (size_t i = 0; i < points.size(); ++i) {
    cells[KeyOf(points[i].position, cell, 0)][IsTerrestrial(points[i].platform) ? 1 : 0]
        .push_back(i);
  }
  std::vector<char> keep(points.size(), 1);
  const auto score = [&](const std::vector<uint32_t>& group) {
    std::vector<float> sigmas;
    for (uint32_t i : group) sigmas.push_back(points[i].sigma_m);
    std::nth_element(sigmas.begin(), sigmas.begin() + sigmas.size() / 2, sigmas.end());
    const float roughness = group.size() >= 4 ? FitPlane(points, group).second : sigmas[sigmas.size() / 2];
    return std::hypot(sigmas[sigmas.size() / 2], roughness);
  };
  for (const auto& [key, groups] : cells) {
    if (groups[0].empty() || groups[1].empty()) continue;
    const int loser = score(groups[0]) <= score(groups[1]) ? 1 : 0;
    for (uint32_t i : groups[loser]) keep[i] = 0;
    (loser == 0 ? *removed_aerial : *removed_terrestrial) += groups[loser].size();
  }
  return Filter(points, [&](size_t i) { return keep[i] != 0; });
}

// Step 6: a point whose mean distance to its k nearest neighbours, in units of its own sampling
// spacing, is far above the cloud's (mean + ratio · std) is an outlier. Normalising by the
// spacing keeps sparse aerial points and dense close-range points on one scale.
std::vector<WorkPoint> RemoveOutliers(const FuseOptions& options,
                                      const std::vector<WorkPoint>& points, int64_t* removed) {
  if (points.size() <= static_cast<size_t>(options.outlier_neighbors)) return points;
  const std::vector<Eigen::Vector3f> positions = Positions(points);
  const PointIndex index(positions);
  std::vector<double> score(points.size(), 0);
  tbb::parallel_for(size_t{0}, points.size(), [&](size_t i) {
    std::vector<uint32_t> neighbours;
    std::vector<float> distances;
    index.Knn(positions[i], options.outlier_neighbors + 1, &neighbours, &distances);
    double sum = 0;
    for (size_t k = 1; k < distances.size(); ++k) sum += std::sqrt(distances[k]);
    score[i] = sum / std::max<size_t>(1, distances.size() - 1) /
               std::max(1e-6f, points[i].spacing_m);
  });
  const double mean = std::accumulate(score.begin(), score.end(), 0.0) / score.size();
  double variance = 0;
  for (double s : score) variance += (s - mean) * (s - mean);
  const double limit = mean + options.outlier_std_ratio * std::sqrt(variance / score.size());
  std::vector<WorkPoint> kept = Filter(points, [&](size_t i) { return score[i] <= limit; });
  *removed = static_cast<int64_t>(points.size() - kept.size());
  return kept;
}

// Step 7: PCA normals over the final cloud, oriented towards the measuring cameras.
void EstimateNormals(const FuseOptions& options, std::vector<WorkPoint>* points) {
  if (points->size() < 4) return;
  const std::vector<Eigen::Vector3f> positions = Positions(*points);
  const PointIndex index(positions);
  std::vector<Eigen::Vector3f> normals(points->size());
  tbb::parallel_for(size_t{0}, points->size(), [&](size_t i) {
    std::vector<uint32_t> neighbours;
    std::vector<float> distances;
    index.Knn(positions[i], options.normal_neighbors, &neighbours, &distances);
    Eigen::Vector3f normal = (*points)[i].normal;
    if (neighbours.size() >= 4) normal = FitPlane(*points, neighbours).first;
    if (normal.dot((*points)[i].to_camera) < 0) normal = -normal;
    normals[i] = normal;
  });
  for (size_t i = 0; i < points->size(); ++i) (*points)[i].normal = normals[i];
}

double MedianSpacing(const std::vector<WorkPoint>& points, api::Platform platform) {
  std::vector<float> spacing;
  for (const WorkPoint& p : points) {
    if (p.platform == platform) spacing.push_back(p.spacing_m);
  }
  if (spacing.empty()) return 0;
  std::nth_element(spacing.begin(), spacing.begin() + spacing.size() / 2, spacing.end());
  return spacing[spacing.size() / 2];
}

}  // namespace

absl::Status FuseOptions::Check() const {
  const auto bad = [](const char* field, const char* rule) {
    return absl::InvalidArgumentError(absl::StrCat("fuse option ", field, " ", rule));
  };
  if (pixel_step < 1 || pixel_step > 64) return bad("pixel_step", "must be in 1..64");
  if (min_consistent_views < 0) return bad("min_consistent_views", "must be ≥ 0");
  if (!(depth_tolerance > 0 && depth_tolerance < 1)) return bad("depth_tolerance", "must be in (0, 1)");
  if (!(sigma_tolerance >= 0)) return bad("sigma_tolerance", "must be ≥ 0");
  if (max_candidate_views < 1) return bad("max_candidate_views", "must be ≥ 1");
  if (min_conflicts_to_remove < 1) return bad("min_conflicts_to_remove", "must be ≥ 1");
  if (!(max_grazing_angle_deg > 0 && max_grazing_angle_deg <= 90)) {
    return bad("max_grazing_angle_deg", "must be in (0, 90]");
  }
  if (!(max_normal_deviation_deg > 0 && max_normal_deviation_deg <= 90)) {
    return bad("max_normal_deviation_deg", "must be in (0, 90]");
  }
  if (!(merge_spacing_factor >= 0)) return bad("merge_spacing_factor", "must be ≥ 0");
  if (!(redundancy_cell_m >= 0)) return bad("redundancy_cell_m", "must be ≥ 0");
  if (outlier_neighbors < 0) return bad("outlier_neighbors", "must be ≥ 0 (0 = no outlier removal)");
  if (!(outlier_std_ratio > 0)) return bad("outlier_std_ratio", "must be > 0");
  if (normal_neighbors < 3) return bad("normal_neighbors", "must be ≥ 3");
  if (max_parallel < 0) return bad("max_parallel", "must be ≥ 0");
  return absl::OkStatus();
}

nlohmann::json FuseSummary::ToJson() const {
  return {{"views", views},
          {"back_projected", back_projected},
          {"removed",
           {{"inconsistent", removed_inconsistent},
            {"terrestrial_depth_conflict", removed_depth_conflict},
            {"aerial_grazing_angle", removed_aerial_grazing},
            {"aerial_normal_deviation", removed_aerial_normal},
            {"redundant_aerial", removed_redundant_aerial},
            {"redundant_terrestrial", removed_redundant_terrestrial},
            {"statistical_outliers", removed_outliers}}},
          {"merged", merged},
          {"points", points},
          {"points_per_platform",
           {{"aerial", points_per_platform[0]},
            {"mms", points_per_platform[1]},
            {"backpack", points_per_platform[2]}}},
          {"spacing_m",
           {{"aerial", spacing_m[0]}, {"mms", spacing_m[1]}, {"backpack", spacing_m[2]}}},
          {"seconds", seconds}};
}

absl::StatusOr<FuseSummary> RunFuse(const FuseOptions& options, const FuseInputs& inputs,
                                    Progress& progress, DenseCloud* cloud) {
  if (absl::Status s = options.Check(); !s.ok()) return s;
  for (const FuseView& view : inputs.views) {
    if (absl::Status s = CheckView(view); !s.ok()) return s;
  }
  const auto start = std::chrono::steady_clock::now();
  std::optional<tbb::global_control> threads;
  if (options.max_parallel > 0) {
    threads.emplace(tbb::global_control::max_allowed_parallelism, options.max_parallel);
  }
  FuseSummary summary;
  summary.views = static_cast<int>(inputs.views.size());

  std::vector<ViewGeometry> views;
  for (const FuseView& view : inputs.views) {
    ViewGeometry g{&view, view.world_from_cam.transpose(), view.center};
    g.look_at = view.center + view.world_from_cam.col(2) * MedianDepth(view);
    views.push_back(g);
  }

  // Steps 1–3a, one view at a time in parallel.
  progress.Report(0.0, "back-projecting and checking depth maps");
  std::vector<std::vector<WorkPoint>> per_view(views.size());
  std::vector<ViewCounts> counts(views.size());
  std::atomic<int> done{0};
  std::mutex progress_mutex;
  tbb::parallel_for(size_t{0}, views.size(), [&](size_t i) {
    per_view[i] = FuseOneView(options, views, static_cast<int>(i), &counts[i]);
    const int finished = ++done;
    std::lock_guard<std::mutex> lock(progress_mutex);
    progress.Report(0.7 * finished / views.size(),
                    absl::StrCat("depth map ", finished, " of ", views.size()));
  });
  std::vector<WorkPoint> points;
  for (size_t i = 0; i < views.size(); ++i) {
    summary.back_projected += counts[i].back_projected;
    summary.removed_inconsistent += counts[i].inconsistent;
    summary.removed_depth_conflict += counts[i].conflict;
    summary.removed_aerial_grazing += counts[i].grazing;
    points.insert(points.end(), per_view[i].begin(), per_view[i].end());
    std::vector<WorkPoint>().swap(per_view[i]);
  }

  progress.Report(0.78, "merging points per platform");
  for (api::Platform platform : {api::Platform::kAerial, api::Platform::kMms, api::Platform::kBackpack}) {
    summary.spacing_m[static_cast<int>(platform)] = MedianSpacing(points, platform);
  }
  if (options.merge_spacing_factor > 0) {
    std::array<double, 3> cell;
    for (int k = 0; k < 3; ++k) {
      cell[k] = std::max(1e-4, options.merge_spacing_factor * summary.spacing_m[k]);
    }
    points = MergePerPlatform(points, cell, &summary.merged);
  }
  // After the merge, so that the k neighbours span several spacings rather than the repeated
  // measurements of one spot, whose plane is noise.
  progress.Report(0.82, "aerial normal test");
  if (options.aerial_normal_test) {
    points = AerialNormalTest(options, points, &summary.removed_aerial_normal);
  }
  progress.Report(0.84, "removing redundant points");
  if (options.remove_redundant && summary.spacing_m[0] > 0) {
    const double cell = options.redundancy_cell_m > 0 ? options.redundancy_cell_m
                                                      : 4 * summary.spacing_m[0];
    points = RemoveRedundant(points, cell, &summary.removed_redundant_aerial,
                             &summary.removed_redundant_terrestrial);
  }
  progress.Report(0.9, "statistical outlier removal");
  if (options.outlier_neighbors > 0) {
    points = RemoveOutliers(options, points, &summary.removed_outliers);
  }
  progress.Report(0.95, "estimating normals");
  EstimateNormals(options, &points);

  DenseCloud result;
  result.points.reserve(points.size());
  for (const WorkPoint& p : points) {
    result.points.push_back({p.position, p.normal, p.rgb, p.platform, p.sigma_m});
    ++summary.points_per_platform[static_cast<int>(p.platform)];
  }
  summary.points = static_cast<int64_t>(result.points.size());
  if (!inputs.output_file.empty()) {
    if (absl::Status s = WriteCloudPly(inputs.output_file, result); !s.ok()) return s;
  }
  if (cloud != nullptr) *cloud = std::move(result);
  summary.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  progress.Report(1.0, absl::StrCat("fused ", summary.points, " points"));
  return summary;
}

}  // namespace citymesh::dense
