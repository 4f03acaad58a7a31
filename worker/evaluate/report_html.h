// report.html of the evaluate stage: one self-contained page (no script, no external file; PNG
// plots embedded as data: URIs) that a city's reviewer opens offline. The plots are drawn with
// OpenCV and encoded with cv::imencode.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

#include "api/block.h"
#include "nlohmann/json.hpp"
#include "worker/evaluate/regions.h"
#include "worker/evaluate/surface_distance.h"

namespace citymesh::evaluate {

// PNG bytes of each plot; an empty string leaves the plot out.
struct ReportFigures {
  std::string histogram_png;    // distances 0..histogram_max_m, bars coloured by the ramp
  std::string region_bars_png;  // mean and P90 per region
  std::string top_view_png;     // reference points seen from above, coloured by distance
  std::string street_view_png;  // the same seen through a terrestrial camera
  std::string street_view_caption;
};

std::string HistogramPng(const DistanceStats& stats, double ramp_max_m, int width_px);
std::string RegionBarsPng(const std::vector<RegionDistances>& regions, double ramp_max_m,
                          int width_px);
// `points` in any metric frame with z up; drawn in order of height so roofs cover the ground.
std::string TopViewPng(const std::vector<Eigen::Vector3d>& points,
                       const std::vector<double>& distances, double ramp_max_m, int width_px);

// A camera to look at the coloured points from the street (block coordinates).
struct ViewCamera {
  std::string image;
  api::Sensor sensor;
  Eigen::Matrix3d world_from_cam = Eigen::Matrix3d::Identity();
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
};
// Points projected with the camera's full model (Brown–Conrady), nearest point per pixel wins.
std::string CameraViewPng(const std::vector<Eigen::Vector3d>& points,
                          const std::vector<double>& distances, double ramp_max_m,
                          const ViewCamera& camera, int width_px);
// The terrestrial camera (MMS first, then backpack, then any) in whose view most of `points`
// fall, among `cameras` (at most `max_candidates`, evenly spread, are tried).
std::optional<ViewCamera> ChooseStreetCamera(const std::vector<ViewCamera>& cameras,
                                             const std::vector<Eigen::Vector3d>& points,
                                             int max_candidates = 48);

// The page: summary, SfM, control and check points, per-region distances, truth, stage times,
// and the figures.
std::string RenderReportHtml(const nlohmann::json& report, const ReportFigures& figures);

}  // namespace citymesh::evaluate
