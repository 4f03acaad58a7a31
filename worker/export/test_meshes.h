// Synthetic meshes and helpers for the export tests.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cmath>
#include <cstdint>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <tuple>
#include <vector>

#include "worker/export/glb.h"

namespace citymesh::exporter::testing {

// A height field of nx × ny vertices, `step_m` apart, from (x0, y0), with a few "buildings".
inline ExportMesh Terrain(int nx, int ny, double step_m, double x0, double y0, bool rgb = false) {
  ExportMesh mesh;
  for (int j = 0; j < ny; ++j) {
    for (int i = 0; i < nx; ++i) {
      const double x = x0 + i * step_m, y = y0 + j * step_m;
      double z = 3.0 * std::sin(x * 0.05) * std::cos(y * 0.04) + 0.0123 * (x - x0);
      // Block tops on a 60 m grid, by position so that coarser grids sample the same surface.
      const double bx = std::fmod(std::abs(x) + 1000.0, 60.0),
                   by = std::fmod(std::abs(y) + 1000.0, 60.0);
      if (bx > 20 && bx < 40 && by > 20 && by < 40) z += 25.0;
      mesh.vertices.emplace_back(x, y, z);
      if (rgb) {
        mesh.vertex_rgb.push_back({static_cast<uint8_t>(i * 7), static_cast<uint8_t>(j * 5),
                                   static_cast<uint8_t>((i + j) * 3)});
      }
    }
  }
  for (int j = 0; j + 1 < ny; ++j) {
    for (int i = 0; i + 1 < nx; ++i) {
      const uint32_t a = j * nx + i, b = a + 1, c = a + nx, d = c + 1;
      mesh.faces.push_back({a, b, d});
      mesh.faces.push_back({a, d, c});
    }
  }
  return mesh;
}

// Textures the terrain: each quad maps to its own cell of an atlas; faces alternate between
// `atlases` atlases by column.
inline void AddTexture(ExportMesh& mesh, int nx, int atlases) {
  mesh.corner_uv.clear();
  mesh.face_texture.clear();
  const int quads_per_row = nx - 1;
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    const size_t q = f / 2;
    const int qi = static_cast<int>(q % quads_per_row), qj = static_cast<int>(q / quads_per_row);
    const float u0 = (qi % 64) / 64.0f, v0 = (qj % 64) / 64.0f, s = 1 / 64.0f;
    const Eigen::Vector2f a(u0, v0), b(u0 + s, v0), c(u0, v0 + s), d(u0 + s, v0 + s);
    mesh.corner_uv.push_back(f % 2 == 0 ? std::array<Eigen::Vector2f, 3>{a, b, d}
                                        : std::array<Eigen::Vector2f, 3>{a, d, c});
    mesh.face_texture.push_back(static_cast<uint32_t>(qi % atlases));
  }
  mesh.textures.clear();
  for (int t = 0; t < atlases; ++t) {
    cv::Mat image(256, 256, CV_8UC3);
    for (int y = 0; y < image.rows; ++y) {
      for (int x = 0; x < image.cols; ++x) {
        image.at<cv::Vec3b>(y, x) =
            cv::Vec3b(static_cast<uint8_t>(x), static_cast<uint8_t>(y),
                      static_cast<uint8_t>(80 * t + ((x / 16 + y / 16) % 2) * 100));
      }
    }
    std::vector<uint8_t> jpeg;
    cv::imencode(".jpg", image, jpeg, {cv::IMWRITE_JPEG_QUALITY, 90});
    mesh.textures.push_back({jpeg, "image/jpeg"});
  }
}

// Nearest-point lookup among `points` that are at least 2 · cell apart.
class PointIndex {
 public:
  PointIndex(const std::vector<Eigen::Vector3d>& points, double cell)
      : points_(points), cell_(cell) {
    for (size_t i = 0; i < points.size(); ++i) grid_[Key(points[i])].push_back(i);
  }
  // Index of the nearest point and its distance (−1 when none within a cell).
  std::pair<int64_t, double> Nearest(const Eigen::Vector3d& p) const {
    const auto [i, j, k] = Key(p);
    int64_t best = -1;
    double best_d = 1e300;
    for (int64_t a = i - 1; a <= i + 1; ++a) {
      for (int64_t b = j - 1; b <= j + 1; ++b) {
        for (int64_t c = k - 1; c <= k + 1; ++c) {
          auto it = grid_.find({a, b, c});
          if (it == grid_.end()) continue;
          for (size_t n : it->second) {
            const double d = (points_[n] - p).norm();
            if (d < best_d) {
              best_d = d;
              best = static_cast<int64_t>(n);
            }
          }
        }
      }
    }
    return {best, best_d};
  }

 private:
  std::tuple<int64_t, int64_t, int64_t> Key(const Eigen::Vector3d& p) const {
    return {static_cast<int64_t>(std::floor(p.x() / cell_)),
            static_cast<int64_t>(std::floor(p.y() / cell_)),
            static_cast<int64_t>(std::floor(p.z() / cell_))};
  }
  const std::vector<Eigen::Vector3d>& points_;
  double cell_;
  std::map<std::tuple<int64_t, int64_t, int64_t>, std::vector<size_t>> grid_;
};

// A face as its vertex triple rotated to start with the smallest index (orientation kept).
inline std::array<uint32_t, 3> Canonical(std::array<uint32_t, 3> f) {
  while (f[0] > f[1] || f[0] > f[2]) f = {f[1], f[2], f[0]};
  return f;
}

}  // namespace citymesh::exporter::testing
