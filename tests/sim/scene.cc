#include "tests/sim/scene.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "tests/sim/random.h"

namespace citymesh::sim {

const char* MaterialName(Material m) {
  static const char* kNames[] = {
      "asphalt",      "road_paint",  "sidewalk_tiles", "curb",        "concrete",    "brick",
      "mosaic_tiles", "plaster",     "glass_curtain",  "roof",        "poster",      "metal",
      "sign_plate",   "utility_box", "tree_trunk",     "foliage",     "gcp_target",  "grass",
      "car_paint",    "person",      "skin",           "rig_vehicle", "rig_operator"};
  static_assert(sizeof(kNames) / sizeof(kNames[0]) == static_cast<size_t>(Material::kCount));
  return kNames[static_cast<size_t>(m)];
}

double Path::Length() const {
  double l = 0;
  for (size_t i = 1; i < points.size(); ++i) l += (points[i] - points[i - 1]).norm();
  return l;
}

Vec3 Path::At(double s, Vec3* tangent) const {
  s = std::max(0.0, s);
  for (size_t i = 1; i < points.size(); ++i) {
    const Vec3 d = points[i] - points[i - 1];
    const double l = d.norm();
    if (s <= l || i + 1 == points.size()) {
      if (tangent) *tangent = d / std::max(l, 1e-12);
      return points[i - 1] + d * std::min(1.0, s / std::max(l, 1e-12));
    }
    s -= l;
  }
  if (tangent) *tangent = Vec3::UnitX();
  return points.empty() ? Vec3::Zero() : points.back();
}

int Scene::RegionIndex(const std::string& name) const {
  for (size_t i = 0; i < regions.size(); ++i)
    if (regions[i].name == name) return static_cast<int>(i);
  return -1;
}

double Scene::GroundHeight(double x, double y) const {
  for (const Box3& b : sidewalk_boxes)
    if (x >= b.min.x() && x <= b.max.x() && y >= b.min.y() && y <= b.max.y()) return b.max.z();
  return 0.0;
}

namespace {

constexpr double kRoadHalfWidth = 6.0;  // carriageway 12 m
constexpr double kSidewalkWidth = 3.5;
constexpr double kCurbHeight = 0.15;
constexpr double kLotInset = kRoadHalfWidth + kSidewalkWidth;  // road centre -> building line
constexpr double kParapet = 1.0;
constexpr double kGlassBaseTop = 12.0;
// Style parameter flags (low 24 bits carry the façade seed).
constexpr uint32_t kNoWindows = 1u << 24;

struct Rect {
  double x0, y0, x1, y1;
};

class Builder {
 public:
  Builder(Scene* s, uint64_t seed) : s_(s), seed_(seed) {}

  uint32_t Vertex(const Vec3& p) {
    s_->vertices.push_back(p);
    return static_cast<uint32_t>(s_->vertices.size() - 1);
  }
  void Tri(uint32_t a, uint32_t b, uint32_t c, Material m, uint32_t param) {
    s_->faces.push_back({a, b, c});
    s_->face_material.push_back(m);
    s_->face_param.push_back(param);
    const Vec3 n = (s_->vertices[b] - s_->vertices[a]).cross(s_->vertices[c] - s_->vertices[a]);
    s_->face_normal.push_back(n.normalized());
  }
  // Quad p0..p3 counter-clockwise seen from the side it faces.
  void Quad(const Vec3& p0, const Vec3& p1, const Vec3& p2, const Vec3& p3, Material m,
            uint32_t param = 0) {
    const uint32_t a = Vertex(p0), b = Vertex(p1), c = Vertex(p2), d = Vertex(p3);
    Tri(a, b, c, m, param);
    Tri(a, c, d, m, param);
  }
  // Axis-aligned box; `top`/`side` materials; the bottom is left out (it rests on something).
  void Box(const Vec3& lo, const Vec3& hi, Material side, Material top, uint32_t param = 0,
           bool bottom = false) {
    const double x0 = lo.x(), y0 = lo.y(), z0 = lo.z(), x1 = hi.x(), y1 = hi.y(), z1 = hi.z();
    Quad({x0, y0, z1}, {x1, y0, z1}, {x1, y1, z1}, {x0, y1, z1}, top, param);
    Quad({x0, y0, z0}, {x1, y0, z0}, {x1, y0, z1}, {x0, y0, z1}, side, param);  // -y
    Quad({x1, y0, z0}, {x1, y1, z0}, {x1, y1, z1}, {x1, y0, z1}, side, param);  // +x
    Quad({x1, y1, z0}, {x0, y1, z0}, {x0, y1, z1}, {x1, y1, z1}, side, param);  // +y
    Quad({x0, y1, z0}, {x0, y0, z0}, {x0, y0, z1}, {x0, y1, z1}, side, param);  // -x
    if (bottom) Quad({x0, y1, z0}, {x1, y1, z0}, {x1, y0, z0}, {x0, y0, z0}, side, param);
  }
  // Box rotated about z by yaw around its centre.
  void OrientedBox(const Vec3& center, const Vec3& half, double yaw, Material side, Material top,
                   uint32_t param = 0) {
    const Mat3 r = RotZ(yaw);
    auto P = [&](double sx, double sy, double sz) {
      return Vec3(center + r * Vec3(sx * half.x(), sy * half.y(), sz * half.z()));
    };
    Quad(P(-1, -1, 1), P(1, -1, 1), P(1, 1, 1), P(-1, 1, 1), top, param);
    Quad(P(-1, -1, -1), P(1, -1, -1), P(1, -1, 1), P(-1, -1, 1), side, param);
    Quad(P(1, -1, -1), P(1, 1, -1), P(1, 1, 1), P(1, -1, 1), side, param);
    Quad(P(1, 1, -1), P(-1, 1, -1), P(-1, 1, 1), P(1, 1, 1), side, param);
    Quad(P(-1, 1, -1), P(-1, -1, -1), P(-1, -1, 1), P(-1, 1, 1), side, param);
    Quad(P(-1, 1, -1), P(1, 1, -1), P(1, -1, -1), P(-1, -1, -1), side, param);
  }
  // Vertical prism with n sides (poles, trunks).
  void Prism(const Vec3& base, double radius, double height, int n, Material m) {
    for (int i = 0; i < n; ++i) {
      const double a0 = 2 * kPi * i / n, a1 = 2 * kPi * (i + 1) / n;
      const Vec3 d0(std::cos(a0) * radius, std::sin(a0) * radius, 0);
      const Vec3 d1(std::cos(a1) * radius, std::sin(a1) * radius, 0);
      const Vec3 up(0, 0, height);
      Quad(base + d0, base + d1, base + d1 + up, base + d0 + up, m);
    }
    for (int i = 1; i + 1 < n; ++i) {  // cap
      const auto c = [&](int k) {
        const double a = 2 * kPi * k / n;
        return Vec3(base + Vec3(std::cos(a) * radius, std::sin(a) * radius, height));
      };
      const uint32_t a = Vertex(c(0)), b = Vertex(c(i)), d = Vertex(c(i + 1));
      Tri(a, b, d, m, 0);
    }
  }
  // Icosphere (one subdivision), squashed vertically — tree canopies.
  void Blob(const Vec3& center, double radius, double squash, Material m, uint32_t param,
            double lumpiness, double yaw = 0.0) {
    const double t = (1.0 + std::sqrt(5.0)) / 2.0;
    std::vector<Vec3> v = {{-1, t, 0}, {1, t, 0}, {-1, -t, 0}, {1, -t, 0},
                           {0, -1, t}, {0, 1, t}, {0, -1, -t}, {0, 1, -t},
                           {t, 0, -1}, {t, 0, 1}, {-t, 0, -1}, {-t, 0, 1}};
    std::vector<std::array<int, 3>> f = {
        {0, 11, 5},  {0, 5, 1},  {0, 1, 7},  {0, 7, 10}, {0, 10, 11}, {1, 5, 9}, {5, 11, 4},
        {11, 10, 2}, {10, 7, 6}, {7, 1, 8},  {3, 9, 4},  {3, 4, 2},   {3, 2, 6}, {3, 6, 8},
        {3, 8, 9},   {4, 9, 5},  {2, 4, 11}, {6, 2, 10}, {8, 6, 7},   {9, 8, 1}};
    for (auto& p : v) p.normalize();
    std::vector<std::array<int, 3>> f2;
    for (const auto& tri : f) {
      int mid[3];
      for (int e = 0; e < 3; ++e) {
        v.push_back((v[tri[e]] + v[tri[(e + 1) % 3]]).normalized());
        mid[e] = static_cast<int>(v.size() - 1);
      }
      f2.push_back({tri[0], mid[0], mid[2]});
      f2.push_back({tri[1], mid[1], mid[0]});
      f2.push_back({tri[2], mid[2], mid[1]});
      f2.push_back({mid[0], mid[1], mid[2]});
    }
    Rng rng(seed_, Stream::kScene, 0xB10B, param);
    const uint32_t base = static_cast<uint32_t>(s_->vertices.size());
    for (const auto& p : v) {
      const double r = radius * (1.0 + lumpiness * (2.0 * rng.Uniform() - 1.0));
      Vertex(center + RotZ(yaw) * Vec3(p.x() * r, p.y() * r, p.z() * r * squash));
    }
    for (const auto& tri : f2) Tri(base + tri[0], base + tri[1], base + tri[2], m, param);
  }

  uint32_t AddDecal(const Vec3& c, const Vec3& u, const Vec3& v, double hu, double hv,
                    uint32_t seed) {
    s_->decals.push_back({c, u, v, hu, hv, seed});
    return static_cast<uint32_t>(s_->decals.size() - 1);
  }
  // A flat decal quad offset from its support by `lift` along the normal u × v.
  void DecalQuad(const Vec3& c, const Vec3& u, const Vec3& v, double hu, double hv, Material m,
                 uint32_t seed) {
    const uint32_t id = AddDecal(c, u, v, hu, hv, seed);
    Quad(c - u * hu - v * hv, c + u * hu - v * hv, c + u * hu + v * hv, c - u * hu + v * hv, m, id);
  }

  // Building from a counter-clockwise rectilinear outline and the rectangles tiling its roof.
  void Building(int id, const std::vector<Vec2>& outline, const std::vector<Rect>& roofs, double z0,
                double z1, Material facade, bool glass_base, bool parapet) {
    const uint32_t style = static_cast<uint32_t>(SplitMix64(seed_ ^ (id * 7919ull)) & 0xFFFFFF);
    const size_t n = outline.size();
    const double top = z1 + (parapet ? kParapet : 0.0);
    for (size_t i = 0; i < n; ++i) {
      const Vec2 a = outline[i], b = outline[(i + 1) % n];
      auto wall = [&](double za, double zb, Material m, uint32_t param) {
        if (zb <= za) return;
        Quad({a.x(), a.y(), za}, {b.x(), b.y(), za}, {b.x(), b.y(), zb}, {a.x(), a.y(), zb}, m,
             param);
      };
      double zs = z0;
      if (glass_base && z0 < kGlassBaseTop) {
        wall(z0, kGlassBaseTop, Material::kGlassCurtain, style);
        zs = kGlassBaseTop;
      }
      wall(zs, z1, facade, style);
      wall(z1, top, facade, style | kNoWindows);
      const Vec2 e = (b - a).normalized();
      FacadePlane fp;
      fp.building = id;
      fp.normal = Vec3(e.y(), -e.x(), 0);
      fp.corners = {Vec3(a.x(), a.y(), z0), Vec3(b.x(), b.y(), z0), Vec3(b.x(), b.y(), top),
                    Vec3(a.x(), a.y(), top)};
      fp.material = glass_base ? Material::kGlassCurtain : facade;
      s_->facades.push_back(fp);
    }
    for (const Rect& r : roofs)
      Quad({r.x0, r.y0, z1}, {r.x1, r.y0, z1}, {r.x1, r.y1, z1}, {r.x0, r.y1, z1}, Material::kRoof,
           style);
    if (!parapet) return;
    // Inner face of the parapet: the outline offset inwards by its thickness. For rectilinear
    // outlines the offset vertex is the sum of the two adjacent inward normals.
    constexpr double kThick = 0.25;
    std::vector<Vec2> inner(n);
    for (size_t i = 0; i < n; ++i) {
      const Vec2 prev = outline[(i + n - 1) % n], cur = outline[i], next = outline[(i + 1) % n];
      const Vec2 e0 = (cur - prev).normalized(), e1 = (next - cur).normalized();
      const Vec2 in0(-e0.y(), e0.x()), in1(-e1.y(), e1.x());
      inner[i] = cur + kThick * (in0 + in1);
    }
    for (size_t i = 0; i < n; ++i) {
      const Vec2 a = outline[i], b = outline[(i + 1) % n];
      const Vec2 ia = inner[i], ib = inner[(i + 1) % n];
      Quad({ib.x(), ib.y(), z1}, {ia.x(), ia.y(), z1}, {ia.x(), ia.y(), top}, {ib.x(), ib.y(), top},
           Material::kPlaster, style | kNoWindows);
      Quad({a.x(), a.y(), top}, {b.x(), b.y(), top}, {ib.x(), ib.y(), top}, {ia.x(), ia.y(), top},
           Material::kRoof, style);
    }
  }

  // Air-conditioner boxes under some windows of a wall — the 3D clutter of Hong Kong façades.
  void AcUnits(const Vec2& a, const Vec2& b, double z_top, int building, double prob) {
    const Vec2 e = (b - a).normalized();
    const Vec2 n(e.y(), -e.x());
    const double len = (b - a).norm();
    Rng rng(seed_, Stream::kScene, 0xAC, building, static_cast<uint64_t>(a.x() * 1000 + a.y()));
    // Window columns sit at world-aligned u = (k + 0.5) * 2.6 (see materials.cc).
    const double u0 = a.dot(e);
    for (double u = std::ceil(u0 / 2.6) * 2.6 + 1.3; u < u0 + len - 1.0; u += 2.6) {
      if (u - u0 < 1.0) continue;
      for (double z = 7.0 + 0.4; z + 3.0 < z_top; z += 3.0) {
        if (!rng.Bernoulli(prob)) continue;
        const Vec2 c = a + e * (u - u0) + n * 0.25;
        OrientedBox({c.x(), c.y(), z}, {0.4, 0.25, 0.25}, std::atan2(e.y(), e.x()),
                    Material::kMetal, Material::kMetal);
      }
    }
  }

  void Gcp(const std::string& id, const std::string& role, const Vec3& c, double size) {
    const uint32_t decal = static_cast<uint32_t>(s_->decals.size());
    DecalQuad(c + Vec3(0, 0, 0.004), Vec3::UnitX(), Vec3::UnitY(), size / 2, size / 2,
              Material::kGcpTarget, 0);
    s_->gcps.push_back({id, role, c, Vec3::UnitZ(), size, decal});
  }

  void SignPole(const Vec3& base, double facing_yaw, uint32_t type) {
    Prism(base, 0.045, 2.95, 8, Material::kMetal);
    const Vec3 u(std::cos(facing_yaw + kPi / 2), std::sin(facing_yaw + kPi / 2), 0);
    const Vec3 f(std::cos(facing_yaw), std::sin(facing_yaw), 0);
    const Vec3 c = base + Vec3(0, 0, 2.45) + f * 0.06;
    OrientedBox(c - f * 0.012, {0.012, 0.32, 0.32}, facing_yaw, Material::kMetal, Material::kMetal);
    DecalQuad(c + f * 0.002, u, Vec3::UnitZ(), 0.31, 0.31, Material::kSignPlate, type);
  }
  void LampPost(const Vec3& base, double arm_yaw) {
    Prism(base, 0.09, 7.0, 8, Material::kMetal);
    const Vec3 f(std::cos(arm_yaw), std::sin(arm_yaw), 0);
    OrientedBox(base + Vec3(0, 0, 6.9) + f * 0.8, {0.8, 0.05, 0.05}, arm_yaw, Material::kMetal,
                Material::kMetal);
    OrientedBox(base + Vec3(0, 0, 6.8) + f * 1.6, {0.35, 0.15, 0.08}, arm_yaw, Material::kMetal,
                Material::kMetal);
  }
  void Tree(const Vec3& base, uint32_t id) {
    Prism(base, 0.14, 3.6, 6, Material::kTreeTrunk);
    Blob(base + Vec3(0, 0, 4.6), 2.0, 0.75, Material::kFoliage, id, 0.15);  // lumpy, not a ball
  }
  void UtilityBox(const Vec3& base, double yaw) {
    OrientedBox(base + Vec3(0, 0, 0.65), {0.45, 0.25, 0.65}, yaw, Material::kUtilityBox,
                Material::kUtilityBox);
  }

 private:
  Scene* s_;
  uint64_t seed_;
};

std::vector<Vec2> RectOutline(const Rect& r) {
  return {{r.x0, r.y0}, {r.x1, r.y0}, {r.x1, r.y1}, {r.x0, r.y1}};
}

// L-shape: rectangle r minus its north-east corner from (nx, ny).
std::vector<Vec2> LOutline(const Rect& r, double nx, double ny) {
  return {{r.x0, r.y0}, {r.x1, r.y0}, {r.x1, ny}, {nx, ny}, {nx, r.y1}, {r.x0, r.y1}};
}
std::vector<Rect> LRoofs(const Rect& r, double nx, double ny) {
  return {{r.x0, r.y0, r.x1, ny}, {r.x0, ny, nx, r.y1}};
}

Material FacadeMaterial(Rng& rng) {
  const double u = rng.Uniform();
  return u < 0.34 ? Material::kBrick : (u < 0.67 ? Material::kMosaicTiles : Material::kPlaster);
}

// The hand-made block of the tiny preset and of every larger one: dog-leg alley with a bridge
// over its dead end, a glass-based tower, an L-shaped tile building, brick, plaster, posters.
void BuildSpecialLot(Builder& b, Scene& s, const Vec2& o, int& next_id) {
  auto R = [&](double x0, double y0, double x1, double y1) {
    return Rect{o.x() + x0, o.y() + y0, o.x() + x1, o.y() + y1};
  };
  auto P = [&](double x, double y, double z) { return Vec3(o.x() + x, o.y() + y, z); };
  // B1: L-shaped mosaic-tile block west of the alley.
  {
    const Rect r = R(0, 0, 24, 61);
    b.Building(next_id++, LOutline(r, o.x() + 12, o.y() + 44), LRoofs(r, o.x() + 12, o.y() + 44), 0,
               28, Material::kMosaicTiles, false, true);
    b.AcUnits({r.x0, r.y0}, {r.x1, r.y0}, 28, next_id - 1, 0.35);
  }
  // B2: low brick building between the two legs of the alley.
  {
    const Rect r = R(27, 0, 40, 13);
    b.Building(next_id++, RectOutline(r), {r}, 0, 16, Material::kBrick, false, true);
    b.AcUnits({r.x0, r.y0}, {r.x1, r.y0}, 16, next_id - 1, 0.4);
  }
  // T: the tower with the glass curtain-wall base (the paper's failure case).
  {
    const Rect r = R(40, 0, 61, 22);
    b.Building(next_id++, RectOutline(r), {r}, 0, 80, Material::kMosaicTiles, true, true);
  }
  // B4: L-shaped plaster building north of the alley.
  {
    const Rect r = R(24, 16, 40, 61);
    b.Building(next_id++, LOutline(r, o.x() + 32, o.y() + 45), LRoofs(r, o.x() + 32, o.y() + 45), 0,
               22, Material::kPlaster, false, true);
  }
  // B6: plaster block behind the tower.
  {
    const Rect r = R(40, 22, 61, 61);
    b.Building(next_id++, RectOutline(r), {r}, 0, 30, Material::kPlaster, false, true);
  }
  // Bridge over the dead end of the alley's second leg: from above and from the street the
  // covered part cannot be seen; only someone walking in can.
  b.Box(P(34, 13, 4.0), P(40, 16, 7.5), Material::kConcrete, Material::kRoof, 0, true);
  s.covered_alley = {P(34, 13, 0), P(40, 16, 4.0)};
  // Roof furniture.
  b.Box(P(3, 40, 28), P(7, 44, 31), Material::kPlaster, Material::kRoof);
  b.Box(P(30, 50, 22), P(31.5, 52, 24), Material::kMetal, Material::kMetal);
  b.Box(P(45, 30, 30), P(49, 33, 32.5), Material::kPlaster, Material::kRoof);
  // Posters: at street level on the street façades and inside the alley.
  b.DecalQuad(P(26.98, 5, 1.7), Vec3(0, -1, 0), Vec3::UnitZ(), 0.6, 0.85, Material::kPoster, 11);
  b.DecalQuad(P(26.98, 9.5, 1.6), Vec3(0, -1, 0), Vec3::UnitZ(), 0.45, 0.6, Material::kPoster, 12);
  b.DecalQuad(P(24.02, 7, 1.8), Vec3(0, 1, 0), Vec3::UnitZ(), 0.9, 0.7, Material::kPoster, 13);
  b.DecalQuad(P(24.02, 12.5, 1.5), Vec3(0, 1, 0), Vec3::UnitZ(), 0.5, 0.7, Material::kPoster, 14);
  b.DecalQuad(P(31, 13.02, 1.7), Vec3(-1, 0, 0), Vec3::UnitZ(), 0.7, 0.9, Material::kPoster, 15);
  b.DecalQuad(P(36.5, 15.98, 1.6), Vec3(1, 0, 0), Vec3::UnitZ(), 0.8, 0.8, Material::kPoster, 16);
  b.DecalQuad(P(39.98, 14.5, 1.7), Vec3(0, 1, 0), Vec3::UnitZ(), 0.6, 0.9, Material::kPoster, 17);
  b.DecalQuad(P(31, -0.02, 1.8), Vec3(1, 0, 0), Vec3::UnitZ(), 1.2, 0.9, Material::kPoster, 18);
  b.DecalQuad(P(36.5, -0.02, 1.6), Vec3(1, 0, 0), Vec3::UnitZ(), 0.7, 1.0, Material::kPoster, 19);
  b.DecalQuad(P(6, -0.02, 1.7), Vec3(1, 0, 0), Vec3::UnitZ(), 1.0, 0.8, Material::kPoster, 20);
  b.DecalQuad(P(17, -0.02, 1.9), Vec3(1, 0, 0), Vec3::UnitZ(), 0.8, 1.1, Material::kPoster, 21);
  // Street furniture on the south sidewalk (the MMS road); the alley mouth stays free.
  const double curb_y = -kSidewalkWidth + 0.45;
  b.SignPole(P(9, curb_y, kCurbHeight), -kPi / 2, 0);
  b.SignPole(P(21, curb_y, kCurbHeight), -kPi / 2, 1);
  b.SignPole(P(48, curb_y, kCurbHeight), -kPi / 2, 2);
  b.SignPole(P(55, curb_y, kCurbHeight), kPi, 3);
  b.LampPost(P(3, curb_y, kCurbHeight), -kPi / 2);
  b.LampPost(P(31, curb_y, kCurbHeight), -kPi / 2);
  b.LampPost(P(58, curb_y, kCurbHeight), -kPi / 2);
  b.Tree(P(15, curb_y + 0.2, kCurbHeight), 1);
  b.Tree(P(44, curb_y + 0.2, kCurbHeight), 2);
  b.UtilityBox(P(34, -0.6, kCurbHeight), 0);
  b.UtilityBox(P(12, -0.6, kCurbHeight), 0);
  b.UtilityBox(P(25.5 - 0.9, 3.0, 0), kPi / 2);  // in the alley, against B1's wall
  // GCPs: ground targets on sidewalks, road and plazas, roof targets, one in the alley.
  b.Gcp("GCP01", "control", P(19.5, -1.75, kCurbHeight), 0.8);
  b.Gcp("GCP02", "control", P(6, -5.0, 0), 0.8);
  b.Gcp("GCP03", "check", P(18, 52, 0), 0.8);
  b.Gcp("GCP04", "control", P(36, 53, 0), 0.8);
  b.Gcp("GCP05", "control", P(40, -17.25, kCurbHeight), 0.8);
  b.Gcp("GCP06", "check", P(33.5, 6.5, 16), 1.2);
  b.Gcp("GCP07", "control", P(8, 20, 28), 1.2);
  b.Gcp("GCP08", "control", P(28, 35, 22), 1.2);
  b.Gcp("GCP09", "check", P(25.5, 8, 0), 0.6);
  b.Gcp("GCP10", "control", P(52, -1.75, kCurbHeight), 0.8);

  // The backpack's way in: sidewalk -> alley mouth -> leg 1 -> corner -> leg 2 -> dead end.
  s.alley_path.points = {P(25.5, -1.75, kCurbHeight), P(25.5, -0.05, kCurbHeight), P(25.5, 0.05, 0),
                         P(25.5, 14.5, 0), P(38.5, 14.5, 0)};
  const auto add_region = [&](const std::string& name, const std::string& desc, Vec3 lo, Vec3 hi) {
    s.regions.push_back({name, desc, {lo, hi}});
  };
  add_region("alley_covered", "dead end of the dog-leg alley under the bridge", P(33.7, 12.7, -0.3),
             P(40.3, 16.3, 4.0));
  add_region("alley", "first leg of the 3 m alley, from the sidewalk to the corner",
             P(23.7, -0.3, -0.3), P(27.3, 16.3, 12.0));
  add_region("alley_leg2", "second leg of the alley, east of the corner", P(27.0, 12.7, -0.3),
             P(40.3, 16.3, 12.0));
  add_region("facade", "street façades of B1 and B2 along the MMS road", P(0, -0.6, 0.0),
             P(40, 0.6, 28.0));
  add_region("tall_building_base", "glass curtain wall at the base of the 80 m tower",
             P(39.4, -0.6, -0.3), P(61.6, 22.6, kGlassBaseTop));
  add_region("traffic_signs", "sign plates on the south sidewalk", P(0, curb_y - 0.5, 2.0),
             P(61, curb_y + 0.5, 2.9));
  add_region("roofs", "roofs of B1, B2 and B4", P(0, 0, 15.5), P(40, 61, 29.5));
}

void BuildGenericLot(Builder& b, const Rect& lot, uint64_t seed, int lot_index, int& next_id) {
  Rng rng(seed, Stream::kScene, 0x107, static_cast<uint64_t>(lot_index));
  // Two rows, two or three columns of parcels; some 3 m gaps between columns are side alleys.
  const int cols = rng.UniformInt(2, 3);
  std::vector<double> xs = {lot.x0};
  for (int c = 1; c < cols; ++c)
    xs.push_back(lot.x0 + (lot.x1 - lot.x0) * c / cols + rng.Uniform(-3, 3));
  xs.push_back(lot.x1);
  const double ym = 0.5 * (lot.y0 + lot.y1) + rng.Uniform(-5, 5);
  const double ys[3] = {lot.y0, ym, lot.y1};
  for (int c = 0; c < cols; ++c) {
    for (int r = 0; r < 2; ++r) {
      Rect p{xs[c], ys[r], xs[c + 1], ys[r + 1]};
      if (c > 0 && rng.Bernoulli(0.3)) p.x0 += 3.0;  // side alley
      const double kind = rng.Uniform();
      const Material facade = FacadeMaterial(rng);
      const int id = next_id++;
      if (kind < 0.45) {
        const double h = std::round(rng.Uniform(8, 40));
        b.Building(id, RectOutline(p), {p}, 0, h, facade, false, true);
        if (r == 0) b.AcUnits({p.x0, p.y0}, {p.x1, p.y0}, h, id, 0.3);
      } else if (kind < 0.8) {
        const double h = std::round(rng.Uniform(12, 35));
        const double nx = p.x0 + (p.x1 - p.x0) * rng.Uniform(0.45, 0.7);
        const double ny = p.y0 + (p.y1 - p.y0) * rng.Uniform(0.45, 0.7);
        b.Building(id, LOutline(p, nx, ny), LRoofs(p, nx, ny), 0, h, facade, false, true);
      } else {
        const double podium = std::round(rng.Uniform(6, 12));
        b.Building(id, RectOutline(p), {p}, 0, podium, Material::kPlaster, false, true);
        const Rect t{p.x0 + 3, p.y0 + 3, p.x1 - 3, p.y1 - 3};
        if (t.x1 - t.x0 > 6 && t.y1 - t.y0 > 6) {
          const int tid = next_id++;
          b.Building(tid, RectOutline(t), {t}, podium, std::round(rng.Uniform(40, 80)), facade,
                     false, true);
        }
      }
    }
  }
}

}  // namespace

Scene BuildScene(const SceneConfig& cfg, uint64_t seed) {
  Scene s;
  s.pitch_m = cfg.pitch_m;
  s.cars_per_lane = cfg.cars_per_lane;
  s.pedestrians_per_sidewalk = cfg.pedestrians_per_sidewalk;
  const double P = cfg.pitch_m;
  const double w = cfg.blocks_x * P, h = cfg.blocks_y * P;
  // Local origin in EPSG:2326 so that the scene centre lands at about E 840 000, N 820 000 and
  // the ground at +4.5 mPD (Kowloon Bay reclamation level).
  s.origin = Vec3(840000.0 - std::round(w / 2), 820000.0 - std::round(h / 2), 4.5);
  Builder b(&s, seed);
  s.extent = {Vec3(-10, -10, 0), Vec3(w + 10, h + 10, 80)};

  // Ground: a 2 m grid over the city (asphalt on carriageways, concrete elsewhere) and a far
  // field of grass so that oblique views have a horizon to look at.
  const double m = 24.0;
  const double g0x = -m, g0y = -m, g1x = w + m, g1y = h + m;
  const double cell = 2.0;
  auto on_road = [&](double x, double y) {
    const double dx = std::abs(x - std::round(x / P) * P), dy = std::abs(y - std::round(y / P) * P);
    return dx < kRoadHalfWidth || dy < kRoadHalfWidth;
  };
  for (double y = g0y; y < g1y - 1e-9; y += cell) {
    for (double x = g0x; x < g1x - 1e-9; x += cell) {
      const Material mat =
          on_road(x + cell / 2, y + cell / 2) ? Material::kAsphalt : Material::kConcrete;
      b.Quad({x, y, 0}, {x + cell, y, 0}, {x + cell, y + cell, 0}, {x, y + cell, 0}, mat);
    }
  }
  const double far = 3000;
  b.Quad({-far, -far, 0}, {far + w, -far, 0}, {far + w, g0y, 0}, {-far, g0y, 0}, Material::kGrass);
  b.Quad({-far, g1y, 0}, {far + w, g1y, 0}, {far + w, far + h, 0}, {-far, far + h, 0},
         Material::kGrass);
  b.Quad({-far, g0y, 0}, {g0x, g0y, 0}, {g0x, g1y, 0}, {-far, g1y, 0}, Material::kGrass);
  b.Quad({g1x, g0y, 0}, {far + w, g0y, 0}, {far + w, g1y, 0}, {g1x, g1y, 0}, Material::kGrass);

  // Roads: centre lines at multiples of the pitch, with markings.
  for (int i = 0; i <= cfg.blocks_x; ++i) {
    Path p;
    p.points = {Vec3(i * P, g0y + 4, 0), Vec3(i * P, g1y - 4, 0)};
    s.road_centres.push_back(p);
  }
  for (int j = 0; j <= cfg.blocks_y; ++j) {
    Path p;
    p.points = {Vec3(g0x + 4, j * P, 0), Vec3(g1x - 4, j * P, 0)};
    s.road_centres.push_back(p);
  }
  const double paint_z = 0.004;
  for (const Path& road : s.road_centres) {
    const Vec3 a = road.points[0], bb = road.points[1];
    const Vec3 d = (bb - a).normalized();
    const Vec3 n(-d.y(), d.x(), 0);
    const double len = (bb - a).norm();
    auto strip = [&](double s0, double s1, double off, double half_w) {
      const Vec3 p0 = a + d * s0 + n * (off - half_w), p1 = a + d * s1 + n * (off - half_w);
      const Vec3 p2 = a + d * s1 + n * (off + half_w), p3 = a + d * s0 + n * (off + half_w);
      const Vec3 z(0, 0, paint_z);
      b.Quad(p0 + z, p1 + z, p2 + z, p3 + z, Material::kRoadPaint);
    };
    for (double s0 = 0; s0 < len; s0 += 1.0) {
      // Marks stop at intersections (within the crossing road's width + sidewalks).
      const Vec3 pt = a + d * (s0 + 0.5);
      const double along = std::abs(d.x()) > 0.5 ? pt.x() : pt.y();
      const double to_node = std::abs(along - std::round(along / P) * P);
      if (to_node < kLotInset) continue;
      const int k = static_cast<int>(std::floor(s0));
      if (to_node < kLotInset + 4.0) {  // zebra crossing
        if (to_node > kLotInset + 0.5 && to_node < kLotInset + 3.5) {
          for (double off = -5.0; off <= 5.01; off += 1.0) strip(s0, s0 + 1.0, off, 0.25);
        }
        continue;
      }
      if (k % 6 < 3) strip(s0, s0 + 1.0, 0.0, 0.075);  // dashed centre line
      strip(s0, s0 + 1.0, 5.6, 0.075);                 // edge lines
      strip(s0, s0 + 1.0, -5.6, 0.075);
    }
    // Moving cars keep left (Hong Kong): the lane left of the direction of travel.
    for (int dir = 0; dir < 2; ++dir) {
      CarLane lane;
      const Vec3 off = n * 3.0 * (dir == 0 ? 1 : -1);
      if (dir == 0) {
        lane.path.points = {a + off, bb + off};
      } else {
        lane.path.points = {bb + off, a + off};
      }
      lane.speed_mps = 0;
      s.car_lanes.push_back(lane);
    }
  }

  // Lots, sidewalks and buildings.
  int next_id = 0;
  for (int j = 0; j < cfg.blocks_y; ++j) {
    for (int i = 0; i < cfg.blocks_x; ++i) {
      const Rect lot{i * P + kLotInset, j * P + kLotInset, (i + 1) * P - kLotInset,
                     (j + 1) * P - kLotInset};
      const double sw = kSidewalkWidth;
      const Box3 sb[4] = {
          {Vec3(lot.x0 - sw, lot.y0 - sw, 0), Vec3(lot.x1 + sw, lot.y0, kCurbHeight)},
          {Vec3(lot.x0 - sw, lot.y1, 0), Vec3(lot.x1 + sw, lot.y1 + sw, kCurbHeight)},
          {Vec3(lot.x0 - sw, lot.y0, 0), Vec3(lot.x0, lot.y1, kCurbHeight)},
          {Vec3(lot.x1, lot.y0, 0), Vec3(lot.x1 + sw, lot.y1, kCurbHeight)}};
      for (const Box3& bx : sb) {
        b.Box(bx.min, bx.max, Material::kCurb, Material::kSidewalkTiles);
        s.sidewalk_boxes.push_back(bx);
      }
      Path walk;  // middle of the sidewalk ring, counter-clockwise
      const double o = sw / 2;
      walk.points = {
          Vec3(lot.x0 - o, lot.y0 - o, kCurbHeight), Vec3(lot.x1 + o, lot.y0 - o, kCurbHeight),
          Vec3(lot.x1 + o, lot.y1 + o, kCurbHeight), Vec3(lot.x0 - o, lot.y1 + o, kCurbHeight),
          Vec3(lot.x0 - o, lot.y0 - o, kCurbHeight)};
      s.sidewalk_paths.push_back(walk);
      if (i == cfg.special_x && j == cfg.special_y) {
        BuildSpecialLot(b, s, Vec2(lot.x0, lot.y0), next_id);
      } else {
        BuildGenericLot(b, lot, seed, j * cfg.blocks_x + i, next_id);
        Rng rng(seed, Stream::kScene, 0xF0, static_cast<uint64_t>(j * cfg.blocks_x + i));
        // Furniture along the south and west sidewalks of generic lots.
        for (double x = lot.x0 + 6; x < lot.x1 - 4; x += rng.Uniform(10, 18)) {
          const double pick = rng.Uniform();
          const Vec3 base(x, lot.y0 - sw + 0.45, kCurbHeight);
          if (pick < 0.3)
            b.Tree(base, static_cast<uint32_t>(next_id * 31 + x));
          else if (pick < 0.55)
            b.LampPost(base, -kPi / 2);
          else if (pick < 0.8)
            b.SignPole(base, -kPi / 2, static_cast<uint32_t>(rng.UniformInt(0, 3)));
          else
            b.UtilityBox(Vec3(x, lot.y0 - 0.6, kCurbHeight), 0);
        }
        // A ground target on every generic lot's west sidewalk, so that larger presets have
        // control everywhere; every third is a check point.
        const int k = j * cfg.blocks_x + i;
        char id[16];
        std::snprintf(id, sizeof(id), "G%03d", k);
        b.Gcp(id, k % 3 == 2 ? "check" : "control", Vec3(lot.x0 - 1.75, lot.y0 + 4, kCurbHeight),
              cfg.lot_target_m);
      }
    }
  }

  // Per-face region label: the first region box containing the face centroid.
  s.face_region.assign(s.faces.size(), Scene::kNoRegion);
  for (size_t f = 0; f < s.faces.size(); ++f) {
    const Vec3 c =
        (s.vertices[s.faces[f][0]] + s.vertices[s.faces[f][1]] + s.vertices[s.faces[f][2]]) / 3.0;
    for (size_t r = 0; r < s.regions.size(); ++r) {
      if (s.regions[r].box.Contains(c)) {
        s.face_region[f] = static_cast<uint8_t>(r);
        break;
      }
    }
  }
  // Car speeds (m/s) per lane, fixed by the seed.
  for (size_t i = 0; i < s.car_lanes.size(); ++i) {
    Rng rng(seed, Stream::kMoving, 0xCA, i);
    s.car_lanes[i].speed_mps = rng.Uniform(6.0, 12.0);
  }
  return s;
}

}  // namespace citymesh::sim

namespace citymesh::sim {

void AppendOrientedBox(Scene* s, const Vec3& center, const Vec3& half, double yaw, Material m,
                       uint32_t param) {
  Builder b(s, 0);
  b.OrientedBox(center, half, yaw, m, m, param);
}

void AppendSphere(Scene* s, const Vec3& center, double radius, double yaw, Material m,
                  uint32_t param) {
  Builder b(s, 0);
  b.Blob(center, radius, 1.0, m, param, 0.0, yaw);
}

}  // namespace citymesh::sim
