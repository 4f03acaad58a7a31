#include "worker/dense/cloud/cloud.h"

#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <fstream>
#include <iterator>

#include "worker/dense/cloud/ply.h"

namespace citymesh::dense {
namespace {

namespace fs = std::filesystem;

std::filesystem::path TempDir() {
  std::filesystem::path dir = std::filesystem::temp_directory_path() /
                              ("citymesh_cloud_test_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  return dir;
}

TEST(Cloud, RoundTripKeepsEveryField) {
  DenseCloud cloud;
  for (int i = 0; i < 5; ++i) {
    CloudPoint p;
    p.position = {1.5f * i, -2.25f, 1000.125f + i};
    p.normal = Eigen::Vector3f(i, 1, 0).normalized();
    p.rgb = {static_cast<uint8_t>(10 * i), 20, 255};
    p.platform = static_cast<api::Platform>(i % 3);
    p.sigma_m = 0.01f * (i + 1);
    cloud.points.push_back(p);
  }
  const std::filesystem::path file = TempDir() / "cloud.ply";
  ASSERT_TRUE(WriteCloudPly(file, cloud).ok());
  absl::StatusOr<DenseCloud> read = ReadCloudPly(file);
  ASSERT_TRUE(read.ok()) << read.status();
  ASSERT_EQ(read->points.size(), 5u);
  for (int i = 0; i < 5; ++i) {
    const CloudPoint& a = cloud.points[i];
    const CloudPoint& b = read->points[i];
    EXPECT_EQ(a.position, b.position);
    EXPECT_EQ(a.normal, b.normal);
    EXPECT_EQ(a.rgb, b.rgb);
    EXPECT_EQ(a.platform, b.platform);
    EXPECT_FLOAT_EQ(a.sigma_m, b.sigma_m);
  }
}

TEST(Cloud, ReadsAsciiPolygonsAndDoubleCoordinates) {
  const std::filesystem::path file = TempDir() / "quad.ply";
  std::ofstream(file) << "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 4\n"
                         "property double x\nproperty double y\nproperty double z\n"
                         "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                         "839880.001 819880.002 4.5\n839881 819880 4.5\n839881 819881 4.5\n"
                         "839880 819881 4.5\n4 0 1 2 3\n";
  absl::StatusOr<TriangleMesh> mesh = ReadMeshPly(file);
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  ASSERT_EQ(mesh->vertices.size(), 4u);
  EXPECT_DOUBLE_EQ(mesh->vertices[0].x(), 839880.001);  // doubles are kept
  ASSERT_EQ(mesh->faces.size(), 2u);                     // the quad is fan-triangulated
  EXPECT_EQ(mesh->faces[1], (std::array<uint32_t, 3>{0, 2, 3}));
  EXPECT_EQ(mesh->comments.front(), "made by hand");
}

TEST(Cloud, MeshRoundTripInDoublePrecision) {
  TriangleMesh mesh;
  mesh.vertices = {{839880.0011, 819880.0, 4.5}, {839881.0, 819880.0, 4.5}, {839881, 819881, 5}};
  mesh.faces = {{0, 1, 2}};
  const std::filesystem::path file = TempDir() / "mesh.ply";
  ASSERT_TRUE(WriteMeshPly(file, mesh, /*double_precision=*/true).ok());
  absl::StatusOr<TriangleMesh> read = ReadMeshPly(file);
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(read->vertices, mesh.vertices);
  EXPECT_EQ(read->faces, mesh.faces);
}

std::string FileBytes(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

TEST(MeshPlyStreamWriter, PiecesGiveTheFileWriteMeshPlyWritesForTheWhole) {
  const fs::path dir = fs::path(::testing::TempDir()) / ("citymesh_stream_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  TriangleMesh a, b, whole;
  a.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0.25}};
  a.faces = {{0, 1, 2}};
  b.vertices = {{2, 0, 0}, {3, 0, 0}, {2, 1, 0}, {3, 1, 1.5}};
  b.faces = {{0, 1, 2}, {1, 3, 2}};
  whole.vertices = a.vertices;
  whole.vertices.insert(whole.vertices.end(), b.vertices.begin(), b.vertices.end());
  whole.faces = {{0, 1, 2}, {3, 4, 5}, {4, 6, 5}};
  whole.comments = {"two pieces"};
  ASSERT_TRUE(WriteMeshPly(dir / "whole.ply", whole).ok());
  {
    MeshPlyStreamWriter writer(dir / "stream.ply");
    ASSERT_TRUE(writer.Append(a).ok());
    ASSERT_TRUE(writer.Append(TriangleMesh{}).ok());
    ASSERT_TRUE(writer.Append(b).ok());
    EXPECT_EQ(writer.vertices(), 7);
    EXPECT_EQ(writer.faces(), 3);
    ASSERT_TRUE(writer.Finish({"two pieces"}).ok());
    EXPECT_FALSE(writer.Append(a).ok());
  }
  EXPECT_EQ(FileBytes(dir / "stream.ply"), FileBytes(dir / "whole.ply"));
  auto read = ReadMeshPly(dir / "stream.ply");
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(read->faces, whole.faces);

  // A bad piece is refused; a writer dropped unfinished leaves nothing behind.
  {
    MeshPlyStreamWriter writer(dir / "dropped.ply");
    TriangleMesh bad = a;
    bad.faces = {{0, 1, 3}};
    EXPECT_EQ(writer.Append(bad).code(), absl::StatusCode::kInvalidArgument);
    ASSERT_TRUE(writer.Append(a).ok());
  }
  std::vector<std::string> left;
  for (const auto& entry : fs::directory_iterator(dir)) left.push_back(entry.path().filename());
  std::sort(left.begin(), left.end());
  EXPECT_EQ(left, (std::vector<std::string>{"stream.ply", "whole.ply"}));
  fs::remove_all(dir);
}

TEST(Cloud, BadFilesNameTheProblem) {
  const std::filesystem::path dir = TempDir();
  EXPECT_EQ(ReadCloudPly(dir / "missing.ply").status().code(), absl::StatusCode::kNotFound);

  std::ofstream(dir / "truncated.ply", std::ios::binary)
      << "ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\n"
         "property float y\nproperty float z\nend_header\n"
      << std::string(20, '\0');
  absl::Status truncated = ReadCloudPly(dir / "truncated.ply").status();
  EXPECT_NE(truncated.message().find("truncated"), std::string::npos) << truncated;

  std::ofstream(dir / "no_z.ply") << "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                     "property float y\nend_header\n1 2\n";
  absl::Status no_z = ReadCloudPly(dir / "no_z.ply").status();
  EXPECT_NE(no_z.message().find("'z'"), std::string::npos) << no_z;

  std::ofstream(dir / "bad_face.ply")
      << "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
         "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
         "0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n";
  absl::Status bad_face = ReadMeshPly(dir / "bad_face.ply").status();
  EXPECT_NE(bad_face.message().find("vertex 7"), std::string::npos) << bad_face;

  std::ofstream(dir / "bad_platform.ply")
      << "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
         "property float z\nproperty uchar platform\nend_header\n0 0 0 9\n";
  absl::Status bad_platform = ReadCloudPly(dir / "bad_platform.ply").status();
  EXPECT_NE(bad_platform.message().find("platform 9"), std::string::npos) << bad_platform;

  std::ofstream(dir / "big_endian.ply") << "ply\nformat binary_big_endian 1.0\nend_header\n";
  EXPECT_FALSE(ReadCloudPly(dir / "big_endian.ply").ok());
}

TEST(Cloud, ReadsTheSimulatorsReferenceLidar) {
  // The simulator writes double x y z, uchar platform, float range; the reader takes any layout.
  const std::filesystem::path file = TempDir() / "lidar.ply";
  ASSERT_TRUE(WritePly(file, {{"x", PlyType::kFloat64, {839880.5}},
                              {"y", PlyType::kFloat64, {819880.25}},
                              {"z", PlyType::kFloat64, {4.5}},
                              {"platform", PlyType::kUint8, {1}},
                              {"range", PlyType::kFloat32, {12.5}}})
                  .ok());
  absl::StatusOr<PlyTable> table = ReadPly(file);
  ASSERT_TRUE(table.ok()) << table.status();
  EXPECT_DOUBLE_EQ(table->vertex.at("x")[0], 839880.5);
  EXPECT_EQ(table->vertex_type.at("range"), PlyType::kFloat32);
  EXPECT_DOUBLE_EQ(table->vertex.at("range")[0], 12.5);
}

TEST(Cloud, ThinToVoxelsAveragesEachCell) {
  // Two points in cell (0, 0, 0) with opposite directions, one in cell (-1, 2, 0) without one.
  const std::vector<Eigen::Vector3d> points = {{0.1, 0.2, 0.3}, {0.3, 0.4, 0.1}, {-0.2, 1.1, 0.4}};
  const std::vector<Eigen::Vector3d> directions = {Eigen::Vector3d::UnitX(),
                                                   -Eigen::Vector3d::UnitX()};
  const VoxelMeans v = ThinToVoxels(points, directions, 0.5);
  ASSERT_EQ(v.cells.size(), 2u);
  EXPECT_EQ(v.cells[0], (std::array<int64_t, 3>{-1, 2, 0}));  // index order
  EXPECT_EQ(v.cells[1], (std::array<int64_t, 3>{0, 0, 0}));
  EXPECT_TRUE(v.points[0].isApprox(Eigen::Vector3d(-0.2, 1.1, 0.4)));
  EXPECT_TRUE(v.points[1].isApprox(Eigen::Vector3d(0.2, 0.3, 0.2)));
  EXPECT_EQ(v.directions[0], Eigen::Vector3d::Zero());  // none given
  EXPECT_EQ(v.directions[1], Eigen::Vector3d::Zero());  // they cancel
  const VoxelMeans one = ThinToVoxels({{0, 0, 0}, {0.1, 0, 0}}, {{0, 3, 0}, {0, 1, 0}}, 1.0);
  ASSERT_EQ(one.points.size(), 1u);
  EXPECT_TRUE(one.directions[0].isApprox(Eigen::Vector3d::UnitY()));
}

}  // namespace
}  // namespace citymesh::dense
