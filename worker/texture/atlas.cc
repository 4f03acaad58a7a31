// Steps 4–6 of texture.h: charts, seam levelling, atlas packing.
#include <tbb/parallel_for.h>

#include <Eigen/Sparse>
#include <algorithm>
#include <cmath>
#include <deque>
#include <map>
#include <numeric>
#include <set>

#include "absl/strings/str_cat.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"
#include "worker/texture/sample.h"
#include "worker/texture/texture.h"

namespace citymesh::texture {
namespace {

struct Chart {
  int view = -1;  // −1: a solid chart of faces no image sees
  std::vector<int> faces;
  std::vector<uint32_t> vertices;           // the chart's mesh vertices
  std::unordered_map<uint32_t, int> local;  // mesh vertex → index in `vertices`
  std::vector<Eigen::Vector2d> image_px;    // per local vertex: pixel in the view
  std::vector<Eigen::Vector2f> patch_px;    // per local vertex: texel coords in `patch`
  cv::Mat patch;                            // CV_8UC3 BGR, padding included
  int atlas = 0, x = 0, y = 0;              // placement
};

int LocalIndex(Chart* chart, uint32_t v) {
  auto [it, inserted] = chart->local.try_emplace(v, static_cast<int>(chart->vertices.size()));
  if (inserted) chart->vertices.push_back(v);
  return it->second;
}

const FaceCandidate* CandidateOf(const std::vector<FaceCandidate>& c, int view) {
  for (const FaceCandidate& x : c) {
    if (x.view == view) return &x;
  }
  return nullptr;
}

// Colours of faces no image sees: spread from the textured faces over the adjacency, breadth
// first, each face taking the mean of its already coloured neighbours. Components with no
// textured neighbour at all get mid grey.
std::vector<Eigen::Vector3f> FlatColours(const std::vector<std::array<int, 3>>& adj,
                                         const std::vector<std::vector<FaceCandidate>>& cand,
                                         const Labelling& labels) {
  const int n = static_cast<int>(adj.size());
  std::vector<Eigen::Vector3f> colour(n, Eigen::Vector3f::Constant(0.5f));
  std::vector<char> done(n, 0);
  std::deque<int> queue;
  for (int f = 0; f < n; ++f) {
    if (labels.view[f] < 0) continue;
    colour[f] = CandidateOf(cand[f], labels.view[f])->mean_rgb;
    done[f] = 1;
    queue.push_back(f);
  }
  while (!queue.empty()) {
    const int f = queue.front();
    queue.pop_front();
    for (int g : adj[f]) {
      if (g < 0 || done[g]) continue;
      Eigen::Vector3f sum = Eigen::Vector3f::Zero();
      int k = 0;
      for (int h : adj[g]) {
        if (h >= 0 && done[h]) sum += colour[h], ++k;
      }
      colour[g] = sum / static_cast<float>(std::max(1, k));
      done[g] = 1;
      queue.push_back(g);
    }
  }
  return colour;
}

// Connected components of faces with equal labels (−1 included: the solid charts).
std::vector<Chart> MakeCharts(const dense::TriangleMesh& mesh,
                              const std::vector<std::array<int, 3>>& adj, const Labelling& labels,
                              std::vector<int>* chart_of_face) {
  const int n = static_cast<int>(mesh.faces.size());
  chart_of_face->assign(n, -1);
  std::vector<Chart> charts;
  std::vector<int> stack;
  for (int seed = 0; seed < n; ++seed) {
    if ((*chart_of_face)[seed] >= 0) continue;
    const int id = static_cast<int>(charts.size());
    Chart chart;
    chart.view = labels.view[seed];
    stack.assign(1, seed);
    (*chart_of_face)[seed] = id;
    while (!stack.empty()) {
      const int f = stack.back();
      stack.pop_back();
      chart.faces.push_back(f);
      for (int g : adj[f]) {
        if (g >= 0 && (*chart_of_face)[g] < 0 && labels.view[g] == chart.view) {
          (*chart_of_face)[g] = id;
          stack.push_back(g);
        }
      }
    }
    std::sort(chart.faces.begin(), chart.faces.end());
    for (int f : chart.faces) {
      for (uint32_t v : mesh.faces[f]) LocalIndex(&chart, v);
    }
    charts.push_back(std::move(chart));
  }
  return charts;
}

// Cuts the chart's image region (+ padding) out of its view, downscaled to min_texel_size_m.
void CutPatch(const TextureOptions& options, double min_texel_size_m,
              const dense::TriangleMesh& mesh, const TextureView& view,
              const std::vector<std::vector<FaceCandidate>>& cand, Chart* chart) {
  chart->image_px.resize(chart->vertices.size());
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = -lo;
  for (size_t i = 0; i < chart->vertices.size(); ++i) {
    // Every corner of a candidate face projects inside the image (FaceCandidates).
    const auto p =
        sfm::ProjectWorldPoint(view.intrinsics, view.pose, mesh.vertices[chart->vertices[i]]);
    chart->image_px[i] = p ? *p : Eigen::Vector2d::Zero();
    lo = lo.cwiseMin(chart->image_px[i]);
    hi = hi.cwiseMax(chart->image_px[i]);
  }
  // Metres per pixel of the view on the chart: median over its faces of √(area m² / area px²).
  std::vector<double> texel;
  for (int f : chart->faces) {
    const auto& face = mesh.faces[f];
    const double area_m = 0.5 * (mesh.vertices[face[1]] - mesh.vertices[face[0]])
                                    .cross(mesh.vertices[face[2]] - mesh.vertices[face[0]])
                                    .norm();
    const FaceCandidate* c = CandidateOf(cand[f], chart->view);
    if (c && c->area_px > 0) texel.push_back(std::sqrt(area_m / c->area_px));
  }
  double scale = 1.0;
  if (!texel.empty()) {
    std::nth_element(texel.begin(), texel.begin() + texel.size() / 2, texel.end());
    const double t = texel[texel.size() / 2];
    if (t < min_texel_size_m) scale = t / min_texel_size_m;
  }
  const int max_side = options.max_atlas_size_px;
  cv::Rect roi;
  for (int attempt = 0;; ++attempt) {
    const double pad = options.padding_px / scale;
    const int x0 = static_cast<int>(std::floor(lo.x() - pad)),
              y0 = static_cast<int>(std::floor(lo.y() - pad));
    const int x1 = static_cast<int>(std::ceil(hi.x() + pad)),
              y1 = static_cast<int>(std::ceil(hi.y() + pad));
    roi = cv::Rect(x0, y0, std::max(1, x1 - x0), std::max(1, y1 - y0));
    if (std::max(roi.width, roi.height) * scale <= max_side || attempt > 50) break;
    scale *= 0.9;  // a chart wider than an atlas is shrunk until it fits
  }
  // The part of the ROI outside the image is filled by replicating its border.
  const cv::Rect inside = roi & cv::Rect(0, 0, view.image.cols, view.image.rows);
  cv::Mat source;
  cv::copyMakeBorder(view.image(inside), source, inside.y - roi.y,
                     roi.y + roi.height - inside.y - inside.height, inside.x - roi.x,
                     roi.x + roi.width - inside.x - inside.width, cv::BORDER_REPLICATE);
  const int pw = std::clamp(static_cast<int>(std::lround(roi.width * scale)), 1, max_side);
  const int ph = std::clamp(static_cast<int>(std::lround(roi.height * scale)), 1, max_side);
  if (pw == roi.width && ph == roi.height) {
    chart->patch = source.clone();
  } else {
    cv::resize(source, chart->patch, cv::Size(pw, ph), 0, 0, cv::INTER_AREA);
  }
  // cv::resize maps pixel corners by the ratio of the sizes (half-pixel centres), so the
  // block-convention coordinates scale exactly.
  const double sx = double(pw) / roi.width, sy = double(ph) / roi.height;
  chart->patch_px.resize(chart->vertices.size());
  for (size_t i = 0; i < chart->vertices.size(); ++i) {
    chart->patch_px[i] = Eigen::Vector2f(static_cast<float>((chart->image_px[i].x() - roi.x) * sx),
                                         static_cast<float>((chart->image_px[i].y() - roi.y) * sy));
  }
}

// A solid chart: a 4×4 block of one colour; every face maps onto the same small triangle in it.
constexpr int kSolidSize = 4;
void SolidPatch(const Eigen::Vector3f& rgb, Chart* chart) {
  const cv::Scalar bgr(rgb.z() * 255, rgb.y() * 255, rgb.x() * 255);
  chart->patch = cv::Mat(kSolidSize, kSolidSize, CV_8UC3, bgr);
}

// Global seam levelling (texture.h step 5): per-(vertex, chart) colour offsets, least squares.
void LevelSeams(const TextureOptions& options, const dense::TriangleMesh& mesh,
                const std::vector<TextureView>& views, const std::vector<std::array<int, 3>>& adj,
                const std::vector<int>& chart_of_face, std::vector<Chart>* charts,
                AtlasSummary* summary) {
  // Unknown index of (mesh vertex, chart): offset[chart] + local index.
  std::vector<int> offset(charts->size() + 1, 0);
  for (size_t c = 0; c < charts->size(); ++c) {
    offset[c + 1] = offset[c] + ((*charts)[c].view >= 0 ? (int)(*charts)[c].vertices.size() : 0);
  }
  const int n = offset.back();
  if (n == 0) return;
  auto unknown = [&](int chart, uint32_t v) {
    return offset[chart] + (*charts)[chart].local.at(v);
  };

  // Colour samples along seam edges, weighted towards the nearer end vertex.
  std::vector<Eigen::Vector3d> f_sum(n, Eigen::Vector3d::Zero());
  std::vector<double> f_weight(n, 0);
  std::set<std::tuple<uint32_t, int, int>> seam;  // (vertex, chart a, chart b), a < b
  for (int f = 0; f < static_cast<int>(mesh.faces.size()); ++f) {
    const int cf = chart_of_face[f];
    if ((*charts)[cf].view < 0) continue;
    for (int e = 0; e < 3; ++e) {
      const int g = adj[f][e];
      if (g < f) continue;  // each seam edge once (and borders skipped)
      const int cg = chart_of_face[g];
      if (cg == cf || (*charts)[cg].view < 0) continue;
      const uint32_t a = mesh.faces[f][e], b = mesh.faces[f][(e + 1) % 3];
      for (int k = 0; k <= 4; ++k) {
        const double t = k / 4.0;
        const Eigen::Vector3d x = (1 - t) * mesh.vertices[a] + t * mesh.vertices[b];
        for (int c : {cf, cg}) {
          const TextureView& view = views[(*charts)[c].view];
          const auto p = sfm::ProjectWorldPoint(view.intrinsics, view.pose, x);
          if (!p) continue;
          const Eigen::Vector3d rgb = SampleRgb(view.image, *p).cast<double>() * 255.0;
          f_sum[unknown(c, a)] += (1 - t) * rgb;
          f_weight[unknown(c, a)] += 1 - t;
          f_sum[unknown(c, b)] += t * rgb;
          f_weight[unknown(c, b)] += t;
        }
      }
      seam.insert({a, std::min(cf, cg), std::max(cf, cg)});
      seam.insert({b, std::min(cf, cg), std::max(cf, cg)});
    }
  }
  // Normal equations of Σ_seam (f_a + g_a − f_b − g_b)² + μ Σ_edges (g_i − g_j)² + ε Σ g²; the
  // small ε fixes the offsets of charts without seams at 0.
  const double mu = options.levelling_smoothness, epsilon = 1e-4;
  std::vector<Eigen::Triplet<double>> triplets;
  Eigen::MatrixXd rhs = Eigen::MatrixXd::Zero(n, 3);
  std::vector<std::array<int, 2>> rows;
  std::vector<Eigen::Vector3d> gaps;
  for (const auto& [v, ca, cb] : seam) {
    const int ia = unknown(ca, v), ib = unknown(cb, v);
    if (f_weight[ia] <= 0 || f_weight[ib] <= 0) continue;
    rows.push_back({ia, ib});
    gaps.push_back(f_sum[ib] / f_weight[ib] - f_sum[ia] / f_weight[ia]);  // f_b − f_a
  }
  if (rows.empty()) return;
  // Exposure differences between views are smooth and moderate; a gap far above the typical
  // one is a real edge the seam runs along (a window frame) or a misregistration at a depth
  // step, and levelling it would smear a false gradient over both charts. Such constraints are
  // left out: gaps above max(3 × median, 15 grey levels).
  std::vector<double> norms;
  for (const auto& g : gaps) norms.push_back(g.norm());
  std::vector<double> sorted = norms;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double limit = std::max(3 * sorted[sorted.size() / 2], 15.0);
  size_t kept = 0;
  for (size_t r = 0; r < rows.size(); ++r) {
    if (norms[r] > limit) {
      ++summary->seam_outliers;
      continue;
    }
    const auto [ia, ib] = rows[r];
    const Eigen::Vector3d gap = gaps[r];
    triplets.push_back({ia, ia, 1});
    triplets.push_back({ib, ib, 1});
    triplets.push_back({ia, ib, -1});
    triplets.push_back({ib, ia, -1});
    rhs.row(ia) += gap.transpose();
    rhs.row(ib) -= gap.transpose();
    rows[kept] = rows[r];
    gaps[kept] = gap;
    ++kept;
  }
  rows.resize(kept);
  gaps.resize(kept);
  if (rows.empty()) return;
  for (size_t c = 0; c < charts->size(); ++c) {
    const Chart& chart = (*charts)[c];
    if (chart.view < 0) continue;
    for (int f : chart.faces) {
      for (int e = 0; e < 3; ++e) {
        const int i = unknown(c, mesh.faces[f][e]), j = unknown(c, mesh.faces[f][(e + 1) % 3]);
        triplets.push_back({i, i, mu});
        triplets.push_back({j, j, mu});
        triplets.push_back({i, j, -mu});
        triplets.push_back({j, i, -mu});
      }
    }
  }
  for (int i = 0; i < n; ++i) triplets.push_back({i, i, epsilon});
  Eigen::SparseMatrix<double> normal(n, n);
  normal.setFromTriplets(triplets.begin(), triplets.end());
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> solver(normal);
  if (solver.info() != Eigen::Success) return;  // cannot happen for an SPD matrix; keep colours
  const Eigen::MatrixXd g = solver.solve(rhs);
  double before = 0, after = 0;
  for (size_t r = 0; r < rows.size(); ++r) {
    before += gaps[r].squaredNorm();
    after += (gaps[r] - (g.row(rows[r][0]) - g.row(rows[r][1])).transpose()).squaredNorm();
  }
  summary->seam_vertices = static_cast<int>(rows.size());
  summary->seam_rms_before = std::sqrt(before / (3.0 * rows.size()));
  summary->seam_rms_after = std::sqrt(after / (3.0 * rows.size()));

  // Offsets interpolated over each triangle's texels, spread a few texels beyond the triangles
  // (into the padding) so bilinear and mip-mapped samples at chart borders see them too.
  tbb::parallel_for(size_t{0}, charts->size(), [&](size_t c) {
    Chart& chart = (*charts)[c];
    if (chart.view < 0) return;
    const int w = chart.patch.cols, h = chart.patch.rows;
    cv::Mat add(h, w, CV_32FC3, cv::Scalar::all(0));
    cv::Mat covered(h, w, CV_8U, cv::Scalar(0));
    for (int f : chart.faces) {
      std::array<Eigen::Vector2f, 3> p;
      std::array<Eigen::Vector3f, 3> o;
      for (int k = 0; k < 3; ++k) {
        const int li = chart.local.at(mesh.faces[f][k]);
        p[k] = chart.patch_px[li];
        o[k] = g.row(offset[c] + li).transpose().cast<float>();
      }
      const float det =
          (p[1] - p[0]).x() * (p[2] - p[0]).y() - (p[1] - p[0]).y() * (p[2] - p[0]).x();
      if (std::abs(det) < 1e-12f) continue;
      const int x0 = std::max(0, (int)std::floor(std::min({p[0].x(), p[1].x(), p[2].x()})));
      const int x1 = std::min(w - 1, (int)std::ceil(std::max({p[0].x(), p[1].x(), p[2].x()})));
      const int y0 = std::max(0, (int)std::floor(std::min({p[0].y(), p[1].y(), p[2].y()})));
      const int y1 = std::min(h - 1, (int)std::ceil(std::max({p[0].y(), p[1].y(), p[2].y()})));
      for (int y = y0; y <= y1; ++y) {
        for (int x = x0; x <= x1; ++x) {
          const Eigen::Vector2f q(x + 0.5f, y + 0.5f);
          const Eigen::Vector2f d = q - p[0];
          const float b1 = (d.x() * (p[2] - p[0]).y() - d.y() * (p[2] - p[0]).x()) / det;
          const float b2 = ((p[1] - p[0]).x() * d.y() - (p[1] - p[0]).y() * d.x()) / det;
          const float b0 = 1 - b1 - b2;
          if (b0 < -1e-4f || b1 < -1e-4f || b2 < -1e-4f) continue;
          const Eigen::Vector3f v = b0 * o[0] + b1 * o[1] + b2 * o[2];  // RGB
          add.at<cv::Vec3f>(y, x) = cv::Vec3f(v.z(), v.y(), v.x());
          covered.at<uint8_t>(y, x) = 1;
        }
      }
    }
    // Uncovered texels next to covered ones take their neighbours' mean, ring by ring. Texels
    // of chart vertices are seeded first so that tiny triangles with no texel centre inside
    // still bring their offsets.
    for (size_t li = 0; li < chart.vertices.size(); ++li) {
      const int x = std::clamp((int)std::floor(chart.patch_px[li].x()), 0, w - 1);
      const int y = std::clamp((int)std::floor(chart.patch_px[li].y()), 0, h - 1);
      if (covered.at<uint8_t>(y, x)) continue;
      const Eigen::Vector3f v = g.row(offset[c] + li).transpose().cast<float>();
      add.at<cv::Vec3f>(y, x) = cv::Vec3f(v.z(), v.y(), v.x());
      covered.at<uint8_t>(y, x) = 1;
    }
    for (int ring = 0; ring < options.padding_px + 2; ++ring) {
      cv::Mat next = covered.clone();
      for (int y = 0; y < h; ++y) {
        for (int x = 0; x < w; ++x) {
          if (covered.at<uint8_t>(y, x)) continue;
          cv::Vec3f sum(0, 0, 0);
          int k = 0;
          for (auto [dx, dy] : {std::pair{1, 0}, {-1, 0}, {0, 1}, {0, -1}}) {
            const int xx = x + dx, yy = y + dy;
            if (xx < 0 || yy < 0 || xx >= w || yy >= h || !covered.at<uint8_t>(yy, xx)) continue;
            sum += add.at<cv::Vec3f>(yy, xx);
            ++k;
          }
          if (k > 0) {
            add.at<cv::Vec3f>(y, x) = sum / static_cast<float>(k);
            next.at<uint8_t>(y, x) = 1;
          }
        }
      }
      covered = next;
    }
    cv::Mat patch;
    chart.patch.convertTo(patch, CV_32FC3);
    patch += add;
    patch.convertTo(chart.patch, CV_8UC3);  // saturating
  });
}

// A seam edge as one chart sees it: mesh vertices a, b, shared with chart `other` across it.
struct SeamEdge {
  uint32_t a = 0, b = 0;
  int other = 0;
};

// Per chart, its edges to other textured charts (each seam is listed once from each side).
std::vector<std::vector<SeamEdge>> SeamEdges(const dense::TriangleMesh& mesh,
                                             const std::vector<std::array<int, 3>>& adj,
                                             const std::vector<int>& chart_of_face,
                                             const std::vector<Chart>& charts) {
  std::vector<std::vector<SeamEdge>> edges(charts.size());
  for (int f = 0; f < static_cast<int>(mesh.faces.size()); ++f) {
    const int cf = chart_of_face[f];
    if (charts[cf].view < 0) continue;
    for (int e = 0; e < 3; ++e) {
      const int g = adj[f][e];
      if (g < 0) continue;
      const int cg = chart_of_face[g];
      if (cg == cf || charts[cg].view < 0) continue;
      edges[cf].push_back({mesh.faces[f][e], mesh.faces[f][(e + 1) % 3], cg});
    }
  }
  return edges;
}

// Calls visit(point in chart c's patch, RGB gap other − own in 0..255) along chart c's seam
// edges, about two per texel, reading the patches `patches` (one per chart).
template <typename Visit>
void ForEachSeamSample(const std::vector<Chart>& charts, const std::vector<cv::Mat>& patches,
                       const std::vector<SeamEdge>& edges, size_t c, Visit&& visit) {
  const Chart& chart = charts[c];
  for (const SeamEdge& e : edges) {
    const Chart& other = charts[e.other];
    const Eigen::Vector2d a = chart.patch_px[chart.local.at(e.a)].cast<double>(),
                          b = chart.patch_px[chart.local.at(e.b)].cast<double>();
    const Eigen::Vector2d oa = other.patch_px[other.local.at(e.a)].cast<double>(),
                          ob = other.patch_px[other.local.at(e.b)].cast<double>();
    const int n = std::clamp(static_cast<int>(std::ceil(2 * (b - a).norm())), 2, 4096);
    for (int k = 0; k < n; ++k) {
      const double t = (k + 0.5) / n;
      const Eigen::Vector2d p = (1 - t) * a + t * b, q = (1 - t) * oa + t * ob;
      const Eigen::Vector3f gap =
          (SampleRgb(patches[e.other], q) - SampleRgb(patches[c], p)) * 255.f;
      visit(p, gap);
    }
  }
}

// Step 5b (texture.h): local blending at patch borders. Each chart's seam texels are pulled
// halfway to the other side, and that correction is spread into the chart as a harmonic field
// that falls to 0 at blend_width_px texels from the seam (successive over-relaxation on the
// strip). Adding a harmonic field keeps the chart's own gradients: Poisson editing with the
// chart as guidance.
void BlendSeams(const TextureOptions& options, const dense::TriangleMesh& mesh,
                const std::vector<std::array<int, 3>>& adj, const std::vector<int>& chart_of_face,
                std::vector<Chart>* charts, AtlasSummary* summary) {
  const std::vector<std::vector<SeamEdge>> edges = SeamEdges(mesh, adj, chart_of_face, *charts);
  std::vector<cv::Mat> before(charts->size());
  for (size_t c = 0; c < charts->size(); ++c) before[c] = (*charts)[c].patch.clone();
  const float max_gap = static_cast<float>(options.max_blend_gap);
  // The gap at the seams, on the same samples before and after, those that blending treats
  // (gap ≤ max_blend_gap before; the others are left as they are and would only add noise).
  std::vector<char> treated;
  auto seam_rms = [&](const std::vector<cv::Mat>& patches, bool first) {
    double sum = 0;
    size_t n = 0, i = 0;
    for (size_t c = 0; c < charts->size(); ++c) {
      ForEachSeamSample(*charts, patches, edges[c], c,
                        [&](const Eigen::Vector2d&, const Eigen::Vector3f& gap) {
                          if (first) treated.push_back(gap.norm() <= max_gap);
                          if (treated[i++]) {
                            sum += gap.squaredNorm();
                            ++n;
                          }
                        });
    }
    return n > 0 ? std::sqrt(sum / (3.0 * n)) : 0.0;
  };
  summary->blend_rms_before = seam_rms(before, true);

  std::vector<int> changed(charts->size(), 0), left_out(charts->size(), 0);
  const int width = options.blend_width_px;
  tbb::parallel_for(size_t{0}, charts->size(), [&](size_t c) {
    Chart& chart = (*charts)[c];
    if (chart.view < 0 || edges[c].empty()) return;
    const int w = chart.patch.cols, h = chart.patch.rows;
    cv::Mat sum(h, w, CV_32FC3, cv::Scalar::all(0));
    cv::Mat count(h, w, CV_32F, cv::Scalar(0));
    ForEachSeamSample(*charts, before, edges[c], c,
                      [&](const Eigen::Vector2d& p, const Eigen::Vector3f& gap) {
                        if (gap.norm() > max_gap) {
                          ++left_out[c];
                          return;
                        }
                        const int x = std::clamp(static_cast<int>(std::floor(p.x())), 0, w - 1);
                        const int y = std::clamp(static_cast<int>(std::floor(p.y())), 0, h - 1);
                        sum.at<cv::Vec3f>(y, x) += 0.5f * cv::Vec3f(gap.z(), gap.y(), gap.x());
                        count.at<float>(y, x) += 1;
                      });
    cv::Mat not_seam(h, w, CV_8U, cv::Scalar(255));
    cv::Mat correction(h, w, CV_32FC3, cv::Scalar::all(0));
    bool any = false;
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        const float n = count.at<float>(y, x);
        if (n <= 0) continue;
        correction.at<cv::Vec3f>(y, x) = sum.at<cv::Vec3f>(y, x) / n;
        not_seam.at<uint8_t>(y, x) = 0;
        any = true;
      }
    }
    if (!any) return;
    cv::Mat distance;  // to the nearest seam texel
    cv::distanceTransform(not_seam, distance, cv::DIST_L2, cv::DIST_MASK_PRECISE);
    std::vector<cv::Point> strip;  // free texels; seam texels fixed, texels ≥ width away fixed at 0
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        if (not_seam.at<uint8_t>(y, x) && distance.at<float>(y, x) < width) strip.push_back({x, y});
      }
    }
    constexpr float kOmega = 1.8f;
    const int max_sweeps = 20 * width;
    for (int sweep = 0; sweep < max_sweeps; ++sweep) {
      float largest = 0;
      for (const cv::Point& q : strip) {
        cv::Vec3f mean(0, 0, 0);
        int k = 0;
        for (auto [dx, dy] : {std::pair{1, 0}, {-1, 0}, {0, 1}, {0, -1}}) {
          const int x = q.x + dx, y = q.y + dy;
          if (x < 0 || y < 0 || x >= w || y >= h) continue;  // patch border: no flux
          mean += correction.at<cv::Vec3f>(y, x);
          ++k;
        }
        cv::Vec3f& value = correction.at<cv::Vec3f>(q.y, q.x);
        const cv::Vec3f step = kOmega * (mean / static_cast<float>(k) - value);
        value += step;
        largest = std::max({largest, std::abs(step[0]), std::abs(step[1]), std::abs(step[2])});
      }
      if (largest < 0.05f) break;
    }
    cv::Mat patch;
    chart.patch.convertTo(patch, CV_32FC3);
    patch += correction;
    patch.convertTo(chart.patch, CV_8UC3);  // saturating
    cv::Mat diff, per_texel;
    cv::absdiff(chart.patch, before[c], diff);
    cv::reduce(diff.reshape(1, h * w), per_texel, 1, cv::REDUCE_MAX);
    changed[c] = cv::countNonZero(per_texel);
  });
  for (size_t c = 0; c < charts->size(); ++c) {
    summary->blend_texels += changed[c];
    summary->blend_gaps_left_out += left_out[c];
  }
  std::vector<cv::Mat> after(charts->size());
  for (size_t c = 0; c < charts->size(); ++c) after[c] = (*charts)[c].patch;
  summary->blend_rms_after = seam_rms(after, false);
}

// Shelf packing, tallest first, into atlases of at most max_side²; returns the atlas sizes.
std::vector<std::array<int, 2>> Pack(int max_side, std::vector<Chart>* charts) {
  std::vector<int> order(charts->size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return (*charts)[a].patch.rows > (*charts)[b].patch.rows; });
  double area = 0;
  int widest = 1;
  for (const Chart& c : *charts) {
    area += double(c.patch.cols) * c.patch.rows;
    widest = std::max(widest, c.patch.cols);
  }
  // Square-ish first atlas; width a multiple of 4 (JPEG blocks and GPU row alignment).
  int width = std::max(widest, static_cast<int>(std::ceil(std::sqrt(area * 1.1))));
  width = std::min(max_side, (width + 3) / 4 * 4);
  std::vector<std::array<int, 2>> sizes = {{width, 0}};
  int x = 0, y = 0, shelf = 0;
  for (int i : order) {
    Chart& c = (*charts)[i];
    if (x + c.patch.cols > width) {
      x = 0;
      y += shelf;
      shelf = 0;
    }
    if (y + c.patch.rows > max_side) {
      sizes.back()[1] = y;
      sizes.push_back({width, 0});
      x = y = shelf = 0;
    }
    c.atlas = static_cast<int>(sizes.size()) - 1;
    c.x = x;
    c.y = y;
    x += c.patch.cols;
    shelf = std::max(shelf, c.patch.rows);
    sizes.back()[1] = std::max(sizes.back()[1], y + shelf);
  }
  for (auto& s : sizes) s[1] = std::max(4, (s[1] + 3) / 4 * 4);
  return sizes;
}

}  // namespace

absl::StatusOr<exporter::ExportMesh> BuildTexturedMesh(
    const TextureOptions& options, double min_texel_size_m, const dense::TriangleMesh& mesh,
    const std::vector<TextureView>& views, const std::vector<std::array<int, 3>>& adj,
    const std::vector<std::vector<FaceCandidate>>& candidates, const Labelling& labels,
    AtlasSummary* summary) {
  *summary = AtlasSummary();
  if (mesh.faces.empty()) return absl::InvalidArgumentError("texture: the mesh has no faces");
  std::vector<int> chart_of_face;
  std::vector<Chart> charts = MakeCharts(mesh, adj, labels, &chart_of_face);
  const std::vector<Eigen::Vector3f> flat = FlatColours(adj, candidates, labels);
  tbb::parallel_for(size_t{0}, charts.size(), [&](size_t c) {
    Chart& chart = charts[c];
    if (chart.view >= 0) {
      CutPatch(options, min_texel_size_m, mesh, views[chart.view], candidates, &chart);
    } else {
      Eigen::Vector3f mean = Eigen::Vector3f::Zero();
      for (int f : chart.faces) mean += flat[f];
      SolidPatch(mean / static_cast<float>(chart.faces.size()), &chart);
    }
  });
  for (const Chart& c : charts) {
    ++(c.view >= 0 ? summary->charts : summary->solid_charts);
  }
  if (options.seam_levelling) {
    LevelSeams(options, mesh, views, adj, chart_of_face, &charts, summary);
  }
  if (options.seam_blending) {
    BlendSeams(options, mesh, adj, chart_of_face, &charts, summary);
  }
  const std::vector<std::array<int, 2>> sizes = Pack(options.max_atlas_size_px, &charts);

  exporter::ExportMesh out;
  out.vertices = mesh.vertices;
  out.faces = mesh.faces;
  out.corner_uv.resize(mesh.faces.size());
  out.face_texture.resize(mesh.faces.size());
  std::vector<cv::Mat> atlases;
  for (const auto& s : sizes) atlases.emplace_back(s[1], s[0], CV_8UC3, cv::Scalar::all(128));
  double used = 0;
  for (const Chart& c : charts) {
    c.patch.copyTo(atlases[c.atlas](cv::Rect(c.x, c.y, c.patch.cols, c.patch.rows)));
    used += double(c.patch.cols) * c.patch.rows;
    const float w = static_cast<float>(sizes[c.atlas][0]),
                h = static_cast<float>(sizes[c.atlas][1]);
    for (int f : c.faces) {
      out.face_texture[f] = static_cast<uint32_t>(c.atlas);
      for (int k = 0; k < 3; ++k) {
        Eigen::Vector2f p;
        if (c.view >= 0) {
          p = c.patch_px[c.local.at(mesh.faces[f][k])];
        } else {
          // Inside the solid block, away from its border: (1, 1), (3, 1), (1, 3).
          p = Eigen::Vector2f(k == 1 ? 3.f : 1.f, k == 2 ? 3.f : 1.f);
        }
        out.corner_uv[f][k] = Eigen::Vector2f((c.x + p.x()) / w, (c.y + p.y()) / h);
      }
    }
  }
  double total = 0;
  for (size_t a = 0; a < atlases.size(); ++a) {
    exporter::TextureImage image;
    try {
      if (!cv::imencode(".jpg", atlases[a], image.encoded,
                        {cv::IMWRITE_JPEG_QUALITY, options.jpeg_quality})) {
        return absl::InternalError(absl::StrCat("texture: JPEG encoding of atlas ", a, " failed"));
      }
    } catch (const cv::Exception& e) {
      return absl::InternalError(
          absl::StrCat("texture: JPEG encoding of atlas ", a, ": ", e.what()));
    }
    summary->jpeg_bytes += image.encoded.size();
    out.textures.push_back(std::move(image));
    total += double(sizes[a][0]) * sizes[a][1];
  }
  summary->atlases = static_cast<int>(atlases.size());
  summary->atlas_size_px = sizes;
  summary->texel_fill = total > 0 ? used / total : 0;
  return out;
}

}  // namespace citymesh::texture
