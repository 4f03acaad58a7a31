#include "worker/mesh/mesh.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <random>
#include <algorithm>

#include "worker/evaluate/surface_distance.h"

namespace citymesh::mesh {
namespace {

namespace fs = std::filesystem;
using evaluate::AxisBox;
using evaluate::ComputeDistanceStats;
using evaluate::DistanceStats;
using evaluate::MeshAreaInBox;
using evaluate::PointToMeshDistances;

// An open scene, like a street corner: a 4 m × 4 m ground and two 2 m walls along two of its
// edges, seen from the open side only. Poisson wraps such a scene in a closed bubble; only
// trimming brings the area back to the truth.
constexpr double kSide = 4.0;
constexpr double kHeight = 2.0;
constexpr double kTrueArea = kSide * kSide + 2 * kSide * kHeight;  // 32 m²

dense::TriangleMesh TrueScene() {
  dense::TriangleMesh m;
  m.vertices = {{0, 0, 0},       {kSide, 0, 0},       {kSide, kSide, 0},  {0, kSide, 0},
                {0, 0, kHeight}, {0, kSide, kHeight}, {kSide, 0, kHeight}};
  m.faces = {{0, 1, 2}, {0, 2, 3},   // ground z = 0
             {0, 3, 5}, {0, 5, 4},   // wall x = 0
             {0, 4, 6}, {0, 6, 1}};  // wall y = 0
  return m;
}

// The scene's box with a margin wide enough to hold all that Poisson adds (its octree spans 1.1 ×
// the points' box, sky points included), so the untrimmed area is counted in full.
AxisBox SceneBox() { return {{-1, -1, -1}, {kSide + 1, kSide + 1, 7}}; }

struct Sample {
  Eigen::Vector3d position, normal;
};

// Uniform samples over the three faces, `per_m2` per square metre, with their true normals
// (towards the open side, where the cameras are).
std::vector<Sample> SampleScene(double per_m2, std::mt19937& rng) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<Sample> samples;
  const int ground = static_cast<int>(per_m2 * kSide * kSide);
  const int wall = static_cast<int>(per_m2 * kSide * kHeight);
  for (int i = 0; i < ground; ++i) {
    samples.push_back({{kSide * u(rng), kSide * u(rng), 0}, {0, 0, 1}});
  }
  for (int i = 0; i < wall; ++i) {
    samples.push_back({{0, kSide * u(rng), kHeight * u(rng)}, {1, 0, 0}});
    samples.push_back({{kSide * u(rng), 0, kHeight * u(rng)}, {0, 1, 0}});
  }
  return samples;
}

// A fused cloud as the fuse stage would write it: 1 cm Gaussian position noise, normals off by a
// few degrees, stray points floating in the street (random normals), and five false matches high
// in the sky, which stretch Poisson's bounding box upwards as such points do in real clouds.
dense::DenseCloud NoisyCloud(const std::vector<Sample>& samples, double sigma_m, int outliers,
                             std::mt19937& rng) {
  std::normal_distribution<double> noise(0.0, sigma_m);
  std::normal_distribution<double> tilt(0.0, 0.05);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  dense::DenseCloud cloud;
  cloud.comments = {"test scene"};
  for (const Sample& s : samples) {
    dense::CloudPoint p;
    p.position = (s.position + Eigen::Vector3d(noise(rng), noise(rng), noise(rng))).cast<float>();
    p.normal =
        (s.normal + Eigen::Vector3d(tilt(rng), tilt(rng), tilt(rng))).normalized().cast<float>();
    p.sigma_m = static_cast<float>(sigma_m);
    cloud.points.push_back(p);
  }
  for (int i = 0; i < outliers; ++i) {
    dense::CloudPoint p;
    // At least 0.5 m from every true face, so a blob Poisson grew around one would show.
    p.position =
        Eigen::Vector3d(0.6 + 2.9 * u(rng), 0.6 + 2.9 * u(rng), 0.5 + 1.3 * u(rng)).cast<float>();
    p.normal = Eigen::Vector3d(noise(rng), noise(rng), noise(rng)).normalized().cast<float>();
    cloud.points.push_back(p);
  }
  for (int i = 0; i < 5; ++i) {
    dense::CloudPoint p;
    p.position = Eigen::Vector3d(kSide * u(rng), kSide * u(rng), 5.0 + u(rng)).cast<float>();
    p.normal = Eigen::Vector3f(0, 0, -1);  // seen from below
    cloud.points.push_back(p);
  }
  return cloud;
}

fs::path FreshDir(const std::string& name) {
  const fs::path dir =
      fs::path(::testing::TempDir()) / ("citymesh_mesh_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

std::vector<Eigen::Vector3d> Positions(const std::vector<Sample>& samples) {
  std::vector<Eigen::Vector3d> out;
  for (const Sample& s : samples) out.push_back(s.position);
  return out;
}

DistanceStats Distances(const std::vector<Eigen::Vector3d>& points, const dense::TriangleMesh& to) {
  auto d = PointToMeshDistances(points, to);
  EXPECT_TRUE(d.ok()) << d.status();
  return d.ok() ? ComputeDistanceStats(*d) : DistanceStats{};
}

// One run of the stage on the noisy scene, shared by the tests that look at its outputs.
class OpenSceneTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    std::mt19937 rng(42);
    const std::vector<Sample> samples = SampleScene(1600, rng);  // ~51 k points, ~2.5 cm apart
    dir_ = new fs::path(FreshDir("open_scene"));
    ASSERT_TRUE(dense::WriteCloudPly(*dir_ / "dense.ply", NoisyCloud(samples, 0.01, 50, rng)).ok());
    RecordingProgress progress;
    auto summary = RunMesh(MeshOptions{}, {*dir_ / "dense.ply", *dir_ / "out"}, progress);
    ASSERT_TRUE(summary.ok()) << summary.status();
    summary_ = new MeshSummary(*summary);
    // Fresh noise-free samples of the true surface, to look for holes in the mesh.
    std::mt19937 truth_rng(7);
    truth_points_ = new std::vector<Eigen::Vector3d>(Positions(SampleScene(1000, truth_rng)));
    std::cerr << summary_->ToJson().dump(1) << "\n";
  }
  static void TearDownTestSuite() {
    fs::remove_all(*dir_);
    delete dir_;
    delete summary_;
    delete truth_points_;
  }
  void SetUp() override { ASSERT_NE(summary_, nullptr) << "the shared RunMesh failed"; }

  static dense::TriangleMesh Read(const std::string& file) {
    auto mesh = dense::ReadMeshPly(*dir_ / "out" / file);
    EXPECT_TRUE(mesh.ok()) << mesh.status();
    return mesh.ok() ? *mesh : dense::TriangleMesh{};
  }

  static fs::path* dir_;
  static MeshSummary* summary_;
  static std::vector<Eigen::Vector3d>* truth_points_;
};
fs::path* OpenSceneTest::dir_ = nullptr;
MeshSummary* OpenSceneTest::summary_ = nullptr;
std::vector<Eigen::Vector3d>* OpenSceneTest::truth_points_ = nullptr;

TEST_F(OpenSceneTest, SummaryDescribesTheRun) {
  EXPECT_EQ(summary_->input_points, 51200 + 50 + 5);
  EXPECT_EQ(summary_->points_without_normal, 0);
  EXPECT_GT(summary_->median_spacing_m, 0.01);
  EXPECT_LT(summary_->median_spacing_m, 0.05);
  // 1.1 × 4.5 m over a ~2 cm spacing: 2^8 cells.
  EXPECT_EQ(summary_->poisson_depth, 8);
  EXPECT_GT(summary_->faces_removed_by_distance, 0);
  EXPECT_EQ(summary_->poisson_faces, summary_->faces + summary_->faces_removed_by_distance +
                                         summary_->faces_removed_by_support +
                                         summary_->faces_removed_by_component);
  EXPECT_LE(summary_->components, 3);
  const nlohmann::json j = summary_->ToJson();
  EXPECT_EQ(j["poisson_depth"], summary_->poisson_depth);
  EXPECT_EQ(j["lods"].size(), 2u);
  EXPECT_TRUE(j["seconds"].contains("poisson"));
}

TEST_F(OpenSceneTest, MeshLiesOnTheTrueSurfaceAndCoversIt) {
  const dense::TriangleMesh mesh = Read("mesh.ply");
  ASSERT_EQ(static_cast<int64_t>(mesh.faces.size()), summary_->faces);
  // The mesh is where the surface is: 1 cm noise averages out to a few millimetres.
  const DistanceStats to_truth = Distances(mesh.vertices, TrueScene());
  std::cerr << "mesh → truth " << to_truth.ToJson().dump() << "\n";
  EXPECT_LT(to_truth.mean, 0.01);
  EXPECT_LT(to_truth.p95, 0.025);
  // No blobs around the stray points: nothing far from the true surface survives (the worst
  // vertices are those of the narrow rim trimming leaves past the open borders, ≤ 2 × spacing).
  EXPECT_LT(to_truth.max, 0.3);
  // And the surface is all there: no holes.
  const DistanceStats from_truth = Distances(*truth_points_, mesh);
  std::cerr << "truth → mesh " << from_truth.ToJson().dump() << "\n";
  EXPECT_LT(from_truth.mean, 0.01);
  EXPECT_LT(from_truth.p95, 0.025);
}

TEST_F(OpenSceneTest, NoBubble) {
  const dense::TriangleMesh mesh = Read("mesh.ply");
  const double area = MeshAreaInBox(mesh, SceneBox());
  std::cerr << "area in box " << area << " m², true " << kTrueArea << " m²\n";
  EXPECT_LE(area, 1.3 * kTrueArea);
  EXPECT_GE(area, 0.9 * kTrueArea);
  EXPECT_NEAR(summary_->area_m2, evaluate::MeshArea(mesh), 1e-3 * summary_->area_m2);
}

TEST_F(OpenSceneTest, LevelsOfDetailShrinkWithBoundedError) {
  const dense::TriangleMesh full = Read("mesh.ply");
  const dense::TriangleMesh lod1 = Read("mesh_lod1.ply");
  const dense::TriangleMesh lod2 = Read("mesh_lod2.ply");
  ASSERT_EQ(summary_->lods.size(), 2u);
  EXPECT_EQ(summary_->lods[0].file, "mesh_lod1.ply");
  EXPECT_EQ(static_cast<int64_t>(lod1.faces.size()), summary_->lods[0].faces);
  EXPECT_EQ(static_cast<int64_t>(lod2.faces.size()), summary_->lods[1].faces);
  // Close to the asked-for fractions of the full mesh.
  EXPECT_NEAR(static_cast<double>(lod1.faces.size()) / full.faces.size(), 0.25, 0.03);
  EXPECT_NEAR(static_cast<double>(lod2.faces.size()) / full.faces.size(), 0.06, 0.01);
  // Planes simplify without losing shape: errors stay at the noise level.
  for (const auto* lod : {&lod1, &lod2}) {
    const DistanceStats to_truth = Distances(lod->vertices, TrueScene());
    const DistanceStats from_truth = Distances(*truth_points_, *lod);
    std::cerr << "lod: " << lod->faces.size() << " faces, → truth " << to_truth.mean
              << " m mean, truth → " << from_truth.mean << " m mean\n";
    EXPECT_LT(to_truth.mean, 0.015);
    EXPECT_LT(from_truth.mean, 0.015);
    EXPECT_LT(from_truth.p95, 0.04);
    EXPECT_NEAR(MeshAreaInBox(*lod, SceneBox()), MeshAreaInBox(full, SceneBox()), 0.05 * kTrueArea);
  }
}

// Vertices lying exactly on the plane coordinate[axis] = value (where the tile cut put them),
// each with the side of the plane its faces are on (−1 or +1).
struct SeamVertex {
  Eigen::Vector3d position;
  int side = 0;
};
std::vector<SeamVertex> SeamVertices(const dense::TriangleMesh& mesh, int axis, double seam) {
  // The PLY files hold floats: the seam's value as written.
  const double value = static_cast<float>(seam);
  std::vector<int> side(mesh.vertices.size(), 0);
  for (const auto& f : mesh.faces) {
    const double centroid =
        (mesh.vertices[f[0]][axis] + mesh.vertices[f[1]][axis] + mesh.vertices[f[2]][axis]) / 3;
    for (uint32_t v : f) {
      if (mesh.vertices[v][axis] == value && centroid != value) side[v] = centroid < value ? -1 : 1;
    }
  }
  std::vector<SeamVertex> out;
  for (size_t v = 0; v < mesh.vertices.size(); ++v) {
    if (side[v] != 0) out.push_back({mesh.vertices[v], side[v]});
  }
  return out;
}

TEST_F(OpenSceneTest, TilesMeetAlongTheirSeamsAndGiveTheWholeMesh) {
  // The same cloud in a 2 × 2 grid of tiles (the seams cross the ground and both walls).
  MeshOptions options;
  options.tile_size_m = 2.05;
  RecordingProgress progress;
  auto tiled = RunMesh(options, {*dir_ / "dense.ply", *dir_ / "tiled"}, progress);
  ASSERT_TRUE(tiled.ok()) << tiled.status();
  std::cerr << "tiled: " << tiled->ToJson().dump() << "\n";
  ASSERT_EQ(tiled->tiles.size(), 4u);
  int64_t points = 0;
  for (const MeshTileSummary& t : tiled->tiles) {
    points += t.points;
    EXPECT_GT(t.meshed_points, t.points);  // the overlap band
    EXPECT_GT(t.faces, 0);
  }
  EXPECT_EQ(points, summary_->input_points);
  EXPECT_NEAR(tiled->tile_overlap_m, 20 * tiled->median_spacing_m, 1e-9);
  EXPECT_GT(tiled->faces_removed_by_tile_cut, 0);
  EXPECT_NEAR(tiled->median_spacing_m, summary_->median_spacing_m, 0.05 * summary_->median_spacing_m);

  auto read = dense::ReadMeshPly(*dir_ / "tiled" / "mesh.ply");
  ASSERT_TRUE(read.ok()) << read.status();
  const dense::TriangleMesh& mesh = *read;
  const dense::TriangleMesh whole = Read("mesh.ply");
  // As close to the truth as the untiled mesh, and as complete, near the seams too.
  const DistanceStats to_truth = Distances(mesh.vertices, TrueScene());
  const DistanceStats from_truth = Distances(*truth_points_, mesh);
  std::cerr << "tiled → truth " << to_truth.ToJson().dump() << "\ntruth → tiled "
            << from_truth.ToJson().dump() << "\n";
  EXPECT_LT(to_truth.mean, 0.01);
  EXPECT_LT(to_truth.p95, 0.025);
  EXPECT_LT(from_truth.mean, 0.01);
  EXPECT_LT(from_truth.p95, 0.025);
  const double seam = tiled->tiles[0].box.hi.x();
  std::vector<Eigen::Vector3d> near_seams;
  for (const auto& p : *truth_points_) {
    if (std::abs(p.x() - seam) < 0.05 || std::abs(p.y() - tiled->tiles[0].box.hi.y()) < 0.05) {
      near_seams.push_back(p);
    }
  }
  ASSERT_GT(near_seams.size(), 100u);
  const DistanceStats seam_holes = Distances(near_seams, mesh);
  std::cerr << "truth near the seams → tiled " << seam_holes.ToJson().dump() << "\n";
  EXPECT_LT(seam_holes.p95, 0.025);
  EXPECT_NEAR(MeshAreaInBox(mesh, SceneBox()), MeshAreaInBox(whole, SceneBox()), 0.03 * kTrueArea);

  // The two sides of a seam end on the same line: the crack between them is narrower than the
  // mesh's edges (vertex-to-vertex distance over-states it by up to half an edge).
  for (int axis = 0; axis < 2; ++axis) {
    const std::vector<SeamVertex> on_seam =
        SeamVertices(mesh, axis, tiled->tiles[0].box.hi[axis]);
    std::vector<double> gaps;
    for (const SeamVertex& a : on_seam) {
      double best = INFINITY;
      for (const SeamVertex& b : on_seam) {
        if (b.side != a.side) best = std::min(best, (a.position - b.position).norm());
      }
      if (std::isfinite(best)) gaps.push_back(best);
    }
    ASSERT_GT(gaps.size(), 50u) << "axis " << axis;
    std::sort(gaps.begin(), gaps.end());
    const double median = gaps[gaps.size() / 2], p95 = gaps[gaps.size() * 95 / 100];
    std::cerr << "seam " << axis << ": " << on_seam.size() << " vertices, gap median " << median
              << " m, p95 " << p95 << " m\n";
    EXPECT_LT(median, tiled->median_spacing_m);
    EXPECT_LT(p95, 2 * tiled->median_spacing_m);
  }

  // The levels of detail keep every seam vertex of the full mesh, so their tiles meet too.
  auto lod1 = dense::ReadMeshPly(*dir_ / "tiled" / "mesh_lod1.ply");
  ASSERT_TRUE(lod1.ok()) << lod1.status();
  EXPECT_NEAR(static_cast<double>(lod1->faces.size()) / mesh.faces.size(), 0.25, 0.03);
  const std::vector<SeamVertex> full_seam = SeamVertices(mesh, 0, seam);
  const std::vector<SeamVertex> lod_seam = SeamVertices(*lod1, 0, seam);
  ASSERT_EQ(lod_seam.size(), full_seam.size());
  for (size_t i = 0; i < full_seam.size(); ++i) {
    bool found = false;
    for (const SeamVertex& l : lod_seam) found = found || l.position == full_seam[i].position;
    EXPECT_TRUE(found) << "seam vertex " << full_seam[i].position.transpose() << " lost in LOD 1";
  }
}

TEST(RunMesh, WithoutTrimmingPoissonAddsSurfaceBeyondThePoints) {
  // Proves the area test above is meaningful: the raw Poisson surface of the same kind of scene
  // runs on from every open border to the octree's box (up the walls towards the sky points, out
  // past the ground's edges) and holds far more area than the truth.
  std::mt19937 rng(3);
  const fs::path dir = FreshDir("untrimmed");
  ASSERT_TRUE(
      dense::WriteCloudPly(dir / "dense.ply", NoisyCloud(SampleScene(400, rng), 0.01, 50, rng))
          .ok());
  MeshOptions options;
  options.trim = false;
  options.lod_face_fractions.clear();
  RecordingProgress progress;
  auto summary = RunMesh(options, {dir / "dense.ply", dir / "out"}, progress);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->faces, summary->poisson_faces);
  auto mesh = dense::ReadMeshPly(dir / "out" / "mesh.ply");
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  const double area = MeshAreaInBox(*mesh, SceneBox());
  std::cerr << "untrimmed area in box " << area << " m²\n";
  EXPECT_GT(area, 1.8 * kTrueArea);
  EXPECT_FALSE(fs::exists(dir / "out" / "mesh_lod1.ply"));
  fs::remove_all(dir);
}

TEST(RunMesh, MissingEmptyOrNormalLessCloudIsAClearError) {
  const fs::path dir = FreshDir("errors");
  RecordingProgress progress;
  auto missing = RunMesh(MeshOptions{}, {dir / "nope.ply", dir / "out"}, progress);
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kNotFound);
  EXPECT_NE(missing.status().message().find("nope.ply"), std::string::npos);

  ASSERT_TRUE(dense::WriteCloudPly(dir / "empty.ply", dense::DenseCloud{}).ok());
  auto empty = RunMesh(MeshOptions{}, {dir / "empty.ply", dir / "out"}, progress);
  EXPECT_EQ(empty.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(empty.status().message().find("0 points with a normal"), std::string::npos)
      << empty.status();

  dense::DenseCloud no_normals;
  for (int i = 0; i < 100; ++i) {
    dense::CloudPoint p;
    p.position = Eigen::Vector3f(i * 0.01f, 0, 0);
    no_normals.points.push_back(p);
  }
  ASSERT_TRUE(dense::WriteCloudPly(dir / "flat.ply", no_normals).ok());
  auto flat = RunMesh(MeshOptions{}, {dir / "flat.ply", dir / "out"}, progress);
  EXPECT_EQ(flat.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(flat.status().message().find("(100 in all)"), std::string::npos) << flat.status();

  std::ofstream(dir / "garbage.ply") << "not a ply\n";
  auto garbage = RunMesh(MeshOptions{}, {dir / "garbage.ply", dir / "out"}, progress);
  EXPECT_EQ(garbage.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_FALSE(fs::exists(dir / "out" / "mesh.ply"));
  fs::remove_all(dir);
}

TEST(MeshOptions, CheckNamesTheField) {
  EXPECT_TRUE(MeshOptions{}.Check().ok());
  auto expect_field = [](MeshOptions o, const std::string& field) {
    const absl::Status s = o.Check();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << field;
    EXPECT_NE(s.message().find("MeshOptions." + field + " "), std::string::npos) << s;
  };
  MeshOptions o;
  o.depth = -1;
  expect_field(o, "depth");
  o = {};
  o.max_depth = 3;  // below min_depth 5
  expect_field(o, "max_depth");
  o = {};
  o.cell_spacing_ratio = 0;
  expect_field(o, "cell_spacing_ratio");
  o = {};
  o.samples_per_node = 0.5;
  expect_field(o, "samples_per_node");
  o = {};
  o.trim_distance_factor = std::nan("");
  expect_field(o, "trim_distance_factor");
  o = {};
  o.trim_support_points = 0;
  expect_field(o, "trim_support_points");
  o = {};
  o.min_component_faces = -1;
  expect_field(o, "min_component_faces");
  o = {};
  o.lod_face_fractions = {0.25, 0.5};
  expect_field(o, "lod_face_fractions[1]");
  o = {};
  o.lod_face_fractions = {1.0};
  expect_field(o, "lod_face_fractions[0]");
  // RunMesh checks first.
  RecordingProgress progress;
  o = {};
  o.threads = -2;
  EXPECT_EQ(RunMesh(o, {"/nonexistent/dense.ply", "/nonexistent/out"}, progress).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(ChoosePoissonDepth, FollowsTheSpacingWithinTheBounds) {
  MeshOptions o;
  // 1.1 · 100 m / 0.05 m = 2200 cells → 2^12, capped at 11.
  EXPECT_EQ(ChoosePoissonDepth(100, 0.05, o), 11);
  // 1.1 · 4 / 0.02 = 220 → 2^8.
  EXPECT_EQ(ChoosePoissonDepth(4, 0.02, o), 8);
  o.cell_spacing_ratio = 2;
  EXPECT_EQ(ChoosePoissonDepth(4, 0.02, o), 7);
  EXPECT_EQ(ChoosePoissonDepth(1, 1, o), o.min_depth);
  EXPECT_EQ(ChoosePoissonDepth(0, 0, o), o.min_depth);
}

TEST(FaceComponents, CountsPiecesJoinedThroughVertices) {
  dense::TriangleMesh m;
  m.vertices.resize(9, Eigen::Vector3d::Zero());
  m.faces = {{0, 1, 2}, {2, 3, 4}, {5, 6, 7}};  // two pieces; vertex 8 unused
  int count = 0;
  const std::vector<int> c = FaceComponents(m, &count);
  EXPECT_EQ(count, 2);
  EXPECT_EQ(c[0], c[1]);
  EXPECT_NE(c[0], c[2]);
  CompactVertices(m);
  EXPECT_EQ(m.vertices.size(), 8u);
  EXPECT_EQ(m.faces[2][2], 7u);
}

TEST(SimplifyMesh, ReachesTheTargetOnAGridAndRejectsBadInput) {
  // A flat 40 × 40 grid of 3200 triangles.
  dense::TriangleMesh grid;
  const int n = 40;
  for (int y = 0; y <= n; ++y) {
    for (int x = 0; x <= n; ++x) grid.vertices.emplace_back(x * 0.1, y * 0.1, 0.0);
  }
  for (int y = 0; y < n; ++y) {
    for (int x = 0; x < n; ++x) {
      const uint32_t a = y * (n + 1) + x, b = a + 1, c = a + n + 1, d = c + 1;
      grid.faces.push_back({a, b, d});
      grid.faces.push_back({a, d, c});
    }
  }
  auto simplified = SimplifyMesh(grid, 800);
  ASSERT_TRUE(simplified.ok()) << simplified.status();
  EXPECT_LE(simplified->faces.size(), 850u);
  EXPECT_GE(simplified->faces.size(), 700u);
  for (const auto& v : simplified->vertices) EXPECT_NEAR(v.z(), 0.0, 1e-9);
  EXPECT_NEAR(evaluate::MeshArea(*simplified), 16.0, 1e-6);  // borders kept
  EXPECT_EQ(SimplifyMesh(dense::TriangleMesh{}, 10).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(SimplifyMesh(grid, 0).status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace citymesh::mesh
