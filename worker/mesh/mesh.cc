#include "worker/mesh/mesh.h"

#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <memory>
#include <numeric>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "worker/mesh/poisson.h"

namespace citymesh::mesh {
namespace {

using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

absl::Status FieldError(std::string_view field, std::string_view rule, double value) {
  return absl::InvalidArgumentError(
      absl::StrCat("MeshOptions.", std::string(field), " ", std::string(rule), ", got ", value));
}

// A kd-tree over the cloud (PCL's FLANN wrapper, compiled into libpcl_kdtree). Queries on a built
// tree only read it, which PCL's own OpenMP filters rely on too, so TBB threads share it.
class PointIndex {
 public:
  explicit PointIndex(const std::vector<Eigen::Vector3f>& positions)
      : cloud_(new pcl::PointCloud<pcl::PointXYZ>) {
    cloud_->resize(positions.size());
    for (size_t i = 0; i < positions.size(); ++i) {
      (*cloud_)[i] = pcl::PointXYZ(positions[i].x(), positions[i].y(), positions[i].z());
    }
    tree_.setSortedResults(true);
    tree_.setInputCloud(cloud_);
  }
  size_t size() const { return cloud_->size(); }
  // Squared distances, nearest first.
  int Nearest(const Eigen::Vector3f& p, int k, pcl::Indices& ids, std::vector<float>& sq) const {
    return tree_.nearestKSearch(pcl::PointXYZ(p.x(), p.y(), p.z()), k, ids, sq);
  }

 private:
  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud_;
  pcl::KdTreeFLANN<pcl::PointXYZ> tree_;
};

// Mean distance to the k nearest other points, per point.
std::vector<float> LocalSpacing(const PointIndex& index,
                                const std::vector<Eigen::Vector3f>& positions, int k) {
  std::vector<float> spacing(positions.size(), 0.f);
  const int query_k = std::min<int>(k + 1, static_cast<int>(positions.size()));
  tbb::parallel_for(tbb::blocked_range<size_t>(0, positions.size(), 1024),
                    [&](const tbb::blocked_range<size_t>& range) {
                      pcl::Indices ids;
                      std::vector<float> sq;
                      for (size_t i = range.begin(); i != range.end(); ++i) {
                        const int found = index.Nearest(positions[i], query_k, ids, sq);
                        double sum = 0;
                        for (int j = 1; j < found; ++j) sum += std::sqrt(sq[j]);
                        spacing[i] = found > 1 ? static_cast<float>(sum / (found - 1)) : 0.f;
                      }
                    });
  return spacing;
}

double Median(std::vector<float> values) {
  if (values.empty()) return 0;
  const auto mid = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  std::nth_element(values.begin(), mid, values.end());
  return *mid;
}

double Area(const dense::TriangleMesh& mesh) {
  double area = 0;
  for (const auto& f : mesh.faces) {
    const Eigen::Vector3d& a = mesh.vertices[f[0]];
    area += 0.5 * (mesh.vertices[f[1]] - a).cross(mesh.vertices[f[2]] - a).norm();
  }
  return area;
}

struct TrimCounts {
  int64_t by_distance = 0, by_support = 0, by_component = 0;
};

// The support rules (MeshOptions, "Trimming"), then the component rule.
TrimCounts Trim(const PointIndex& index, const std::vector<float>& spacing,
                const MeshOptions& options, dense::TriangleMesh& mesh) {
  enum Verdict : uint8_t { kKeep, kFar, kUnsupported };
  std::vector<uint8_t> verdict(mesh.faces.size(), kKeep);
  const int k = std::min<int>(options.trim_support_points, static_cast<int>(index.size()));
  tbb::parallel_for(
      tbb::blocked_range<size_t>(0, mesh.faces.size(), 1024),
      [&](const tbb::blocked_range<size_t>& range) {
        pcl::Indices ids;
        std::vector<float> sq;
        for (size_t f = range.begin(); f != range.end(); ++f) {
          const auto& face = mesh.faces[f];
          const Eigen::Vector3d centroid =
              (mesh.vertices[face[0]] + mesh.vertices[face[1]] + mesh.vertices[face[2]]) / 3.0;
          const int found = index.Nearest(centroid.cast<float>(), k, ids, sq);
          if (found < 1) {
            verdict[f] = kFar;
            continue;
          }
          const double limit = options.trim_distance_factor * spacing[ids[0]];
          const double limit_sq = limit * limit;
          if (sq[0] > limit_sq) {
            verdict[f] = kFar;
          } else if (found < options.trim_support_points || sq[found - 1] > limit_sq) {
            verdict[f] = kUnsupported;
          }
        }
      });
  TrimCounts counts;
  std::vector<std::array<uint32_t, 3>> kept;
  kept.reserve(mesh.faces.size());
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    if (verdict[f] == kFar) {
      ++counts.by_distance;
    } else if (verdict[f] == kUnsupported) {
      ++counts.by_support;
    } else {
      kept.push_back(mesh.faces[f]);
    }
  }
  mesh.faces = std::move(kept);

  int component_count = 0;
  const std::vector<int> component = FaceComponents(mesh, &component_count);
  std::vector<int64_t> faces_in(component_count, 0);
  for (int c : component) ++faces_in[c];
  kept.clear();
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    if (faces_in[component[f]] >= options.min_component_faces) {
      kept.push_back(mesh.faces[f]);
    } else {
      ++counts.by_component;
    }
  }
  mesh.faces = std::move(kept);
  CompactVertices(mesh);
  return counts;
}

// Points (and their normals) of one tile, with or without its overlap band.
struct TilePoints {
  std::vector<Eigen::Vector3f> positions, normals;
};

TilePoints GatherTile(const std::vector<Eigen::Vector3f>& positions,
                      const std::vector<Eigen::Vector3f>& normals, const TileBox& tile,
                      double margin) {
  TilePoints out;
  for (size_t i = 0; i < positions.size(); ++i) {
    if (margin > 0 ? tile.ContainsWithin(positions[i], margin) : tile.Contains(positions[i])) {
      out.positions.push_back(positions[i]);
      out.normals.push_back(normals[i]);
    }
  }
  return out;
}

// A mesh file written tile by tile (dense::MeshPlyStreamWriter), with the area of what it got.
struct MeshOutput {
  explicit MeshOutput(const std::filesystem::path& path) : writer(path) {}
  absl::Status Append(const dense::TriangleMesh& part) {
    area_m2 += Area(part);
    return writer.Append(part);
  }
  dense::MeshPlyStreamWriter writer;
  double area_m2 = 0;
  double seconds = 0;
};

// One tile's levels of detail, each from the one before (cheaper, and the levels nest).
absl::Status SimplifyTile(const dense::TriangleMesh& tile_mesh, const TileBox& tile,
                          const MeshOptions& options,
                          std::vector<std::unique_ptr<MeshOutput>>& lods) {
  const std::vector<SeamPlane> seams = SeamPlanesOf(tile);
  const dense::TriangleMesh* source = &tile_mesh;
  dense::TriangleMesh previous;
  for (size_t i = 0; i < options.lod_face_fractions.size(); ++i) {
    const Clock::time_point start = Clock::now();
    const int64_t target = std::max<int64_t>(
        1, std::llround(options.lod_face_fractions[i] * static_cast<double>(tile_mesh.faces.size())));
    auto simplified = SimplifyMesh(*source, target, seams);
    if (!simplified.ok()) return simplified.status();
    if (absl::Status s = lods[i]->Append(*simplified); !s.ok()) return s;
    lods[i]->seconds += SecondsSince(start);
    previous = std::move(*simplified);
    source = &previous;
  }
  return absl::OkStatus();
}

absl::StatusOr<MeshSummary> RunMeshUnguarded(const MeshOptions& options, const MeshInputs& inputs,
                                             Progress& progress) {
  const Clock::time_point start = Clock::now();
  MeshSummary summary;

  // --- Read ---
  progress.Report(0.0, "reading the fused cloud");
  std::error_code ec;
  if (!std::filesystem::is_regular_file(inputs.cloud_file, ec)) {
    return absl::NotFoundError(
        absl::StrCat("mesh: cloud file ", inputs.cloud_file.string(), " does not exist"));
  }
  auto cloud = dense::ReadCloudPly(inputs.cloud_file);
  if (!cloud.ok()) {
    return absl::FailedPreconditionError(
        absl::StrCat("mesh: cannot read the cloud: ", cloud.status().message()));
  }
  summary.input_points = static_cast<int64_t>(cloud->points.size());
  std::vector<Eigen::Vector3f> positions, normals;
  positions.reserve(cloud->points.size());
  normals.reserve(cloud->points.size());
  for (const auto& p : cloud->points) {
    const float length = p.normal.norm();
    if (!p.position.allFinite() || !std::isfinite(length) || length < 1e-6f) {
      ++summary.points_without_normal;
      continue;
    }
    positions.push_back(p.position);
    normals.push_back(p.normal / length);
  }
  cloud->points.clear();
  cloud->points.shrink_to_fit();
  // Fewer points than this cannot describe a surface Poisson could fit.
  constexpr size_t kMinPoints = 16;
  if (positions.size() < kMinPoints) {
    return absl::FailedPreconditionError(absl::StrCat(
        "mesh: ", inputs.cloud_file.string(), " has ", positions.size(), " points with a normal (",
        summary.input_points, " in all); Poisson needs at least ", kMinPoints,
        " points with oriented normals"));
  }
  summary.seconds_read = SecondsSince(start);

  // --- Tiles and the spacing of the points (one kd-tree per tile) ---
  progress.Report(0.05, "measuring the point spacing");
  Clock::time_point step = Clock::now();
  const std::vector<TileBox> tiles =
      PlanTiles(positions, {.tile_size_m = options.tile_size_m,
                            .max_points = options.max_tile_points,
                            .min_tile_m = 4.0});
  const bool tiled = tiles.size() > 1;
  // One tile: its index and spacing are the whole cloud's, made once.
  std::unique_ptr<PointIndex> whole_index;
  std::vector<float> whole_spacing;
  if (tiled) {
    std::vector<float> all_spacing;
    all_spacing.reserve(positions.size());
    for (const TileBox& tile : tiles) {
      const TilePoints core = GatherTile(positions, normals, tile, 0);
      if (core.positions.empty()) continue;
      const PointIndex index(core.positions);
      const std::vector<float> spacing =
          LocalSpacing(index, core.positions, options.spacing_neighbors);
      all_spacing.insert(all_spacing.end(), spacing.begin(), spacing.end());
    }
    summary.median_spacing_m = Median(std::move(all_spacing));
  } else {
    whole_index = std::make_unique<PointIndex>(positions);
    whole_spacing = LocalSpacing(*whole_index, positions, options.spacing_neighbors);
    summary.median_spacing_m = Median(whole_spacing);
  }
  if (!(summary.median_spacing_m > 0)) {
    return absl::FailedPreconditionError(
        "mesh: the points of the cloud coincide (median spacing 0); nothing to mesh");
  }
  const float spacing_cap =
      static_cast<float>(options.max_spacing_ratio * summary.median_spacing_m);
  summary.tile_overlap_m =
      !tiled ? 0
             : (options.tile_overlap_m > 0 ? options.tile_overlap_m
                                           : options.tile_overlap_spacings * summary.median_spacing_m);
  // The finest Poisson cell the tiles share (see below): the whole cloud's without max_depth.
  double cell_target_m = 0;
  if (tiled) {
    Eigen::Vector3f lo = positions[0], hi = positions[0];
    for (const auto& p : positions) {
      lo = lo.cwiseMin(p);
      hi = hi.cwiseMax(p);
    }
    MeshOptions uncapped = options;
    uncapped.max_depth = 30;
    const double extent = (hi - lo).maxCoeff();
    cell_target_m =
        1.1 * extent / std::ldexp(1.0, ChoosePoissonDepth(extent, summary.median_spacing_m, uncapped));
  }
  summary.seconds_spacing = SecondsSince(step);

  // --- Per tile: Poisson, trim, cut, levels of detail; each tile's pieces go to the files ---
  std::filesystem::create_directories(inputs.output_dir, ec);
  if (ec) {
    return absl::FailedPreconditionError(
        absl::StrCat("mesh: cannot create ", inputs.output_dir.string(), ": ", ec.message()));
  }
  MeshOutput mesh(inputs.output_dir / "mesh.ply");
  std::vector<std::unique_ptr<MeshOutput>> lods;
  for (size_t i = 0; i < options.lod_face_fractions.size(); ++i) {
    lods.push_back(std::make_unique<MeshOutput>(inputs.output_dir /
                                                absl::StrCat("mesh_lod", i + 1, ".ply")));
  }
  for (size_t t = 0; t < tiles.size(); ++t) {
    const Clock::time_point tile_start = Clock::now();
    const TileBox& box = tiles[t];
    const auto tile_progress = [&](double within, const std::string& message) {
      progress.Report(0.1 + 0.85 * (static_cast<double>(t) + within) /
                                static_cast<double>(tiles.size()),
                      tiled ? absl::StrCat("tile ", t + 1, "/", tiles.size(), ": ", message)
                            : message);
    };
    MeshTileSummary tile_summary{.box = box};
    TilePoints band = tiled ? GatherTile(positions, normals, box, summary.tile_overlap_m)
                            : TilePoints{};
    const std::vector<Eigen::Vector3f>& tile_positions = tiled ? band.positions : positions;
    const std::vector<Eigen::Vector3f>& tile_normals = tiled ? band.normals : normals;
    tile_summary.meshed_points = static_cast<int64_t>(tile_positions.size());
    for (const auto& p : tile_positions) tile_summary.points += box.Contains(p) ? 1 : 0;
    if (tile_positions.size() < kMinPoints) {
      summary.tiles.push_back(tile_summary);  // too few to mesh: left empty
      continue;
    }

    step = Clock::now();
    std::unique_ptr<PointIndex> tile_index =
        tiled ? std::make_unique<PointIndex>(tile_positions) : std::move(whole_index);
    const PointIndex& index = *tile_index;
    std::vector<float> spacing =
        tiled ? LocalSpacing(index, tile_positions, options.spacing_neighbors)
              : std::move(whole_spacing);
    for (float& s : spacing) s = std::min(s, spacing_cap);
    Eigen::Vector3f lo = tile_positions[0], hi = tile_positions[0];
    for (const auto& p : tile_positions) {
      lo = lo.cwiseMin(p);
      hi = hi.cwiseMax(p);
    }
    const double tile_extent = std::max<double>((hi - lo).maxCoeff(), 1e-6);
    double poisson_scale = 1.1;
    if (!tiled || options.depth > 0) {
      tile_summary.poisson_depth =
          options.depth > 0 ? options.depth
                            : ChoosePoissonDepth(tile_extent, summary.median_spacing_m, options);
    } else {
      // Every tile gets the same finest cell, the one the whole cloud would get without the
      // depth cap: the smallest depth whose cell fits with Poisson's 1.1 margin, and the cube
      // grown (scale 1.1–2.2) so the cell is exactly that. (Each tile's own depth rounds its
      // cell anywhere between ½ and 1 × the target, so neighbouring tiles would differ.)
      const int depth = static_cast<int>(std::ceil(std::log2(1.1 * tile_extent / cell_target_m)));
      tile_summary.poisson_depth = std::clamp(depth, options.min_depth, options.max_depth);
      poisson_scale = std::max(1.1, std::ldexp(cell_target_m, tile_summary.poisson_depth) /
                                        tile_extent);
    }
    tile_summary.cell_m = poisson_scale * tile_extent / std::ldexp(1.0, tile_summary.poisson_depth);
    summary.poisson_depth = std::max(summary.poisson_depth, tile_summary.poisson_depth);
    summary.seconds_spacing += SecondsSince(step);

    tile_progress(0.0, absl::StrCat("Poisson reconstruction of ", tile_positions.size(),
                                    " points at depth ", tile_summary.poisson_depth));
    step = Clock::now();
    internal::PoissonParameters parameters;
    parameters.depth = tile_summary.poisson_depth;
    parameters.scale = poisson_scale;
    parameters.point_weight = options.point_weight;
    parameters.samples_per_node = options.samples_per_node;
    parameters.threads = options.threads;
    auto poisson = internal::ReconstructPoisson(tile_positions, tile_normals, parameters);
    if (!poisson.ok()) return poisson.status();
    dense::TriangleMesh tile_mesh = std::move(poisson->mesh);
    summary.poisson_messages += poisson->messages;
    tile_summary.poisson_faces = static_cast<int64_t>(tile_mesh.faces.size());
    summary.poisson_faces += tile_summary.poisson_faces;
    summary.poisson_vertices += static_cast<int64_t>(tile_mesh.vertices.size());
    summary.seconds_poisson += SecondsSince(step);

    step = Clock::now();
    if (options.trim) {
      tile_progress(0.6, "trimming surface without point support");
      const TrimCounts counts = Trim(index, spacing, options, tile_mesh);
      summary.faces_removed_by_distance += counts.by_distance;
      summary.faces_removed_by_support += counts.by_support;
      summary.faces_removed_by_component += counts.by_component;
    }
    if (tiled) summary.faces_removed_by_tile_cut += ClipMeshToTile(tile_mesh, box);
    summary.seconds_trim += SecondsSince(step);
    tile_summary.faces = static_cast<int64_t>(tile_mesh.faces.size());

    if (!tile_mesh.faces.empty()) {
      step = Clock::now();
      tile_progress(0.75, "simplifying to the levels of detail");
      if (absl::Status s = SimplifyTile(tile_mesh, box, options, lods); !s.ok()) return s;
      summary.seconds_simplify += SecondsSince(step);
      step = Clock::now();
      // Tiles share no vertices, so the pieces of the whole are the tiles' pieces.
      int pieces = 0;
      FaceComponents(tile_mesh, &pieces);
      summary.components += pieces;
      if (absl::Status s = mesh.Append(tile_mesh); !s.ok()) return s;
      summary.seconds_write += SecondsSince(step);
    }
    tile_summary.seconds = SecondsSince(tile_start);
    summary.tiles.push_back(tile_summary);
  }
  if (mesh.writer.faces() == 0) {
    return absl::FailedPreconditionError(absl::StrCat(
        "mesh: trimming removed all ", summary.poisson_faces,
        " Poisson faces; the cloud has no surface dense enough (median spacing ",
        summary.median_spacing_m, " m); raise trim_distance_factor or lower min_component_faces"));
  }
  summary.faces = mesh.writer.faces();
  summary.vertices = mesh.writer.vertices();
  summary.area_m2 = mesh.area_m2;

  // --- Write: the headers, and the pieces joined under them ---
  step = Clock::now();
  progress.Report(0.95, "writing mesh.ply and its levels of detail");
  const std::string tiles_note =
      tiled ? absl::StrCat(", ", tiles.size(), " tiles cut along their edges") : std::string();
  std::vector<std::string> comments = cloud->comments;
  comments.push_back(absl::StrCat("citymesh mesh: screened Poisson depth ", summary.poisson_depth,
                                  ", trimmed", tiles_note));
  if (absl::Status s = mesh.writer.Finish(comments); !s.ok()) return s;
  for (size_t i = 0; i < lods.size(); ++i) {
    MeshLodSummary lod;
    lod.file = absl::StrCat("mesh_lod", i + 1, ".ply");
    lod.face_fraction = options.lod_face_fractions[i];
    comments = cloud->comments;
    comments.push_back(absl::StrCat("citymesh mesh level of detail ", i + 1, ": ",
                                    lod.face_fraction, " of faces", tiles_note));
    if (absl::Status s = lods[i]->writer.Finish(comments); !s.ok()) return s;
    lod.faces = lods[i]->writer.faces();
    lod.vertices = lods[i]->writer.vertices();
    lod.area_m2 = lods[i]->area_m2;
    lod.seconds = lods[i]->seconds;
    summary.lods.push_back(lod);
  }
  summary.seconds_write += SecondsSince(step);
  summary.seconds_total = SecondsSince(start);
  progress.Report(
      1.0, absl::StrCat("mesh: ", summary.faces, " faces, ", summary.components, " components",
                        tiled ? absl::StrCat(", ", tiles.size(), " tiles") : std::string()));
  return summary;
}

}  // namespace

absl::Status MeshOptions::Check() const {
  if (depth < 0 || depth > 16) return FieldError("depth", "must be 0 (auto) or in 1..16", depth);
  if (min_depth < 1 || min_depth > 16)
    return FieldError("min_depth", "must be in 1..16", min_depth);
  if (max_depth < min_depth || max_depth > 16) {
    return FieldError("max_depth", "must be in min_depth..16", max_depth);
  }
  if (!(cell_spacing_ratio > 0) || !std::isfinite(cell_spacing_ratio)) {
    return FieldError("cell_spacing_ratio", "must be positive", cell_spacing_ratio);
  }
  if (!(point_weight >= 0) || !std::isfinite(point_weight)) {
    return FieldError("point_weight", "must be non-negative", point_weight);
  }
  if (!(samples_per_node >= 1) || !std::isfinite(samples_per_node)) {
    return FieldError("samples_per_node", "must be at least 1", samples_per_node);
  }
  if (threads < 0) return FieldError("threads", "must be 0 (all cores) or positive", threads);
  if (spacing_neighbors < 1) {
    return FieldError("spacing_neighbors", "must be at least 1", spacing_neighbors);
  }
  if (!(max_spacing_ratio >= 1) || !std::isfinite(max_spacing_ratio)) {
    return FieldError("max_spacing_ratio", "must be at least 1", max_spacing_ratio);
  }
  if (!(trim_distance_factor > 0) || !std::isfinite(trim_distance_factor)) {
    return FieldError("trim_distance_factor", "must be positive", trim_distance_factor);
  }
  if (trim_support_points < 1) {
    return FieldError("trim_support_points", "must be at least 1", trim_support_points);
  }
  if (max_tile_points < 1000) {
    return FieldError("max_tile_points", "must be at least 1000",
                      static_cast<double>(max_tile_points));
  }
  if (!(tile_size_m >= 0) || !std::isfinite(tile_size_m)) {
    return FieldError("tile_size_m", "must be 0 (adaptive) or positive", tile_size_m);
  }
  if (!(tile_overlap_m >= 0) || !std::isfinite(tile_overlap_m)) {
    return FieldError("tile_overlap_m", "must be 0 (from the spacing) or positive", tile_overlap_m);
  }
  if (!(tile_overlap_spacings > 0) || !std::isfinite(tile_overlap_spacings)) {
    return FieldError("tile_overlap_spacings", "must be positive", tile_overlap_spacings);
  }
  if (min_component_faces < 0) {
    return FieldError("min_component_faces", "must be non-negative", min_component_faces);
  }
  for (size_t i = 0; i < lod_face_fractions.size(); ++i) {
    const double f = lod_face_fractions[i];
    if (!(f > 0 && f < 1)) {
      return FieldError(absl::StrCat("lod_face_fractions[", i, "]"), "must be in (0, 1)", f);
    }
    if (i > 0 && !(f < lod_face_fractions[i - 1])) {
      return FieldError(absl::StrCat("lod_face_fractions[", i, "]"),
                        "must be smaller than the level before", f);
    }
  }
  return absl::OkStatus();
}

nlohmann::json MeshSummary::ToJson() const {
  nlohmann::json lod_json = nlohmann::json::array();
  for (const auto& lod : lods) {
    lod_json.push_back({{"file", lod.file},
                        {"face_fraction", lod.face_fraction},
                        {"faces", lod.faces},
                        {"vertices", lod.vertices},
                        {"area_m2", lod.area_m2},
                        {"seconds", lod.seconds}});
  }
  // A tile's bounds, null on the plan's outer (unbounded) sides.
  const auto bound = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  nlohmann::json tile_json = nlohmann::json::array();
  for (const auto& tile : tiles) {
    tile_json.push_back({{"min_xy", {bound(tile.box.lo.x()), bound(tile.box.lo.y())}},
                         {"max_xy", {bound(tile.box.hi.x()), bound(tile.box.hi.y())}},
                         {"points", tile.points},
                         {"meshed_points", tile.meshed_points},
                         {"poisson_depth", tile.poisson_depth},
                         {"cell_m", tile.cell_m},
                         {"poisson_faces", tile.poisson_faces},
                         {"faces", tile.faces},
                         {"seconds", tile.seconds}});
  }
  return {{"input_points", input_points},
          {"points_without_normal", points_without_normal},
          {"median_spacing_m", median_spacing_m},
          {"poisson_depth", poisson_depth},
          {"poisson_faces", poisson_faces},
          {"poisson_vertices", poisson_vertices},
          {"poisson_messages", poisson_messages},
          {"faces_removed",
           {{"distance", faces_removed_by_distance},
            {"support", faces_removed_by_support},
            {"component", faces_removed_by_component},
            {"tile_cut", faces_removed_by_tile_cut}}},
          {"tile_overlap_m", tile_overlap_m},
          {"tiles", tile_json},
          {"faces", faces},
          {"vertices", vertices},
          {"components", components},
          {"area_m2", area_m2},
          {"lods", lod_json},
          {"seconds",
           {{"read", seconds_read},
            {"spacing", seconds_spacing},
            {"poisson", seconds_poisson},
            {"trim", seconds_trim},
            {"write", seconds_write},
            {"simplify", seconds_simplify},
            {"total", seconds_total}}}};
}

int ChoosePoissonDepth(double extent_m, double median_spacing_m, const MeshOptions& options) {
  if (!(extent_m > 0) || !(median_spacing_m > 0)) return options.min_depth;
  const double cells = 1.1 * extent_m / (options.cell_spacing_ratio * median_spacing_m);
  const int depth = static_cast<int>(std::ceil(std::log2(std::max(cells, 1.0))));
  return std::clamp(depth, options.min_depth, options.max_depth);
}

std::vector<int> FaceComponents(const dense::TriangleMesh& mesh, int* component_count) {
  std::vector<uint32_t> parent(mesh.vertices.size());
  std::iota(parent.begin(), parent.end(), 0u);
  auto find = [&](uint32_t v) {
    while (parent[v] != v) {
      parent[v] = parent[parent[v]];  // path halving
      v = parent[v];
    }
    return v;
  };
  for (const auto& f : mesh.faces) {
    const uint32_t a = find(f[0]);
    parent[find(f[1])] = a;
    parent[find(f[2])] = a;
  }
  std::vector<int> label(mesh.vertices.size(), -1);
  std::vector<int> component(mesh.faces.size());
  int count = 0;
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    const uint32_t root = find(mesh.faces[f][0]);
    if (label[root] < 0) label[root] = count++;
    component[f] = label[root];
  }
  if (component_count != nullptr) *component_count = count;
  return component;
}

void CompactVertices(dense::TriangleMesh& mesh) {
  constexpr uint32_t kUnused = ~0u;
  std::vector<uint32_t> remap(mesh.vertices.size(), kUnused);
  std::vector<Eigen::Vector3d> vertices;
  for (auto& f : mesh.faces) {
    for (uint32_t& v : f) {
      if (remap[v] == kUnused) {
        remap[v] = static_cast<uint32_t>(vertices.size());
        vertices.push_back(mesh.vertices[v]);
      }
      v = remap[v];
    }
  }
  mesh.vertices = std::move(vertices);
}

absl::StatusOr<MeshSummary> RunMesh(const MeshOptions& options, const MeshInputs& inputs,
                                    Progress& progress) {
  if (absl::Status s = options.Check(); !s.ok()) return s;
  try {
    return RunMeshUnguarded(options, inputs, progress);
  } catch (const std::exception& e) {
    // PCL (FLANN, PoissonRecon) and CGAL report failures by exceptions, bad_alloc among them.
    return absl::InternalError(absl::StrCat("mesh: ", e.what()));
  }
}

}  // namespace citymesh::mesh
