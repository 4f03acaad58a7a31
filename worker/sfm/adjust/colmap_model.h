// The adjusted model as a COLMAP 3.8 text model (cameras.txt, images.txt, points3D.txt; DESIGN.md
// §4 result layout sfm/), in the job's local frame, plus origin.json with the origin and CRS.
//
// One COLMAP camera per sensor, model FULL_OPENCV (fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6) with
// k4 = k5 = k6 = 0: COLMAP's OPENCV model has no k3, and FULL_OPENCV with a zero denominator is
// exactly our Brown–Conrady. COLMAP's pixel convention is ours ((0, 0) = top-left corner), so
// keypoints are written unchanged. Camera id = sensor index + 1, image id = image index + 1,
// point id = point index + 1. Only registered images are written.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "worker/sfm/adjust/reconstruction.h"
#include "worker/sfm/model/features_io.h"

namespace citymesh::sfm {

struct ColmapWriteOptions {
  // With features, every keypoint of an image is a POINTS2D entry (POINT3D_ID −1 when not
  // triangulated) and POINT2D_IDX is the feature index, so the model indexes the features files.
  // Without, only the observations of 3D points are listed.
  const std::vector<ImageFeatures>* features = nullptr;
  bool write_origin_json = true;  // origin.json: {"crs": ..., "origin": [x, y, z]}
};

// Creates `dir` if needed. Internal error naming the file when writing fails; InvalidArgument when
// `features` does not have one entry per image or a track's feature is out of range.
absl::Status WriteColmapText(const Reconstruction& reconstruction, const std::filesystem::path& dir,
                             const ColmapWriteOptions& options = {});

struct ColmapCamera {
  int id = 0;
  std::string model;
  int width = 0, height = 0;
  std::vector<double> params;
};
struct ColmapPoint2D {
  Eigen::Vector2d xy = Eigen::Vector2d::Zero();
  int64_t point3d_id = -1;
};
struct ColmapImage {
  int id = 0;
  Eigen::Quaterniond cam_from_world = Eigen::Quaterniond::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();  // of cam_from_world
  int camera_id = 0;
  std::string name;
  std::vector<ColmapPoint2D> points2d;
  Pose ToPose() const;  // world_from_cam and centre
};
struct ColmapTrackElement {
  int image_id = 0, point2d_idx = 0;
};
struct ColmapPoint3D {
  int64_t id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
  std::array<int, 3> rgb = {0, 0, 0};
  double error = 0;
  std::vector<ColmapTrackElement> track;
};
struct ColmapModel {
  std::vector<ColmapCamera> cameras;
  std::vector<ColmapImage> images;
  std::vector<ColmapPoint3D> points;
};

// Reads a COLMAP text model (any camera model; params as written). InvalidArgument naming the
// file and line when malformed, NotFound when a file is missing.
absl::StatusOr<ColmapModel> ReadColmapText(const std::filesystem::path& dir);

}  // namespace citymesh::sfm
