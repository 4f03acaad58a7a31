#include "tests/sim/external.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "tests/sim/simulate.h"

namespace citymesh::sim {

bool Footprint::Cell(const Vec2& xy, int* x, int* y) const {
  const double fx = (xy.x() - min.x()) / cell_m, fy = (xy.y() - min.y()) / cell_m;
  if (!(fx >= 0 && fy >= 0 && fx < nx && fy < ny)) return false;
  *x = static_cast<int>(fx), *y = static_cast<int>(fy);
  return true;
}

Footprint CastFootprint(const Scene& scene, const Tracer& tracer, double cell_m,
                        double building_width_m) {
  Footprint fp;
  const Box3& e = scene.extent;
  fp.cell_m = cell_m;
  fp.min = e.min.head<2>();
  fp.nx = std::max(1, static_cast<int>(std::ceil((e.max.x() - e.min.x()) / cell_m)));
  fp.ny = std::max(1, static_cast<int>(std::ceil((e.max.y() - e.min.y()) / cell_m)));
  const size_t n = static_cast<size_t>(fp.nx) * fp.ny;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  fp.top_z.assign(n, nan);
  fp.normal_z.assign(n, 0.f);
  const double z0 = e.max.z() + 5.0;
  tbb::parallel_for(tbb::blocked_range<int>(0, fp.ny), [&](const tbb::blocked_range<int>& rows) {
    for (int y = rows.begin(); y < rows.end(); ++y)
      for (int x = 0; x < fp.nx; ++x) {
        const Vec2 c = fp.Center(x, y);
        const Hit h = tracer.Intersect(Vec3(c.x(), c.y(), z0), -Vec3::UnitZ(), 0.f, 1e6f);
        if (!h.valid) continue;
        fp.top_z[fp.Index(x, y)] = static_cast<float>(z0 - h.t);
        fp.normal_z[fp.Index(x, y)] = static_cast<float>(std::abs(scene.face_normal[h.prim].z()));
      }
  });
  // Terrain: a grey opening (min then max filter) of the top surface removes everything
  // narrower than the kernel (buildings, cars, trees) and keeps slopes; misses count as high so
  // they do not pull the terrain down.
  cv::Mat top(fp.ny, fp.nx, CV_32F);
  const float high = static_cast<float>(z0 + 100.0);
  for (size_t i = 0; i < n; ++i)
    top.at<float>(static_cast<int>(i / fp.nx), static_cast<int>(i % fp.nx)) =
        std::isnan(fp.top_z[i]) ? high : fp.top_z[i];
  const int r = std::max(1, static_cast<int>(std::lround(building_width_m / 2 / cell_m)));
  cv::Mat ground;
  cv::morphologyEx(top, ground, cv::MORPH_OPEN,
                   cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * r + 1, 2 * r + 1)),
                   cv::Point(-1, -1), 1, cv::BORDER_REPLICATE);
  fp.ground_z.resize(n);
  fp.street.assign(n, 0);
  cv::Mat street(fp.ny, fp.nx, CV_8U, cv::Scalar(0));
  for (int y = 0; y < fp.ny; ++y)
    for (int x = 0; x < fp.nx; ++x) {
      const size_t i = fp.Index(x, y);
      fp.ground_z[i] = ground.at<float>(y, x);
      if (!std::isnan(fp.top_z[i]) && fp.normal_z[i] > 0.85f &&
          fp.top_z[i] - fp.ground_z[i] < 0.5f) {
        fp.street[i] = 1;
        street.at<uint8_t>(y, x) = 255;
      }
    }
  cv::Mat dist;
  cv::distanceTransform(street, dist, cv::DIST_L2, cv::DIST_MASK_PRECISE);
  fp.clearance_m.resize(n);
  for (int y = 0; y < fp.ny; ++y)
    for (int x = 0; x < fp.nx; ++x)
      fp.clearance_m[fp.Index(x, y)] = static_cast<float>(dist.at<float>(y, x) * cell_m);
  return fp;
}

namespace {

struct Run {
  Vec2 a, b;  // ends, local xy
  double score = 0, length = 0;
  int order = 0;  // enumeration order: ties resolve the same way in every run
};

double SegmentDistance(const Vec2& p, const Vec2& a, const Vec2& b) {
  const Vec2 d = b - a;
  const double t = std::clamp((p - a).dot(d) / std::max(d.squaredNorm(), 1e-12), 0.0, 1.0);
  return (p - (a + d * t)).norm();
}

double RunDistance(const Run& r, const Path& p) {
  double best = 1e18;
  for (size_t i = 1; i < p.points.size(); ++i) {
    const Vec2 a = p.points[i - 1].head<2>(), b = p.points[i].head<2>();
    for (const Vec2& q : {r.a, r.b, Vec2((r.a + r.b) / 2)})
      best = std::min(best, SegmentDistance(q, a, b));
    best = std::min({best, SegmentDistance(a, r.a, r.b), SegmentDistance(b, r.a, r.b)});
  }
  return best;
}

// Street-surface height at xy (the top hit there), or NaN.
float SurfaceZ(const Footprint& fp, const Vec2& xy) {
  int x, y;
  if (!fp.Cell(xy, &x, &y)) return std::numeric_limits<float>::quiet_NaN();
  return fp.top_z[fp.Index(x, y)];
}

Path RunPath(const Footprint& fp, const Vec2& a, const Vec2& b) {
  Path p;
  const double len = (b - a).norm();
  const int n = std::max(1, static_cast<int>(std::ceil(len / 5.0)));
  for (int k = 0; k <= n; ++k) {
    const Vec2 q = a + (b - a) * (static_cast<double>(k) / n);
    const float z = SurfaceZ(fp, q);
    p.points.emplace_back(q.x(), q.y(), std::isnan(z) ? 0.0 : z);
  }
  return p;
}

}  // namespace

std::vector<Path> FindCorridors(const Footprint& fp, double min_c, double max_c, bool prefer_wide,
                                int count, double min_length_m, double max_length_m,
                                double separation_m, const std::vector<Path>& avoid) {
  const double step = fp.cell_m;
  auto clearance = [&](const Vec2& q) -> float {
    int x, y;
    if (!fp.Cell(q, &x, &y) || !fp.street[fp.Index(x, y)]) return 0.f;
    return fp.clearance_m[fp.Index(x, y)];
  };
  const Vec2 lo = fp.min, hi = fp.min + Vec2(fp.nx * step, fp.ny * step);
  std::vector<Run> runs;
  for (int require_ridge = 1; require_ridge >= 0 && runs.empty(); --require_ridge) {
    int order = 0;
    for (int di = 0; di < 36; ++di) {
      const double ang = di * kPi / 36;
      const Vec2 d(std::cos(ang), std::sin(ang)), nrm(-d.y(), d.x());
      double omin = 1e18, omax = -1e18, tmin = 1e18, tmax = -1e18;
      for (const Vec2& c : {lo, hi, Vec2(lo.x(), hi.y()), Vec2(hi.x(), lo.y())}) {
        omin = std::min(omin, c.dot(nrm)), omax = std::max(omax, c.dot(nrm));
        tmin = std::min(tmin, c.dot(d)), tmax = std::max(tmax, c.dot(d));
      }
      for (double o = omin; o <= omax; o += step) {
        double start = 0, sum = 0;
        int gap = 0, good = 0;
        bool in = false;
        auto close = [&](double t_end) {
          const double len = t_end - start;
          if (in && len >= min_length_m)
            runs.push_back({nrm * o + d * start, nrm * o + d * t_end,
                            prefer_wide ? sum * step : len, len, order++});
          in = false, sum = 0, good = 0;
        };
        double last_good = 0;
        for (double t = tmin; t <= tmax; t += step) {
          const Vec2 q = nrm * o + d * t;
          const float c = clearance(q);
          bool ok = c >= min_c && c < max_c;
          if (ok && require_ridge) {
            const float tol = static_cast<float>(0.35 * step);
            ok = c + tol >= clearance(q + nrm * step) && c + tol >= clearance(q - nrm * step);
          }
          if (ok) {
            if (!in) in = true, start = t;
            sum += c, ++good, gap = 0, last_good = t;
          } else if (in && ++gap > 2) {  // tolerate a cell or two of grid noise
            close(last_good);
          }
        }
        close(last_good);
      }
    }
  }
  std::sort(runs.begin(), runs.end(), [](const Run& a, const Run& b) {
    return a.score != b.score ? a.score > b.score : a.order < b.order;
  });
  std::vector<Path> out;
  std::vector<Path> taken = avoid;
  for (const Run& r : runs) {
    if (static_cast<int>(out.size()) >= count) break;
    bool clash = false;
    for (const Path& p : taken) clash = clash || RunDistance(r, p) < separation_m;
    if (clash) continue;
    Vec2 a = r.a, b = r.b;
    if (r.length > max_length_m) {  // keep the middle
      const Vec2 mid = (a + b) / 2, dir = (b - a).normalized();
      a = mid - dir * (max_length_m / 2), b = mid + dir * (max_length_m / 2);
    }
    out.push_back(RunPath(fp, a, b));
    taken.push_back(RunPath(fp, r.a, r.b));
  }
  return out;
}

std::vector<Vec3> FindGcpSites(const Footprint& fp, int count, double size_m,
                               const std::vector<Path>& near_paths, const Vec2& area_min,
                               const Vec2& area_max) {
  const int half = static_cast<int>(std::ceil(size_m / 2 / fp.cell_m));
  struct Site {
    Vec3 p;
    bool ground;
  };
  std::vector<Site> sites;
  for (int y = half; y + half < fp.ny; ++y)
    for (int x = half; x + half < fp.nx; ++x) {
      const size_t i = fp.Index(x, y);
      const float z = fp.top_z[i];
      if (std::isnan(z) || fp.normal_z[i] < 0.985f) continue;
      const bool ground = fp.street[i] && fp.clearance_m[i] >= size_m + 0.5;
      const bool roof = !fp.street[i] && z - fp.ground_z[i] > 2.5f;
      if (!ground && !roof) continue;
      bool flat = true;
      for (int v = -half; v <= half && flat; ++v)
        for (int u = -half; u <= half && flat; ++u) {
          const size_t j = fp.Index(x + u, y + v);
          flat = !std::isnan(fp.top_z[j]) && std::abs(fp.top_z[j] - z) < 0.02f &&
                 fp.normal_z[j] > 0.985f;
        }
      // Roof targets keep a margin from the roof edge (parapets, the aerial obliques).
      if (flat && roof) {
        const int m = half + static_cast<int>(std::ceil(1.0 / fp.cell_m));
        for (int v = -m; v <= m && flat; v += m)
          for (int u = -m; u <= m && flat; u += m) {
            int xx = std::clamp(x + u, 0, fp.nx - 1), yy = std::clamp(y + v, 0, fp.ny - 1);
            flat = std::abs(fp.top_z[fp.Index(xx, yy)] - z) < 0.02f;
          }
      }
      const Vec2 c = fp.Center(x, y);
      if (flat && (c.array() >= area_min.array()).all() && (c.array() <= area_max.array()).all())
        sites.push_back({Vec3(c.x(), c.y(), z), ground});
    }
  std::vector<Vec3> chosen;
  if (sites.empty() || count <= 0) return chosen;
  // Beside each terrestrial path, a third and two thirds along it, 4 m to alternating sides:
  // ground targets the MMS / backpack cameras pass close to.
  int side = 1;
  for (const Path& p : near_paths) {
    const double len = p.Length();
    for (double f : {1.0 / 3, 2.0 / 3}) {
      if (static_cast<int>(chosen.size()) >= count) break;
      Vec3 tangent;
      const Vec3 at = p.At(f * len, &tangent);
      const Vec2 lateral = Vec2(-tangent.y(), tangent.x()).normalized() * (4.0 * side);
      side = -side;
      const Vec2 want = at.head<2>() + lateral;
      double best = 3.0;  // no further than this from the wanted spot
      const Site* pick = nullptr;
      for (const Site& s : sites)
        if (s.ground && (s.p.head<2>() - want).norm() < best)
          best = (s.p.head<2>() - want).norm(), pick = &s;
      if (pick) chosen.push_back(pick->p);
    }
  }
  if (chosen.empty()) {  // start from the site nearest the middle of the footprint
    const Vec2 mid = fp.min + Vec2(fp.nx, fp.ny) * (fp.cell_m / 2);
    const Site* pick = &sites.front();
    for (const Site& s : sites)
      if ((s.p.head<2>() - mid).norm() < (pick->p.head<2>() - mid).norm()) pick = &s;
    chosen.push_back(pick->p);
  }
  // Farthest-point sampling over all sites (ground and roofs) for an even spread.
  std::vector<double> nearest(sites.size(), 1e18);
  for (size_t k = 0; k < sites.size(); ++k)
    for (const Vec3& c : chosen)
      nearest[k] = std::min(nearest[k], (sites[k].p.head<2>() - c.head<2>()).norm());
  while (static_cast<int>(chosen.size()) < count) {
    size_t best = 0;
    for (size_t k = 1; k < sites.size(); ++k)
      if (nearest[k] > nearest[best]) best = k;
    if (nearest[best] < 2 * size_m) break;  // no room for another target
    chosen.push_back(sites[best].p);
    for (size_t k = 0; k < sites.size(); ++k)
      nearest[k] = std::min(nearest[k], (sites[k].p.head<2>() - sites[best].p.head<2>()).norm());
  }
  return chosen;
}

namespace {

void ReadPathsFile(const std::string& paths_file, const Scene& scene, const Tracer& tracer,
                   Preset* preset);

// Without a paths file: the car along the widest free corridors (a street's middle, clearance
// 3-15 m), the walker along narrower ones (alleys, passages: clearance 0.9-3 m); when a scene has
// no narrow corridor the walker follows the first car path 2 m from its kerb-side wall.
void PlanAutomaticPaths(const Footprint& fp, int count, double max_length_m, Preset* p) {
  const std::vector<Path> mms = FindCorridors(fp, 3.0, 15.0, true, count, 10.0, max_length_m, 8.0);
  for (const Path& path : mms) p->mms.runs.push_back({path, 0.0, path.Length()});
  std::vector<Path> walk = FindCorridors(fp, 0.9, 3.0, false, count, 6.0, max_length_m, 3.0, mms);
  if (walk.empty() && !mms.empty()) {
    // Sidewalk fallback: shift the car path sideways to 2 m from the wall on its left.
    const Path& m = mms.front();
    const Vec3 d = (m.points.back() - m.points.front()).normalized();
    const Vec2 left(-d.y(), d.x());
    const Vec2 mid = ((m.points.front() + m.points.back()) / 2).head<2>();
    int x, y;
    if (fp.Cell(mid, &x, &y)) {
      const double shift = std::max(0.0, fp.clearance_m[fp.Index(x, y)] - 2.0);
      Path side;
      for (const Vec3& q : m.points) {
        const Vec2 s = q.head<2>() + left * shift;
        int sx, sy;
        if (!fp.Cell(s, &sx, &sy) || !fp.street[fp.Index(sx, sy)]) continue;
        side.points.emplace_back(s.x(), s.y(), fp.top_z[fp.Index(sx, sy)]);
      }
      if (side.points.size() >= 2) walk.push_back(side);
    }
  }
  for (const Path& path : walk) p->backpack.runs.push_back({path, 0.0, path.Length()});
}

// A 2x2 checker target lying 4 mm above a flat site, as in the procedural city.
void AddGcpTarget(Scene* s, const std::string& id, const std::string& role, const Vec3& c,
                  double size_m) {
  const uint32_t decal = static_cast<uint32_t>(s->decals.size());
  s->decals.push_back(
      {c + Vec3(0, 0, 0.004), Vec3::UnitX(), Vec3::UnitY(), size_m / 2, size_m / 2, decal});
  const double h = size_m / 2;
  const uint32_t v0 = static_cast<uint32_t>(s->vertices.size());
  for (const Vec2& q : {Vec2(-h, -h), Vec2(h, -h), Vec2(h, h), Vec2(-h, h)})
    s->vertices.push_back(c + Vec3(q.x(), q.y(), 0.004));
  for (const std::array<uint32_t, 3>& f :
       {std::array<uint32_t, 3>{v0, v0 + 1, v0 + 2}, std::array<uint32_t, 3>{v0, v0 + 2, v0 + 3}}) {
    s->faces.push_back(f);
    s->face_material.push_back(Material::kGcpTarget);
    s->face_param.push_back(decal);
    s->face_region.push_back(Scene::kNoRegion);
    s->face_normal.push_back(Vec3::UnitZ());
    if (!s->face_texture.empty()) {
      s->face_texture.push_back(-1);
      s->face_uv_px.push_back({Vec2::Zero(), Vec2::Zero(), Vec2::Zero()});
      s->face_texel_m.push_back(1e9f);
    }
  }
  s->gcps.push_back({id, role, c, Vec3::UnitZ(), size_m, decal});
}

}  // namespace

Preset MakeExternalPreset(const std::string& name, Scene* scene_io, const std::string& paths_file) {
  Scene& scene = *scene_io;
  Preset p;
  p.name = name;
  const bool tiny = name == "tiny";
  p.aerial.width = tiny ? 640 : 800, p.aerial.height = tiny ? 480 : 600;
  p.aerial.fx = tiny ? 800 : 1000;
  p.mms.width = p.backpack.width = tiny ? 512 : 640;
  p.mms.height = p.backpack.height = tiny ? 384 : 480;
  p.mms.fx = tiny ? 330 : 420, p.backpack.fx = tiny ? 290 : 360;
  p.mms.spacing_m = 3.0, p.mms.speed_mps = 8.0;
  p.backpack.spacing_m = tiny ? 3.0 : 1.0, p.backpack.speed_mps = 1.1;
  p.aerial.start_utc = "2016-11-07T02:31:05Z";
  p.mms.start_utc = "2019-05-21T06:12:40Z";
  p.backpack.start_utc = "2019-05-22T01:45:10Z";
  const Box3& e = scene.extent;
  p.aerial.height_m = std::max(120.0, e.max.z() + 60.0);
  const double gsd = p.aerial.height_m / p.aerial.fx;
  const double base = p.aerial.height * gsd * (1 - p.aerial.forward_overlap);
  const double gap = p.aerial.width * gsd * (1 - p.aerial.side_overlap);
  p.aerial.center = Vec2(0.5 * (e.min.x() + e.max.x()), 0.5 * (e.min.y() + e.max.y()));
  p.aerial.stations_per_strip = static_cast<int>(std::ceil((e.max.x() - e.min.x()) / base)) + 1;
  p.aerial.strips = static_cast<int>(std::ceil((e.max.y() - e.min.y()) / gap)) + 1;
  if (tiny) {  // CI size, as the procedural tiny block: 2 strips of 2 stations over the middle
    p.aerial.stations_per_strip = std::min(p.aerial.stations_per_strip, 2);
    p.aerial.strips = std::min(p.aerial.strips, 2);
  }
  // Planning ray casts run against the mesh alone; the GCP targets are added afterwards.
  const Tracer tracer(scene);
  const double cell_m =
      std::clamp(std::max(e.max.x() - e.min.x(), e.max.y() - e.min.y()) / 1000.0, 0.25, 2.0);
  const Footprint fp = CastFootprint(scene, tracer, cell_m);
  const bool small = name == "small";
  if (paths_file.empty()) {
    PlanAutomaticPaths(fp, tiny ? 1 : small ? 2 : 6, tiny ? 24.0 : small ? 120.0 : 1e9, &p);
  } else {
    ReadPathsFile(paths_file, scene, tracer, &p);
  }
  std::vector<Path> terrestrial;
  for (const auto* plan : {&p.mms, &p.backpack})
    for (const TerrestrialRun& r : plan->runs) terrestrial.push_back(r.path);
  // The nadir images' coverage, less a margin, bounds where targets may lie.
  const double half_x =
      0.5 * (p.aerial.stations_per_strip - 1) * base + 0.25 * p.aerial.height * gsd;
  const double half_y = 0.5 * (p.aerial.strips - 1) * gap + 0.25 * p.aerial.width * gsd;
  const std::vector<Vec3> sites =
      FindGcpSites(fp,
                   tiny    ? 8
                   : small ? 12
                           : 30,
                   1.0, terrestrial, p.aerial.center - Vec2(half_x, half_y),
                   p.aerial.center + Vec2(half_x, half_y));
  for (size_t k = 0; k < sites.size(); ++k) {
    char id[32];
    std::snprintf(id, sizeof(id), "GCP%02zu", k + 1);
    AddGcpTarget(&scene, id, k % 3 == 2 ? "check" : "control", sites[k], 1.0);
  }
  return p;
}

namespace {
void ReadPathsFile(const std::string& paths_file, const Scene& scene, const Tracer& tracer,
                   Preset* preset) {
  Preset& p = *preset;
  const Box3& e = scene.extent;
  std::ifstream f(paths_file);
  if (!f) throw std::invalid_argument("cannot open --paths " + paths_file);
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(f);
  } catch (const std::exception& ex) {
    throw std::invalid_argument("--paths " + paths_file + ": " + ex.what());
  }
  for (const char* key : {"mms", "backpack"}) {
    if (!j.contains(key)) continue;
    TerrestrialRun run;
    for (const auto& xy : j.at(key)) {
      if (!xy.is_array() || xy.size() < 2)
        throw std::invalid_argument(std::string("--paths: ") + key + " needs [x, y] points");
      const double x = xy.at(0).get<double>() - scene.origin.x();
      const double y = xy.at(1).get<double>() - scene.origin.y();
      // The surface under the point: the first hit of a ray from above the scene.
      const Hit h = tracer.Intersect(Vec3(x, y, e.max.z() + 5.0), -Vec3::UnitZ(), 0.f, 1e6f);
      if (!h.valid)
        throw std::invalid_argument(std::string("--paths: ") + key + " point outside the scene");
      run.path.points.emplace_back(x, y, e.max.z() + 5.0 - h.t);
    }
    if (run.path.points.size() < 2)
      throw std::invalid_argument(std::string("--paths: ") + key + " needs at least two points");
    run.s_end = run.path.Length();
    (std::string(key) == "mms" ? p.mms : p.backpack).runs.push_back(run);
  }
}
}  // namespace

}  // namespace citymesh::sim
