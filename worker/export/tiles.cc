#include "worker/export/tiles.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <unordered_map>

#include "absl/strings/str_cat.h"

namespace citymesh::exporter {
namespace {

// Closest point on triangle abc to p (Ericson, Real-Time Collision Detection, 5.1.5).
Eigen::Vector3d ClosestOnTriangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                  const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return a;
  const Eigen::Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return b;
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return a + ab * (d1 / (d1 - d3));
  const Eigen::Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return c;
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return a + ac * (d2 / (d2 - d6));
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
  }
  const double denom = va + vb + vc;
  if (std::abs(denom) < 1e-300) return a;  // degenerate triangle
  return a + ab * (vb / denom) + ac * (vc / denom);
}

Eigen::AlignedBox3d BoxOf(const ExportMesh& mesh) {
  Eigen::AlignedBox3d box;
  for (const auto& v : mesh.vertices) box.extend(v);
  return box;
}

}  // namespace

double MeasureDeviation(const ExportMesh& fine, const ExportMesh& coarse, int max_samples) {
  if (coarse.faces.empty() || fine.vertices.empty()) return 0;
  const Eigen::AlignedBox3d box = BoxOf(coarse);
  double edge_sum = 0;
  for (const auto& f : coarse.faces) {
    edge_sum += (coarse.vertices[f[0]] - coarse.vertices[f[1]]).norm();
  }
  const double diag = std::max(box.diagonal().norm(), 1e-6);
  double cell = std::max(2 * edge_sum / coarse.faces.size(), diag / 256);
  const Eigen::Vector3d lo = box.min();
  auto key = [](int64_t i, int64_t j, int64_t k) {
    return (static_cast<uint64_t>(i + (1 << 20)) << 42) |
           (static_cast<uint64_t>(j + (1 << 20)) << 21) | static_cast<uint64_t>(k + (1 << 20));
  };
  auto cell_of = [&](double x, double origin) {
    return static_cast<int64_t>(std::floor((x - origin) / cell));
  };
  std::unordered_map<uint64_t, std::vector<uint32_t>> grid;
  for (uint32_t t = 0; t < coarse.faces.size(); ++t) {
    Eigen::AlignedBox3d tb;
    for (uint32_t v : coarse.faces[t]) tb.extend(coarse.vertices[v]);
    for (int64_t i = cell_of(tb.min().x(), lo.x()); i <= cell_of(tb.max().x(), lo.x()); ++i) {
      for (int64_t j = cell_of(tb.min().y(), lo.y()); j <= cell_of(tb.max().y(), lo.y()); ++j) {
        for (int64_t k = cell_of(tb.min().z(), lo.z()); k <= cell_of(tb.max().z(), lo.z()); ++k) {
          grid[key(i, j, k)].push_back(t);
        }
      }
    }
  }
  const size_t stride = std::max<size_t>(1, fine.vertices.size() / std::max(1, max_samples));
  double worst = 0;
  constexpr int kMaxRing = 6;
  for (size_t n = 0; n < fine.vertices.size(); n += stride) {
    const Eigen::Vector3d& p = fine.vertices[n];
    const int64_t ci = cell_of(p.x(), lo.x()), cj = cell_of(p.y(), lo.y()),
                  ck = cell_of(p.z(), lo.z());
    double best = std::numeric_limits<double>::infinity();
    for (int r = 0; r <= kMaxRing; ++r) {
      for (int64_t i = ci - r; i <= ci + r; ++i) {
        for (int64_t j = cj - r; j <= cj + r; ++j) {
          for (int64_t k = ck - r; k <= ck + r; ++k) {
            // Only the shell of ring r; the inside was searched before.
            if (std::max({std::abs(i - ci), std::abs(j - cj), std::abs(k - ck)}) != r) continue;
            auto it = grid.find(key(i, j, k));
            if (it == grid.end()) continue;
            for (uint32_t t : it->second) {
              const auto& f = coarse.faces[t];
              const Eigen::Vector3d q = ClosestOnTriangle(
                  p, coarse.vertices[f[0]], coarse.vertices[f[1]], coarse.vertices[f[2]]);
              best = std::min(best, (q - p).norm());
            }
          }
        }
      }
      // Everything within r·cell of p has been seen.
      if (best <= r * cell) break;
    }
    if (!std::isfinite(best)) best = kMaxRing * cell;  // a lower bound: nothing near
    worst = std::max(worst, best);
  }
  return worst;
}

nlohmann::json BoxVolume(const Eigen::AlignedBox3d& box) {
  const Eigen::Vector3d c = box.center();
  // A runtime culls against the box, so give a flat box a little thickness.
  const Eigen::Vector3d h = (box.sizes() / 2).cwiseMax(0.01);
  return nlohmann::json::array(
      {c.x(), c.y(), c.z(), h.x(), 0.0, 0.0, 0.0, h.y(), 0.0, 0.0, 0.0, h.z()});
}

absl::StatusOr<TilesetSummary> WriteTileset(const std::vector<const ExportMesh*>& lods,
                                            const std::optional<Eigen::Matrix4d>& ecef_from_local,
                                            const nlohmann::json& extras,
                                            const std::filesystem::path& dir,
                                            const TilesetOptions& options, Progress& progress) {
  if (lods.empty() || lods[0] == nullptr || lods[0]->faces.empty()) {
    return absl::InvalidArgumentError("tileset: the full mesh has no faces");
  }
  for (size_t k = 0; k < lods.size(); ++k) {
    if (lods[k] == nullptr || lods[k]->faces.empty()) {
      return absl::InvalidArgumentError(absl::StrCat("tileset: LOD ", k, " has no faces"));
    }
  }
  const ExportMesh& full = *lods[0];
  const int num_lods = static_cast<int>(lods.size());
  TilesetSummary summary;

  // Geometric error per LOD, non-decreasing with coarseness.
  summary.lod_error_m.assign(num_lods, 0.0);
  for (int k = 1; k < num_lods; ++k) {
    progress.Report(0.1 * k / num_lods, absl::StrCat("measuring LOD ", k, " deviation"));
    summary.lod_error_m[k] = std::max(summary.lod_error_m[k - 1],
                                      MeasureDeviation(full, *lods[k], options.max_error_samples));
  }

  int split_levels = 0;
  for (double faces = static_cast<double>(full.faces.size()); faces > options.max_leaf_faces;
       faces /= 4) {
    ++split_levels;
  }
  const int depth = std::min(std::max(num_lods - 1, split_levels), options.max_depth);
  summary.depth = depth;
  auto lod_of_level = [&](int level) { return std::min(depth - level, num_lods - 1); };
  auto has_content = [&](int level) { return level == 0 || depth - level <= num_lods - 1; };

  const Eigen::AlignedBox3d full_box = BoxOf(full);
  const double x0 = full_box.min().x(), y0 = full_box.min().y();
  const double sx = std::max(full_box.sizes().x(), 1e-6), sy = std::max(full_box.sizes().y(), 1e-6);

  // Faces of each content level grouped by quadtree cell (by centroid).
  std::vector<std::map<std::pair<int, int>, std::vector<uint32_t>>> cells(depth + 1);
  uint64_t total_faces = 0;
  for (int level = 0; level <= depth; ++level) {
    if (!has_content(level)) continue;
    const ExportMesh& mesh = *lods[lod_of_level(level)];
    const int n = 1 << level;
    for (uint32_t f = 0; f < mesh.faces.size(); ++f) {
      const Eigen::Vector3d c = (mesh.vertices[mesh.faces[f][0]] + mesh.vertices[mesh.faces[f][1]] +
                                 mesh.vertices[mesh.faces[f][2]]) /
                                3;
      const int ix = std::clamp(static_cast<int>(std::floor((c.x() - x0) / sx * n)), 0, n - 1);
      const int iy = std::clamp(static_cast<int>(std::floor((c.y() - y0) / sy * n)), 0, n - 1);
      cells[level][{ix, iy}].push_back(f);
    }
    total_faces += mesh.faces.size();
  }

  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return absl::PermissionDeniedError(absl::StrCat("cannot create ", dir.string()));
  uint64_t faces_done = 0;
  absl::Status failure;

  struct Node {
    nlohmann::json json;
    Eigen::AlignedBox3d box;
  };
  // Depth-first; returns nothing for an empty subtree.
  std::function<std::optional<Node>(int, int, int, double)> build =
      [&](int level, int ix, int iy, double parent_error) -> std::optional<Node> {
    if (!failure.ok()) return std::nullopt;
    Node node;
    node.json = nlohmann::json::object();
    double error = parent_error;
    if (has_content(level)) {
      error = summary.lod_error_m[lod_of_level(level)];
      auto it = cells[level].find({ix, iy});
      if (it != cells[level].end()) {
        const ExportMesh sub = SubMesh(*lods[lod_of_level(level)], it->second);
        std::vector<uint8_t> glb;
        GlbOptions glb_options = options.glb;
        glb_options.asset_extras = extras;
        absl::StatusOr<GlbStats> stats = EncodeGlb(sub, glb_options, &glb);
        if (!stats.ok()) {
          failure = stats.status();
          return std::nullopt;
        }
        const std::string uri = absl::StrCat(level, "/", ix, "_", iy, ".glb");
        std::filesystem::create_directories(dir / std::to_string(level), ec);
        if (absl::Status s = WriteFileBytes((dir / uri).string(), glb); !s.ok()) {
          failure = s;
          return std::nullopt;
        }
        summary.bytes += glb.size();
        ++summary.content_tiles;
        const Eigen::AlignedBox3d content_box = BoxOf(sub);
        node.box.extend(content_box);
        node.json["content"] = {{"uri", uri},
                                {"boundingVolume", {{"box", BoxVolume(content_box)}}}};
        faces_done += sub.faces.size();
        progress.Report(0.1 + 0.85 * static_cast<double>(faces_done) / total_faces,
                        absl::StrCat("tile ", uri));
      }
    }
    if (level < depth) {
      nlohmann::json children = nlohmann::json::array();
      for (int dy = 0; dy < 2; ++dy) {
        for (int dx = 0; dx < 2; ++dx) {
          std::optional<Node> child = build(level + 1, 2 * ix + dx, 2 * iy + dy, error);
          if (!child) continue;
          node.box.extend(child->box);
          children.push_back(std::move(child->json));
        }
      }
      if (!children.empty()) node.json["children"] = std::move(children);
    }
    if (node.box.isEmpty()) return std::nullopt;
    ++summary.tiles;
    node.json["boundingVolume"] = {{"box", BoxVolume(node.box)}};
    node.json["geometricError"] = error;
    return node;
  };
  const double root_error = summary.lod_error_m[lod_of_level(0)];
  std::optional<Node> root = build(0, 0, 0, root_error);
  if (!failure.ok()) return failure;
  if (!root) return absl::InternalError("tileset: the quadtree came out empty");
  root->json["refine"] = "REPLACE";
  if (ecef_from_local) {
    nlohmann::json t = nlohmann::json::array();
    for (int c = 0; c < 4; ++c) {
      for (int r = 0; r < 4; ++r) t.push_back((*ecef_from_local)(r, c));
    }
    root->json["transform"] = std::move(t);
  }
  summary.root_geometric_error_m = root_error;
  nlohmann::json tileset = {{"asset", {{"version", "1.1"}, {"generator", options.glb.generator}}},
                            {"geometricError", std::max(root_error, full_box.diagonal().norm())},
                            {"root", std::move(root->json)}};
  if (!extras.empty()) tileset["asset"]["extras"] = extras;
  const std::string text = tileset.dump(1);
  if (absl::Status s = WriteFileBytes(
          (dir / "tileset.json").string(),
          std::span<const uint8_t>(reinterpret_cast<const uint8_t*>(text.data()), text.size()));
      !s.ok()) {
    return s;
  }
  summary.bytes += text.size();
  progress.Report(1.0, "tileset written");
  return summary;
}

}  // namespace citymesh::exporter
