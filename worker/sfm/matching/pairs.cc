#include "worker/sfm/matching/pairs.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <unordered_map>

#include "worker/sfm/model/camera.h"

namespace citymesh::sfm {

absl::Status PairSelectionOptions::Check() const {
  auto positive = [](int v, const char* name) -> absl::Status {
    if (v < 1) return absl::InvalidArgumentError(std::string(name) + ": must be at least 1");
    return absl::OkStatus();
  };
  for (auto [v, name] :
       {std::pair{max_aerial_pairs_per_image, "max_aerial_pairs_per_image"},
        {max_terrestrial_pairs_per_image, "max_terrestrial_pairs_per_image"},
        {max_cross_pairs_per_terrestrial_image, "max_cross_pairs_per_terrestrial_image"},
        {max_cross_pairs_per_aerial_image, "max_cross_pairs_per_aerial_image"},
        {max_candidates_per_image, "max_candidates_per_image"}}) {
    if (absl::Status st = positive(v, name); !st.ok()) return st;
  }
  if (min_pairs_per_image < 0)
    return absl::InvalidArgumentError("min_pairs_per_image: must be >= 0");
  if (!(min_overlap >= 0 && min_overlap < 1)) {
    return absl::InvalidArgumentError("min_overlap: must be in [0, 1)");
  }
  if (!(max_view_angle_deg > 0 && max_view_angle_deg <= 180)) {
    return absl::InvalidArgumentError("max_view_angle_deg: must be in (0, 180]");
  }
  if (ground_height_m && !std::isfinite(*ground_height_m)) {
    return absl::InvalidArgumentError("ground_height_m: must be finite");
  }
  if (!(roof_height_m >= 0)) return absl::InvalidArgumentError("roof_height_m: must be >= 0");
  if (!(terrestrial_min_depth_m > 0 && terrestrial_max_depth_m > terrestrial_min_depth_m)) {
    return absl::InvalidArgumentError(
        "terrestrial_max_depth_m: must exceed terrestrial_min_depth_m > 0");
  }
  if (rays_per_axis < 2 || rays_per_axis > 64) {
    return absl::InvalidArgumentError("rays_per_axis: must be in 2..64");
  }
  return absl::OkStatus();
}

namespace {

double Quantile(std::vector<double> values, double q) {
  std::sort(values.begin(), values.end());
  return values[std::min(values.size() - 1, size_t(q * (values.size() - 1) + 0.5))];
}

struct View {
  int image = -1;
  bool aerial = false;
  Intrinsics intrinsics;
  Pose pose;
  double tan_half_x = 1, tan_half_y = 1;  // half field of view (undistorted), with a margin
  std::vector<Eigen::Vector3d> footprint;
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  double radius_m = 0;
};

// Whether camera `v` sees `world` inside its image, in front of it and within the distance its
// platform resolves (terrestrial: up to 1.5 × the far footprint depth).
bool Sees(const View& v, const Eigen::Vector3d& world, double max_depth_m) {
  const Eigen::Vector3d cam = v.pose.CamFromWorld(world);
  if (cam.z() <= 0.1 || cam.z() > max_depth_m) return false;
  // Outside the (undistorted) field of view the distortion polynomial may fold points back into
  // the image, so reject those before projecting.
  if (std::abs(cam.x() / cam.z()) > v.tan_half_x || std::abs(cam.y() / cam.z()) > v.tan_half_y) {
    return false;
  }
  double uv[2];
  ProjectCamPoint(v.intrinsics.params, cam.data(), uv);
  return uv[0] >= 0 && uv[1] >= 0 && uv[0] < v.intrinsics.width && uv[1] < v.intrinsics.height;
}

double FractionSeen(const View& from, const View& by, double max_depth_m) {
  if (from.footprint.empty()) return 0;
  int seen = 0;
  for (const Eigen::Vector3d& p : from.footprint) seen += Sees(by, p, max_depth_m);
  return double(seen) / from.footprint.size();
}

// 2D grid over footprint centres.
class Grid {
 public:
  Grid(const std::vector<View>& views, const std::vector<int>& members, double cell_m)
      : views_(views), cell_(cell_m) {
    for (int m : members) {
      cells_[Key(views[m].centroid)].push_back(m);
      max_radius_ = std::max(max_radius_, views[m].radius_m);
    }
  }
  // Members within radius_a + their own radius of `centre`, nearest first, at most `limit`.
  std::vector<int> Near(const View& query, int limit) const {
    const double reach = query.radius_m + max_radius_;
    const int span = static_cast<int>(std::ceil(reach / cell_));
    const auto [cx, cy] = Cell(query.centroid);
    std::vector<std::pair<double, int>> found;
    for (int64_t x = cx - span; x <= cx + span; ++x) {
      for (int64_t y = cy - span; y <= cy + span; ++y) {
        auto it = cells_.find(Pack(x, y));
        if (it == cells_.end()) continue;
        for (int m : it->second) {
          if (views_[m].image == query.image) continue;
          const double d = (views_[m].centroid - query.centroid).head<2>().norm();
          if (d <= query.radius_m + views_[m].radius_m) found.push_back({d, m});
        }
      }
    }
    if (int(found.size()) > limit) {
      std::nth_element(found.begin(), found.begin() + limit, found.end());
      found.resize(limit);
    }
    std::sort(found.begin(), found.end());
    std::vector<int> out;
    for (const auto& f : found) out.push_back(f.second);
    return out;
  }

 private:
  std::pair<int64_t, int64_t> Cell(const Eigen::Vector3d& p) const {
    return {static_cast<int64_t>(std::floor(p.x() / cell_)),
            static_cast<int64_t>(std::floor(p.y() / cell_))};
  }
  static int64_t Pack(int64_t x, int64_t y) { return (x << 32) ^ (y & 0xffffffff); }
  int64_t Key(const Eigen::Vector3d& p) const {
    auto [x, y] = Cell(p);
    return Pack(x, y);
  }
  const std::vector<View>& views_;
  double cell_;
  double max_radius_ = 0;
  std::unordered_map<int64_t, std::vector<int>> cells_;
};

// Keeps the best-scoring pairs such that no image exceeds its cap, then tops up images left with
// fewer than min_pairs from their best remaining candidates (the partner may then exceed its cap
// by at most min_pairs).
std::vector<CandidatePair> Choose(std::vector<CandidatePair> candidates,
                                  const std::vector<int>& cap, int min_pairs) {
  std::sort(candidates.begin(), candidates.end(),
            [](const CandidatePair& a, const CandidatePair& b) {
              if (a.overlap != b.overlap) return a.overlap > b.overlap;
              return std::pair(a.image_a, a.image_b) < std::pair(b.image_a, b.image_b);
            });
  std::vector<int> degree(cap.size(), 0), extra(cap.size(), 0);
  std::vector<char> taken(candidates.size(), 0);
  std::vector<CandidatePair> chosen;
  for (size_t k = 0; k < candidates.size(); ++k) {
    const CandidatePair& c = candidates[k];
    if (degree[c.image_a] < cap[c.image_a] && degree[c.image_b] < cap[c.image_b]) {
      ++degree[c.image_a];
      ++degree[c.image_b];
      taken[k] = 1;
      chosen.push_back(c);
    }
  }
  for (size_t k = 0; k < candidates.size(); ++k) {
    if (taken[k]) continue;
    const CandidatePair& c = candidates[k];
    const bool a_starved = degree[c.image_a] < std::min(min_pairs, cap[c.image_a]);
    const bool b_starved = degree[c.image_b] < std::min(min_pairs, cap[c.image_b]);
    if (!a_starved && !b_starved) continue;
    const int partner = a_starved ? c.image_b : c.image_a;
    if (extra[partner] >= min_pairs) continue;
    ++extra[partner];
    ++degree[c.image_a];
    ++degree[c.image_b];
    chosen.push_back(c);
  }
  return chosen;
}

}  // namespace

double GroundHeight(const api::Block& block, const PairSelectionOptions& options) {
  if (options.ground_height_m) return *options.ground_height_m;
  std::vector<double> terrestrial_z, aerial_z, gcp_z;
  for (const api::Image& image : block.images) {
    const api::Sensor* sensor = api::FindSensor(block, image.sensor);
    if (sensor == nullptr) continue;
    (sensor->platform == api::Platform::kAerial ? aerial_z : terrestrial_z)
        .push_back(image.center.z());
  }
  for (const api::Gcp& gcp : block.gcps) gcp_z.push_back(gcp.xyz.z());
  if (!terrestrial_z.empty())
    return Quantile(terrestrial_z, 0.5) - options.terrestrial_rig_height_m;
  if (!gcp_z.empty()) return Quantile(gcp_z, 0.25);
  if (!aerial_z.empty()) return *std::min_element(aerial_z.begin(), aerial_z.end()) - 100.0;
  return 0;
}

std::vector<CandidatePair> SelectPairs(const api::Block& block,
                                       const PairSelectionOptions& options) {
  const double ground_m = GroundHeight(block, options);
  std::vector<View> views;
  std::vector<int> aerial, terrestrial;  // indices into views
  for (int i = 0; i < int(block.images.size()); ++i) {
    const api::Image& image = block.images[i];
    const api::Sensor* sensor = api::FindSensor(block, image.sensor);
    if (sensor == nullptr || sensor->width <= 0 || sensor->height <= 0) continue;
    View v;
    v.image = i;
    v.aerial = sensor->platform == api::Platform::kAerial;
    v.intrinsics = Intrinsics::FromSensor(*sensor);
    v.pose.world_from_cam = image.world_from_cam;
    v.pose.center = image.center;
    const Intrinsics& k = v.intrinsics;
    v.tan_half_x = 1.2 * std::max(k.cx(), k.width - k.cx()) / k.fx();
    v.tan_half_y = 1.2 * std::max(k.cy(), k.height - k.cy()) / k.fy();
    const int n = options.rays_per_axis;
    for (int gy = 0; gy < n; ++gy) {
      for (int gx = 0; gx < n; ++gx) {
        const Eigen::Vector2d pixel((gx + 0.5) * k.width / n, (gy + 0.5) * k.height / n);
        const Eigen::Vector3d ray = WorldRayFromPixel(k, v.pose, pixel);
        const Eigen::Vector3d& c = v.pose.center;
        const double ground_depth = ray.z() < -1e-3 ? (ground_m - c.z()) / ray.z()
                                                    : std::numeric_limits<double>::infinity();
        if (v.aerial) {
          // Points where the ray crosses ground, half-roof and roof level (below the camera).
          for (double h : {0.0, 0.5, 1.0}) {
            const double z = ground_m + h * options.roof_height_m;
            if (ray.z() >= -0.05 || z >= c.z()) continue;  // ray near the horizon: no footprint
            v.footprint.push_back(c + ray * ((z - c.z()) / ray.z()));
          }
        } else {
          // Log-spaced depths, cut where the ray meets the ground.
          constexpr int kDepths = 4;
          const double ratio = options.terrestrial_max_depth_m / options.terrestrial_min_depth_m;
          double last = -1;
          for (int s = 0; s < kDepths; ++s) {
            const double depth =
                std::min(options.terrestrial_min_depth_m * std::pow(ratio, s / double(kDepths - 1)),
                         ground_depth);
            if (depth <= last + 1e-6) break;
            last = depth;
            v.footprint.push_back(c + ray * depth);
          }
        }
      }
    }
    if (v.footprint.empty()) continue;
    for (const Eigen::Vector3d& p : v.footprint) v.centroid += p;
    v.centroid /= v.footprint.size();
    for (const Eigen::Vector3d& p : v.footprint) {
      v.radius_m = std::max(v.radius_m, (p - v.centroid).head<2>().norm());
    }
    (v.aerial ? aerial : terrestrial).push_back(int(views.size()));
    views.push_back(std::move(v));
  }

  auto cell_size = [&](const std::vector<int>& members) {
    std::vector<double> radii;
    for (int m : members) radii.push_back(views[m].radius_m);
    return radii.empty() ? 1.0 : std::max(1.0, Quantile(radii, 0.5));
  };
  const Grid aerial_grid(views, aerial, cell_size(aerial));
  const Grid terrestrial_grid(views, terrestrial, cell_size(terrestrial));
  const double cos_max_angle = std::cos(options.max_view_angle_deg * std::numbers::pi / 180);
  // Depth up to which a camera is taken to resolve a footprint point.
  auto max_depth = [&](const View& v) {
    return v.aerial ? std::numeric_limits<double>::infinity()
                    : 1.5 * options.terrestrial_max_depth_m;
  };

  std::vector<CandidatePair> result;
  // Candidate lists are searched from every image and de-duplicated, so a pair found from either
  // end (the lists are truncated at max_candidates_per_image) is scored once.
  auto within_both = [&](const std::vector<int>& members, const Grid& grid, PairKind kind,
                         int cap) {
    std::vector<CandidatePair> candidates;
    std::unordered_map<int64_t, size_t> seen;
    for (int m : members) {
      const View& a = views[m];
      for (int o : grid.Near(a, options.max_candidates_per_image)) {
        const View& b = views[o];
        const int lo = std::min(a.image, b.image), hi = std::max(a.image, b.image);
        const int64_t key = (int64_t(lo) << 32) | hi;
        if (seen.count(key)) continue;
        seen[key] = candidates.size();
        const double cos_angle = a.pose.ViewDirection().dot(b.pose.ViewDirection());
        if (cos_angle < cos_max_angle) continue;
        const double score = 0.5 *
                             (FractionSeen(a, b, max_depth(b)) + FractionSeen(b, a, max_depth(a))) *
                             0.5 * (1 + cos_angle);
        if (score >= options.min_overlap) candidates.push_back({lo, hi, kind, score});
      }
    }
    std::vector<int> caps(block.images.size(), cap);
    for (CandidatePair& c : Choose(std::move(candidates), caps, options.min_pairs_per_image)) {
      result.push_back(c);
    }
  };
  within_both(aerial, aerial_grid, PairKind::kAerial, options.max_aerial_pairs_per_image);
  within_both(terrestrial, terrestrial_grid, PairKind::kTerrestrial,
              options.max_terrestrial_pairs_per_image);

  // Cross pairs: for each terrestrial image, the aerial images that see its footprint.
  {
    std::vector<CandidatePair> candidates;
    for (int m : terrestrial) {
      const View& t = views[m];
      for (int o : aerial_grid.Near(t, options.max_candidates_per_image)) {
        const View& a = views[o];
        const double cos_angle = a.pose.ViewDirection().dot(t.pose.ViewDirection());
        const double score = FractionSeen(t, a, max_depth(a)) * 0.5 * (1 + cos_angle);
        if (score >= options.min_overlap) {
          candidates.push_back(
              {std::min(a.image, t.image), std::max(a.image, t.image), PairKind::kCross, score});
        }
      }
    }
    std::vector<int> caps(block.images.size(), 0);
    for (int m : aerial) caps[views[m].image] = options.max_cross_pairs_per_aerial_image;
    for (int m : terrestrial) caps[views[m].image] = options.max_cross_pairs_per_terrestrial_image;
    for (CandidatePair& c : Choose(std::move(candidates), caps, options.min_pairs_per_image)) {
      result.push_back(c);
    }
  }
  std::sort(result.begin(), result.end(), [](const CandidatePair& a, const CandidatePair& b) {
    return std::tuple(a.kind, a.image_a, a.image_b) < std::tuple(b.kind, b.image_a, b.image_b);
  });
  return result;
}

}  // namespace citymesh::sfm
