// Steps 1–3 of texture.h: candidate views per face, photo-consistency, Potts labelling.
#include <tbb/parallel_for.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <unordered_map>

#include "worker/texture/sample.h"
#include "worker/texture/texture.h"
#include "worker/texture/visibility.h"

namespace citymesh::texture {

std::vector<std::array<int, 3>> FaceAdjacency(const dense::TriangleMesh& mesh) {
  std::vector<std::array<int, 3>> adj(mesh.faces.size(), {-1, -1, -1});
  // Undirected edge → first (face, edge) seen; a third face on the edge marks it non-manifold.
  std::unordered_map<uint64_t, std::pair<int, int>> first;
  std::unordered_map<uint64_t, int> count;
  first.reserve(mesh.faces.size() * 2);
  for (int f = 0; f < static_cast<int>(mesh.faces.size()); ++f) {
    for (int e = 0; e < 3; ++e) {
      const uint32_t a = mesh.faces[f][e], b = mesh.faces[f][(e + 1) % 3];
      const uint64_t key = (uint64_t{std::min(a, b)} << 32) | std::max(a, b);
      const int n = ++count[key];
      if (n == 1) {
        first[key] = {f, e};
      } else if (n == 2) {
        const auto [g, ge] = first[key];
        adj[f][e] = g;
        adj[g][ge] = f;
      } else if (n == 3) {
        // Non-manifold: unlink the pair found before; later faces stay unlinked.
        const auto [g, ge] = first[key];
        const int h = adj[g][ge];
        if (h >= 0) {
          for (int k = 0; k < 3; ++k) {
            if (adj[h][k] == g) adj[h][k] = -1;
          }
        }
        adj[g][ge] = -1;
      }
    }
  }
  return adj;
}

namespace {

// Mean colour of every view over its usable pixels, [0, 1] RGB: the photo-consistency test
// compares colours relative to it, so the exposure and white balance of each platform's
// campaign (UAV in November, MMS in May) do not count as inconsistency.
std::vector<Eigen::Vector3f> ViewMeanColours(const std::vector<TextureView>& views) {
  std::vector<Eigen::Vector3f> means(views.size());
  tbb::parallel_for(size_t{0}, views.size(), [&](size_t v) {
    const cv::Scalar m = cv::mean(views[v].image, views[v].mask);
    means[v] = Eigen::Vector3f(m[2], m[1], m[0]) / 255.f;
    means[v] = means[v].cwiseMax(1e-3f);
  });
  return means;
}

void NormaliseCosts(std::vector<FaceCandidate>* c) {
  float best = 0;
  for (const FaceCandidate& x : *c) best = std::max(best, x.area_px);
  for (FaceCandidate& x : *c) x.cost = best > 0 ? 1.f - x.area_px / best : 0.f;
}

}  // namespace

std::vector<std::vector<FaceCandidate>> FaceCandidates(const TextureOptions& options,
                                                       const dense::TriangleMesh& mesh,
                                                       const std::vector<TextureView>& views) {
  const Visibility visibility(mesh);
  std::vector<std::vector<FaceCandidate>> out(mesh.faces.size());
  tbb::parallel_for(tbb::blocked_range<size_t>(0, mesh.faces.size(), 256), [&](const auto& range) {
    for (size_t f = range.begin(); f != range.end(); ++f) {
      const auto& face = mesh.faces[f];
      const Eigen::Vector3d a = mesh.vertices[face[0]], b = mesh.vertices[face[1]],
                            c = mesh.vertices[face[2]];
      const Eigen::Vector3d cross = (b - a).cross(c - a);
      if (!(cross.norm() > 0)) continue;  // degenerate: no normal, nothing to see
      const Eigen::Vector3d normal = cross.normalized();
      const Eigen::Vector3d g = (a + b + c) / 3.0;
      // Visibility probes: the centroid and points 80 % of the way to each corner (the
      // corners themselves lie on the neighbouring faces too).
      const std::array<Eigen::Vector3d, 4> probes = {g, g + 0.8 * (a - g), g + 0.8 * (b - g),
                                                     g + 0.8 * (c - g)};
      // Colour samples: centroid and 60 % towards the corners.
      const std::array<Eigen::Vector3d, 4> colour_points = {g, g + 0.6 * (a - g), g + 0.6 * (b - g),
                                                            g + 0.6 * (c - g)};
      for (int v = 0; v < static_cast<int>(views.size()); ++v) {
        const TextureView& view = views[v];
        const Eigen::Vector3d to_camera = view.pose.center - g;
        const double distance = to_camera.norm();
        if (!(distance > 0) || normal.dot(to_camera) < options.min_cos_view_angle * distance) {
          continue;
        }
        const double pose_sigma_px =
            view.intrinsics.fx() * (view.center_sigma_m / distance + view.rotation_sigma_rad);
        if (pose_sigma_px > options.max_pose_sigma_px) continue;
        std::array<Eigen::Vector2d, 3> px;
        bool inside = true;
        const double w = view.intrinsics.width, h = view.intrinsics.height;
        for (int k = 0; k < 3 && inside; ++k) {
          const auto p = sfm::ProjectWorldPoint(view.intrinsics, view.pose, mesh.vertices[face[k]]);
          // One pixel of margin keeps bilinear samples and chart padding in the image.
          inside = p && p->x() >= 1 && p->y() >= 1 && p->x() <= w - 1 && p->y() <= h - 1;
          if (inside) px[k] = *p;
        }
        if (!inside) continue;
        if (!view.mask.empty()) {
          const Eigen::Vector2d centre = (px[0] + px[1] + px[2]) / 3.0;
          bool usable = UsableAt(view.mask, centre);
          for (int k = 0; k < 3 && usable; ++k) usable = UsableAt(view.mask, px[k]);
          if (!usable) continue;
        }
        bool visible = true;
        for (int k = 0; k < 4 && visible; ++k) {
          visible = visibility.Visible(view.pose.center, probes[k]);
        }
        if (!visible) continue;
        const Eigen::Vector2d e1 = px[1] - px[0], e2 = px[2] - px[0];
        FaceCandidate candidate;
        candidate.view = v;
        candidate.area_px = static_cast<float>(0.5 * std::abs(e1.x() * e2.y() - e1.y() * e2.x()));
        for (const Eigen::Vector3d& q : colour_points) {
          const auto p = sfm::ProjectWorldPoint(view.intrinsics, view.pose, q);
          if (p) candidate.mean_rgb += SampleRgb(view.image, *p);
        }
        candidate.mean_rgb /= static_cast<float>(colour_points.size());
        out[f].push_back(candidate);
      }
      NormaliseCosts(&out[f]);
    }
  });
  return out;
}

int RejectInconsistentCandidates(const TextureOptions& options,
                                 std::vector<std::vector<FaceCandidate>>* candidates,
                                 const std::vector<TextureView>& views) {
  const std::vector<Eigen::Vector3f> view_mean = ViewMeanColours(views);
  Eigen::Vector3f overall = Eigen::Vector3f::Zero();
  for (const auto& m : view_mean) overall += m;
  overall /= std::max<size_t>(1, view_mean.size());
  const float sigma = static_cast<float>(options.photo_consistency_sigma);
  std::vector<int> rejected(candidates->size(), 0);
  tbb::parallel_for(size_t{0}, candidates->size(), [&](size_t f) {
    std::vector<FaceCandidate>& c = (*candidates)[f];
    if (c.size() < 3) return;  // no majority to be consistent with
    std::vector<Eigen::Vector3f> colour(c.size());
    for (size_t i = 0; i < c.size(); ++i) {
      colour[i] = c[i].mean_rgb.cwiseQuotient(view_mean[c[i].view]).cwiseProduct(overall);
    }
    // Mean shift from the per-channel median, Gaussian kernel.
    Eigen::Vector3f mode;
    for (int ch = 0; ch < 3; ++ch) {
      std::vector<float> x(c.size());
      for (size_t i = 0; i < c.size(); ++i) x[i] = colour[i][ch];
      std::nth_element(x.begin(), x.begin() + x.size() / 2, x.end());
      mode[ch] = x[x.size() / 2];
    }
    for (int it = 0; it < 10; ++it) {
      Eigen::Vector3f sum = Eigen::Vector3f::Zero();
      float wsum = 0;
      for (const Eigen::Vector3f& x : colour) {
        const float w = std::exp(-(x - mode).squaredNorm() / (2 * sigma * sigma));
        sum += w * x;
        wsum += w;
      }
      if (!(wsum > 1e-12f)) break;
      const Eigen::Vector3f next = sum / wsum;
      const bool done = (next - mode).norm() < 1e-4f;
      mode = next;
      if (done) break;
    }
    std::vector<FaceCandidate> kept;
    for (size_t i = 0; i < c.size(); ++i) {
      if ((colour[i] - mode).norm() <= 2.5f * sigma) kept.push_back(c[i]);
    }
    if (kept.empty() || kept.size() == c.size()) return;
    rejected[f] = static_cast<int>(c.size() - kept.size());
    c = std::move(kept);
    NormaliseCosts(&c);
  });
  int total = 0;
  for (int r : rejected) total += r;
  return total;
}

Labelling SelectViews(const TextureOptions& options, const std::vector<std::array<int, 3>>& adj,
                      const std::vector<std::vector<FaceCandidate>>& candidates) {
  const int n = static_cast<int>(candidates.size());
  const double lambda = options.smoothness;
  Labelling out;
  out.view.assign(n, -1);
  std::vector<double> data(n, 0);
  for (int f = 0; f < n; ++f) {
    const FaceCandidate* best = nullptr;
    for (const FaceCandidate& c : candidates[f]) {
      if (best == nullptr || c.cost < best->cost) best = &c;
    }
    if (best) out.view[f] = best->view, data[f] = best->cost;
  }
  auto energy = [&] {
    double e = 0;
    for (int f = 0; f < n; ++f) {
      if (out.view[f] < 0) continue;
      e += data[f];
      for (int g : adj[f]) {
        // Each edge once (f < g); faces without a view take no part in the smoothness.
        if (g > f && out.view[g] >= 0 && out.view[g] != out.view[f]) e += lambda;
      }
    }
    return e;
  };
  out.energy_initial = energy();
  // Iterated conditional modes: each face takes the candidate minimising its data cost plus
  // λ per neighbour with another view, given the neighbours' current views. Every accepted
  // change lowers the energy, so the sweeps terminate.
  for (int it = 0; it < options.max_potts_iterations; ++it) {
    int changed = 0;
    for (int f = 0; f < n; ++f) {
      if (candidates[f].size() < 2) continue;
      double best_e = 0;
      int best_view = out.view[f];
      double best_data = data[f];
      bool first = true;
      for (const FaceCandidate& c : candidates[f]) {
        double e = c.cost;
        for (int g : adj[f]) {
          if (g >= 0 && out.view[g] >= 0 && out.view[g] != c.view) e += lambda;
        }
        // Strict improvement over the current label only, so ties never oscillate.
        const bool current = c.view == out.view[f];
        if (first || e < best_e - 1e-9 || (current && e <= best_e + 1e-9)) {
          best_e = e, best_view = c.view, best_data = c.cost;
          first = false;
        }
      }
      if (best_view != out.view[f]) {
        out.view[f] = best_view;
        data[f] = best_data;
        ++changed;
      }
    }
    out.iterations = it + 1;
    if (changed == 0) break;
  }
  out.energy_final = energy();
  return out;
}

}  // namespace citymesh::texture
