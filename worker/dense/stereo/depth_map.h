// The depth-map files of the `dense` stage, read by `fuse` (DESIGN.md §3). For every processed
// reference image, below the stage's output directory:
//   depth/<image file>.depth.bin   float32 depth along the camera's z (m, local frame), 0 = invalid
//   depth/<image file>.sigma.bin   float32 σ of that depth (m), 0 where invalid
//   depth/<image file>.color.png   8-bit BGR colour on the same grid
//   depth/<image file>.json        the grid's pinhole camera and pose, see DepthMap
// The .bin files use COLMAP's dense map format: ASCII header "width&height&channels&" then
// little-endian float32, planar by channel, row-major (value (row, col, ch) at
// data[ch·W·H + row·W + col]), so COLMAP's and other MVS tools read them too.
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "api/block.h"
#include "nlohmann/json.hpp"
#include "opencv2/core.hpp"

namespace citymesh::dense {

inline constexpr std::string_view kDepthMapFormat = "citymesh-depth/1";

struct DepthMap {
  std::string image;  // block image file, e.g. "images/uav/0001.jpg"
  api::Platform platform = api::Platform::kAerial;
  // Undistorted pinhole camera of the grid, block pixel convention ((0, 0) = top-left corner of
  // the top-left pixel): a point X_cam projects to (fx·x/z + cx, fy·y/z + cy).
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  Eigen::Matrix3d world_from_cam = Eigen::Matrix3d::Identity();  // local frame
  Eigen::Vector3d center = Eigen::Vector3d::Zero();              // local frame, metres
  std::vector<std::string> neighbors;                            // image files matched against
  double valid_fraction = 0;  // share of grid pixels with a depth
  double gsd_m = 0;           // median ground sampling distance (depth / f) of the valid pixels
  cv::Mat depth;              // CV_32F height × width, metres, 0 = invalid
  cv::Mat sigma;              // CV_32F, metres, 0 = invalid
  cv::Mat color;              // CV_8UC3 BGR; may be empty (no .color.png written)

  // The .json contents (without the rasters).
  nlohmann::json MetadataJson() const;
};

// output_dir / "depth" / (image + suffix), suffix one of ".depth.bin", ".sigma.bin",
// ".color.png", ".json".
std::filesystem::path DepthMapPath(const std::filesystem::path& output_dir,
                                   const std::string& image, const std::string& suffix);

// COLMAP dense map files (one channel CV_32F, or several planar channels of one size).
absl::Status WriteColmapFloatMap(const std::filesystem::path& path, const cv::Mat& map);
absl::StatusOr<cv::Mat> ReadColmapFloatMap(const std::filesystem::path& path);

// Writes the four files (creating directories). InvalidArgument when the rasters do not match
// width × height or have the wrong type; Internal naming the file when writing fails.
absl::Status WriteDepthMap(const std::filesystem::path& output_dir, const DepthMap& map);
// Reads them back (color stays empty when the .png is absent). NotFound / InvalidArgument
// naming the file.
absl::StatusOr<DepthMap> ReadDepthMap(const std::filesystem::path& output_dir,
                                      const std::string& image);

}  // namespace citymesh::dense
