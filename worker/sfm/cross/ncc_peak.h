// The peak of a template-matching score map, when it is a trustworthy match: strong, unique among
// the map's other peaks, inside the map and not beside positions that were not scored.
#pragma once

#include <opencv2/core.hpp>
#include <optional>

namespace citymesh::sfm::cross {

// Score value of positions that were not scored (the template's footprint left the image). NCC
// is ≥ −1, so this never wins.
inline constexpr float kNotScored = -2.0f;

// Sub-pixel offset (−0.5..0.5) of the vertex of the parabola through three samples of a peak.
double ParabolaOffset(double left, double centre, double right);

struct NccPeakOptions {
  double min_ncc = 0.5;
  // The best peak must beat every OTHER local maximum by this margin. Only local maxima count:
  // on soft images the main peak's own shoulder a few pixels away is nearly as high as its top,
  // and counting it rejected most good matches (tiny seed 7 with true poses, 3 → 9 linked images).
  double uniqueness = 0.05;
  // Local maxima within this distance of the best (px) are part of it (a flat or split top).
  int own_radius_px = 2;
  // false: every position outside own_radius_px is a rival (the stricter rule it replaced).
  bool rivals_are_local_maxima = true;
};

struct NccPeak {
  cv::Point2d position;  // sub-pixel (parabola fit), in score-map coordinates
  double score = 0;
};

// nullopt when the best score is under min_ncc, lies on the map's border or beside a kNotScored
// position (no sub-pixel fit possible), or another peak comes within `uniqueness` of it.
// `score` is CV_32F.
std::optional<NccPeak> FindNccPeak(const cv::Mat& score, const NccPeakOptions& options);

}  // namespace citymesh::sfm::cross
