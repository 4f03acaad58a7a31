#include "worker/texture/texture.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>

#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"
#include "worker/export/obj.h"

namespace citymesh::texture {
namespace {

// A w×h pinhole camera at `center` looking at `target`, z up in the world.
TextureView Camera(const Eigen::Vector3d& center, const Eigen::Vector3d& target,
                   const cv::Scalar& bgr, double k1 = 0) {
  TextureView v;
  v.intrinsics.width = 400;
  v.intrinsics.height = 400;
  const double p[9] = {400, 400, 200, 200, k1, 0, 0, 0, 0};
  std::copy(p, p + 9, v.intrinsics.params);
  const Eigen::Vector3d z = (target - center).normalized();
  const Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ()).normalized();  // right
  const Eigen::Vector3d y = z.cross(x);                                      // down
  v.pose.world_from_cam.col(0) = x;
  v.pose.world_from_cam.col(1) = y;
  v.pose.world_from_cam.col(2) = z;
  v.pose.center = center;
  v.image = cv::Mat(400, 400, CV_8UC3, bgr);
  return v;
}

// Adds an n×n grid of the square with corner `o` and sides `a`, `b` (normal a × b).
void AddGrid(dense::TriangleMesh* m, const Eigen::Vector3d& o, const Eigen::Vector3d& a,
             const Eigen::Vector3d& b, int n) {
  const uint32_t base = static_cast<uint32_t>(m->vertices.size());
  for (int i = 0; i <= n; ++i) {
    for (int j = 0; j <= n; ++j)
      m->vertices.push_back(o + a * (double(i) / n) + b * (double(j) / n));
  }
  auto id = [&](int i, int j) { return base + static_cast<uint32_t>(i * (n + 1) + j); };
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) {
      m->faces.push_back({id(i, j), id(i + 1, j), id(i + 1, j + 1)});
      m->faces.push_back({id(i, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  }
}

// The cube [-1, 1]³, each side an n×n grid (sides not welded: adjacency within a side only).
dense::TriangleMesh Cube(int n) {
  dense::TriangleMesh m;
  const Eigen::Vector3d X = Eigen::Vector3d::UnitX(), Y = Eigen::Vector3d::UnitY(),
                        Z = Eigen::Vector3d::UnitZ();
  // The six sides (+x, −x, +y, −y, +z, −z); the grid order may give inward normals, fixed below.
  AddGrid(&m, {1, -1, -1}, 2 * Y, 2 * Z, n);
  AddGrid(&m, {-1, -1, -1}, 2 * Y, 2 * Z, n);
  AddGrid(&m, {-1, 1, -1}, 2 * X, 2 * Z, n);
  AddGrid(&m, {-1, -1, -1}, 2 * X, 2 * Z, n);
  AddGrid(&m, {-1, -1, 1}, 2 * X, 2 * Y, n);
  AddGrid(&m, {-1, -1, -1}, 2 * X, 2 * Y, n);
  // Orient every face outwards (normal · centroid > 0), whatever the grid order gave.
  for (auto& f : m.faces) {
    const Eigen::Vector3d a = m.vertices[f[0]], b = m.vertices[f[1]], c = m.vertices[f[2]];
    if ((b - a).cross(c - a).dot(a + b + c) < 0) std::swap(f[1], f[2]);
  }
  return m;
}

Eigen::Vector3d Centroid(const dense::TriangleMesh& m, int f) {
  return (m.vertices[m.faces[f][0]] + m.vertices[m.faces[f][1]] + m.vertices[m.faces[f][2]]) / 3;
}

// Atlas colour (RGB 0..255) at the face's UV centroid.
Eigen::Vector3d AtlasColour(const exporter::ExportMesh& t, const std::vector<cv::Mat>& atlases,
                            int f) {
  const Eigen::Vector2f uv = (t.corner_uv[f][0] + t.corner_uv[f][1] + t.corner_uv[f][2]) / 3;
  const cv::Mat& a = atlases[t.TextureOf(f)];
  const int x = std::clamp(static_cast<int>(uv.x() * a.cols), 0, a.cols - 1);
  const int y = std::clamp(static_cast<int>(uv.y() * a.rows), 0, a.rows - 1);
  const cv::Vec3b c = a.at<cv::Vec3b>(y, x);
  return {double(c[2]), double(c[1]), double(c[0])};
}

std::vector<cv::Mat> Decode(const exporter::ExportMesh& t) {
  std::vector<cv::Mat> out;
  for (const auto& tex : t.textures) out.push_back(cv::imdecode(tex.encoded, cv::IMREAD_COLOR));
  return out;
}

class CubeScene : public ::testing::Test {
 protected:
  void SetUp() override {
    mesh = Cube(8);
    plate_first = static_cast<int>(mesh.faces.size());
    // An occluding plate at x = 3, facing +x, between camera A and the cube's +x side.
    AddGrid(&mesh, {3, -0.3, -0.3}, {0, 0.6, 0}, {0, 0, 0.6}, 2);
    for (size_t f = plate_first; f < mesh.faces.size(); ++f) {
      auto& face = mesh.faces[f];
      const Eigen::Vector3d a = mesh.vertices[face[0]], b = mesh.vertices[face[1]],
                            c = mesh.vertices[face[2]];
      if ((b - a).cross(c - a).x() < 0) std::swap(face[1], face[2]);
    }
    views.push_back(Camera({6, 0, 0}, {0, 0, 0}, cv::Scalar(0, 0, 255)));  // A red
    // Camera A sees the plate magenta (the plate's own colour in that image).
    std::vector<cv::Point> corners;
    for (auto [y, z] : {std::pair{-0.3, -0.3}, {0.3, -0.3}, {0.3, 0.3}, {-0.3, 0.3}}) {
      const auto p = sfm::ProjectWorldPoint(views[0].intrinsics, views[0].pose, {3, y, z});
      corners.emplace_back(static_cast<int>(std::lround(p->x() - 0.5)),
                           static_cast<int>(std::lround(p->y() - 0.5)));
    }
    cv::fillConvexPoly(views[0].image, corners, cv::Scalar(255, 0, 255));
    views.push_back(Camera({0, 6, 0}, {0, 0, 0}, cv::Scalar(0, 255, 0), -0.05));  // B green
    views.push_back(Camera({4.25, 4.25, 0}, {0, 0, 0}, cv::Scalar(255, 0, 0)));   // C blue
    options.seam_levelling = false;  // colours identify the views
    options.photo_consistency = false;
    options.min_texel_size_m = 0;
  }

  // Side of the cube a face lies on: 0 = +x, 1 = +y, −1 other; plate faces −2.
  int Side(int f) const {
    if (f >= plate_first) return -2;
    const Eigen::Vector3d c = Centroid(mesh, f);
    if (c.x() > 0.999) return 0;
    if (c.y() > 0.999) return 1;
    return -1;
  }

  dense::TriangleMesh mesh;
  int plate_first = 0;
  std::vector<TextureView> views;
  TextureOptions options;
};

TEST_F(CubeScene, FrontalViewsWinAndOccludedFacesAvoidTheOccluder) {
  MeshTextureSummary summary;
  absl::StatusOr<exporter::ExportMesh> t = TextureMesh(options, 0, mesh, views, &summary);
  ASSERT_TRUE(t.ok()) << t.status();
  ASSERT_TRUE(t->Check().ok());
  const std::vector<cv::Mat> atlases = Decode(*t);
  ASSERT_EQ(atlases.size(), t->textures.size());

  const auto candidates = FaceCandidates(options, mesh, views);
  const auto labels = SelectViews(options, FaceAdjacency(mesh), candidates);
  int occluded = 0, frontal_x = 0;
  for (int f = 0; f < static_cast<int>(mesh.faces.size()); ++f) {
    const Eigen::Vector3d c = Centroid(mesh, f);
    const Eigen::Vector3d rgb = AtlasColour(*t, atlases, f);
    const bool in_shadow = Side(f) == 0 && std::abs(c.y()) < 0.4 && std::abs(c.z()) < 0.4;
    const bool clear = Side(f) == 0 && (std::abs(c.y()) > 0.7 || std::abs(c.z()) > 0.7);
    if (in_shadow) {
      ++occluded;
      // Camera A's ray to these faces hits the plate: A must not be a candidate, and the face
      // shows C's blue, not the plate's magenta.
      for (const FaceCandidate& cand : candidates[f]) EXPECT_NE(cand.view, 0) << "face " << f;
      EXPECT_EQ(labels.view[f], 2) << "face " << f;
      EXPECT_LT(rgb.x(), 60) << "face " << f;
      EXPECT_GT(rgb.z(), 190) << "face " << f;
    }
    if (clear) {
      ++frontal_x;
      EXPECT_EQ(labels.view[f], 0) << "face " << f;
      EXPECT_GT(rgb.x(), 190) << "face " << f;
      EXPECT_LT(rgb.z(), 60) << "face " << f;
    }
    if (Side(f) == 1) {
      EXPECT_EQ(labels.view[f], 1) << "face " << f;
      EXPECT_GT(rgb.y(), 190) << "face " << f;
      EXPECT_LT(rgb.x() + rgb.z(), 80) << "face " << f;
    }
    if (Side(f) == -2) {
      EXPECT_EQ(labels.view[f], 0);  // the plate itself, seen by A only
    }
    if (Side(f) == -1) {
      const Eigen::Vector3d n =
          (mesh.vertices[mesh.faces[f][1]] - mesh.vertices[mesh.faces[f][0]])
              .cross(mesh.vertices[mesh.faces[f][2]] - mesh.vertices[mesh.faces[f][0]]);
      // Top, bottom and back sides: every camera sees them edge-on or from behind.
      if (std::abs(n.normalized().z()) > 0.9 || c.x() < -0.999 || c.y() < -0.999) {
        EXPECT_EQ(labels.view[f], -1) << "face " << f;
      }
    }
    for (const auto& uv : t->corner_uv[f]) {
      EXPECT_GE(uv.x(), 0);
      EXPECT_LE(uv.x(), 1);
      EXPECT_GE(uv.y(), 0);
      EXPECT_LE(uv.y(), 1);
    }
  }
  EXPECT_GT(occluded, 4);
  EXPECT_GT(frontal_x, 20);
  EXPECT_EQ(summary.faces, static_cast<int>(mesh.faces.size()));
  EXPECT_EQ(summary.views_used, 3);
  EXPECT_GT(summary.atlas.solid_charts, 0);
}

TEST_F(CubeScene, MaskedPixelsNeverTexture) {
  // Camera B's mask rejects its left half: faces of the +y side projecting there must not use B.
  views[1].mask = cv::Mat(400, 400, CV_8U, cv::Scalar(255));
  views[1].mask(cv::Rect(0, 0, 200, 400)).setTo(0);
  const auto candidates = FaceCandidates(options, mesh, views);
  int checked = 0;
  for (int f = 0; f < static_cast<int>(mesh.faces.size()); ++f) {
    if (Side(f) != 1) continue;
    bool any_left = false;
    for (uint32_t v : mesh.faces[f]) {
      const auto p = sfm::ProjectWorldPoint(views[1].intrinsics, views[1].pose, mesh.vertices[v]);
      any_left |= p->x() < 200;
    }
    if (!any_left) continue;
    ++checked;
    for (const FaceCandidate& c : candidates[f]) EXPECT_NE(c.view, 1) << "face " << f;
  }
  EXPECT_GT(checked, 10);
}

TEST_F(CubeScene, UncertainPosesNeverTexture) {
  // Camera C placed by GNSS only (metres of σ): no face may take it, so the faces camera A
  // cannot see behind the plate stay without a view instead of taking C's pixels.
  views[2].center_sigma_m = 2.5;
  const auto candidates = FaceCandidates(options, mesh, views);
  int shadow = 0;
  for (int f = 0; f < static_cast<int>(mesh.faces.size()); ++f) {
    for (const FaceCandidate& c : candidates[f]) EXPECT_NE(c.view, 2) << "face " << f;
    const Eigen::Vector3d c = Centroid(mesh, f);
    if (Side(f) == 0 && std::abs(c.y()) < 0.4 && std::abs(c.z()) < 0.4) {
      ++shadow;
      EXPECT_TRUE(candidates[f].empty()) << "face " << f;
    }
  }
  EXPECT_GT(shadow, 4);
  // A well-oriented C (σ 1 mm at ~5 m: 0.1 px) stays a candidate.
  views[2].center_sigma_m = 0.001;
  int with_c = 0;
  for (const auto& c : FaceCandidates(options, mesh, views)) {
    for (const FaceCandidate& x : c) with_c += x.view == 2;
  }
  EXPECT_GT(with_c, 50);
}

TEST(SelectViews, PottsRemovesASingleFaceTakingAnotherView) {
  // Five faces in a strip; face 2 alone prefers view 1.
  std::vector<std::array<int, 3>> adj = {
      {1, -1, -1}, {0, 2, -1}, {1, 3, -1}, {2, 4, -1}, {3, -1, -1}};
  std::vector<std::vector<FaceCandidate>> c(5);
  for (int f = 0; f < 5; ++f) {
    c[f] = {{.view = 0, .cost = 0.f, .area_px = 10, .mean_rgb = {}},
            {.view = 1, .cost = 0.2f, .area_px = 8, .mean_rgb = {}}};
  }
  c[2] = {{.view = 0, .cost = 0.3f, .area_px = 7, .mean_rgb = {}},
          {.view = 1, .cost = 0.f, .area_px = 10, .mean_rgb = {}}};
  TextureOptions options;
  options.smoothness = 1.0;
  Labelling l = SelectViews(options, adj, c);
  EXPECT_EQ(l.view, std::vector<int>({0, 0, 0, 0, 0}));
  EXPECT_LT(l.energy_final, l.energy_initial);
  EXPECT_NEAR(l.energy_initial, 2.0, 1e-9);  // two label changes, data 0
  EXPECT_NEAR(l.energy_final, 0.3, 1e-6);
  options.smoothness = 0;
  l = SelectViews(options, adj, c);
  EXPECT_EQ(l.view, std::vector<int>({0, 0, 1, 0, 0}));
}

TEST(RejectInconsistentCandidates, DropsTheOddColourOut) {
  std::vector<TextureView> views;
  for (int v = 0; v < 4; ++v) {
    views.push_back(Camera({0, 0, 5}, {0, 0, 0}, cv::Scalar(128, 128, 128)));
  }
  std::vector<std::vector<FaceCandidate>> c(1);
  for (int v = 0; v < 4; ++v) {
    FaceCandidate x;
    x.view = v;
    x.area_px = v == 3 ? 20 : 10;  // the outlier is the best view by resolution
    x.mean_rgb = v == 3 ? Eigen::Vector3f(0.9f, 0.1f, 0.1f) : Eigen::Vector3f(0.5f, 0.5f, 0.52f);
    c[0].push_back(x);
  }
  TextureOptions options;
  EXPECT_EQ(RejectInconsistentCandidates(options, &c, views), 1);
  ASSERT_EQ(c[0].size(), 3u);
  for (const FaceCandidate& x : c[0]) {
    EXPECT_NE(x.view, 3);
    EXPECT_FLOAT_EQ(x.cost, 0.f);  // renormalised: the three remaining views are equal
  }
}

// A 2 m wall (x = 0 plane, facing +x, 10 × 10 quads) and two cameras 4 m in front of its left
// and right halves whose images are flat grey at `left_grey` and `right_grey`.
dense::TriangleMesh TwoViewWall(double left_grey, double right_grey,
                                std::vector<TextureView>* views) {
  dense::TriangleMesh mesh;
  AddGrid(&mesh, {0, -1, -1}, {0, 2, 0}, {0, 0, 2}, 10);
  for (auto& f : mesh.faces) {
    const Eigen::Vector3d a = mesh.vertices[f[0]], b = mesh.vertices[f[1]], c = mesh.vertices[f[2]];
    if ((b - a).cross(c - a).x() < 0) std::swap(f[1], f[2]);
  }
  *views = {Camera({4, -0.5, 0}, {0, -0.5, 0}, cv::Scalar::all(left_grey)),
            Camera({4, 0.5, 0}, {0, 0.5, 0}, cv::Scalar::all(right_grey))};
  return mesh;
}

TEST(BuildTexturedMesh, SeamLevellingEqualisesTwoExposures) {
  // A wall (x = 0 plane, facing +x) seen by two cameras with different exposures; the left half
  // is forced onto view 0 (bright), the right half onto view 1 (dark).
  std::vector<TextureView> views;
  const dense::TriangleMesh mesh = TwoViewWall(200, 100, &views);
  TextureOptions options;
  options.min_texel_size_m = 0;
  const auto adj = FaceAdjacency(mesh);
  const auto candidates = FaceCandidates(options, mesh, views);
  Labelling labels;
  labels.view.resize(mesh.faces.size());
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    labels.view[f] = Centroid(mesh, f).y() < 0 ? 0 : 1;
    bool has = false;
    for (const auto& c : candidates[f]) has |= c.view == labels.view[f];
    ASSERT_TRUE(has) << "face " << f << " not seen by its forced view";
  }
  for (bool level : {false, true}) {
    options.seam_levelling = level;
    AtlasSummary summary;
    absl::StatusOr<exporter::ExportMesh> t =
        BuildTexturedMesh(options, 0, mesh, views, adj, candidates, labels, &summary);
    ASSERT_TRUE(t.ok()) << t.status();
    EXPECT_EQ(summary.charts, 2);
    const std::vector<cv::Mat> atlases = Decode(*t);
    for (int f = 0; f < static_cast<int>(mesh.faces.size()); ++f) {
      const double grey = AtlasColour(*t, atlases, f).mean();
      if (level) {
        EXPECT_NEAR(grey, 150, 8) << "face " << f;
      } else {
        EXPECT_NEAR(grey, labels.view[f] == 0 ? 200 : 100, 4) << "face " << f;
      }
    }
    if (level) {
      EXPECT_NEAR(summary.seam_rms_before, 100, 2);
      EXPECT_LT(summary.seam_rms_after, 5);
      EXPECT_GT(summary.seam_vertices, 10);
    }
  }
}

TEST(BuildTexturedMesh, SeamBlendingMeetsInTheMiddleAndLeavesTheInteriorAlone) {
  // The wall of the test above, two views 40 grey levels apart, levelling off: only the local
  // blending acts. 100 texels per metre, so blend_width_px 30 reaches 0.3 m into each chart.
  std::vector<TextureView> views;
  const dense::TriangleMesh mesh = TwoViewWall(200, 160, &views);
  TextureOptions options;
  options.min_texel_size_m = 0;
  options.seam_levelling = false;
  options.blend_width_px = 30;
  options.max_blend_gap = 100;
  const auto adj = FaceAdjacency(mesh);
  const auto candidates = FaceCandidates(options, mesh, views);
  Labelling labels;
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    labels.view.push_back(Centroid(mesh, f).y() < 0 ? 0 : 1);
  }
  AtlasSummary summary;
  absl::StatusOr<exporter::ExportMesh> t =
      BuildTexturedMesh(options, 0, mesh, views, adj, candidates, labels, &summary);
  ASSERT_TRUE(t.ok()) << t.status();
  std::printf("seam gap rms %.1f -> %.1f, %d texels changed\n", summary.blend_rms_before,
              summary.blend_rms_after, summary.blend_texels);
  EXPECT_NEAR(summary.blend_rms_before, 40, 2);
  EXPECT_LT(summary.blend_rms_after, 5);
  EXPECT_GT(summary.blend_texels, 2 * 200 * 20);  // both sides, most of the strip
  EXPECT_EQ(summary.blend_gaps_left_out, 0);
  const std::vector<cv::Mat> atlases = Decode(*t);
  for (int f = 0; f < static_cast<int>(mesh.faces.size()); ++f) {
    const double y = Centroid(mesh, f).y(), grey = AtlasColour(*t, atlases, f).mean();
    const double own = labels.view[f] == 0 ? 200 : 160;
    if (std::abs(y) > 0.35) {
      EXPECT_NEAR(grey, own, 3) << "face " << f << " is beyond the blend strip";
    } else if (std::abs(y) < 0.15) {
      // Pulled towards the mean 180 (by about 11-16 levels at 7-13 texels from the seam).
      EXPECT_NEAR(grey, 180, 13) << "face " << f;
      EXPECT_GT(std::abs(grey - own), 6) << "face " << f;
    }
  }

  // A gap above max_blend_gap is a real edge: nothing is blended.
  options.max_blend_gap = 30;
  t = BuildTexturedMesh(options, 0, mesh, views, adj, candidates, labels, &summary);
  ASSERT_TRUE(t.ok()) << t.status();
  EXPECT_EQ(summary.blend_texels, 0);
  EXPECT_GT(summary.blend_gaps_left_out, 100);
  EXPECT_NEAR(summary.blend_rms_after, summary.blend_rms_before, 1e-9);
}

TEST(ObjRoundTrip, TexturedMeshSurvivesWriteObjAndReadObj) {
  dense::TriangleMesh mesh = Cube(2);
  std::vector<TextureView> views = {Camera({6, 0, 0}, {0, 0, 0}, cv::Scalar(0, 0, 255))};
  TextureOptions options;
  MeshTextureSummary summary;
  absl::StatusOr<exporter::ExportMesh> t = TextureMesh(options, 0, mesh, views, &summary);
  ASSERT_TRUE(t.ok()) << t.status();
  const auto dir = std::filesystem::path(::testing::TempDir()) / "texture_obj";
  std::filesystem::create_directories(dir);
  ASSERT_TRUE(exporter::WriteObj(*t, dir / "mesh.obj", {"test"}).ok());
  absl::StatusOr<exporter::ExportMesh> back = exporter::ReadObj(dir / "mesh.obj");
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_EQ(back->faces, t->faces);
  ASSERT_EQ(back->vertices.size(), t->vertices.size());
  for (size_t v = 0; v < t->vertices.size(); ++v) {
    EXPECT_LT((back->vertices[v] - t->vertices[v]).norm(), 1e-4);
  }
  ASSERT_EQ(back->textures.size(), t->textures.size());
  for (size_t f = 0; f < t->faces.size(); ++f) {
    EXPECT_EQ(back->TextureOf(f), t->TextureOf(f));
    for (int k = 0; k < 3; ++k)
      EXPECT_LT((back->corner_uv[f][k] - t->corner_uv[f][k]).norm(), 2e-6);
  }
  EXPECT_EQ(back->textures[0].encoded, t->textures[0].encoded);
}

TEST(TextureOptions, CheckNamesTheField) {
  TextureOptions o;
  EXPECT_TRUE(o.Check().ok());
  o.max_atlas_size_px = 10;
  EXPECT_NE(o.Check().message().find("max_atlas_size_px"), std::string::npos);
  o = TextureOptions();
  o.blend_width_px = 0;
  EXPECT_NE(o.Check().message().find("blend_width_px"), std::string::npos);
  o = TextureOptions();
  o.max_blend_gap = std::nan("");
  EXPECT_NE(o.Check().message().find("max_blend_gap"), std::string::npos);
}

}  // namespace
}  // namespace citymesh::texture
