// Moves a terrestrial block onto the aerial block before the joint adjustment.
//
// After the terrestrial-only adjustment the street block is internally consistent but sits where
// its GNSS put it: metres off in street canyons, with a heading error. A joint adjustment started
// there sees the aerial↔terrestrial links with residuals of tens of pixels, which a robust loss
// would simply ignore. So each connected part of the terrestrial block is first moved rigidly
// (3D translation + rotation about the vertical, the part of the error GNSS/IMU leaves) so that
// its tie points lie on the aerial rays they are linked to: RANSAC over pairs of links, then
// iteratively re-weighted Gauss–Newton on the point-to-ray distances of the inliers.
//
// The point-to-ray distances leave the move along the rays free, and the links of a street come
// mostly from the one oblique direction that sees its façades: nearly parallel rays. Without a
// prior the move then slides metres along them (tiny seed 7: +4.6 m up, the MMS block from 0.64
// to 4.5 m off). So the move is weighted against the part's GNSS/IMU prior: a translation of
// the order of its centre σ and a heading of the order of its attitude σ cost as much as a
// link's distance of its σ; what the links determine well moves, the rest stays.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <limits>
#include <vector>

namespace citymesh::sfm {

// A terrestrial tie point (terrestrial frame) and an aerial ray that observes the same surface
// point (aerial frame, which is the target).
struct RayLink {
  Eigen::Vector3d terrestrial_point = Eigen::Vector3d::Zero();
  Eigen::Vector3d ray_origin = Eigen::Vector3d::Zero();
  Eigen::Vector3d ray_direction = Eigen::Vector3d::UnitZ();  // unit
};

struct RayAlignmentOptions {
  double inlier_distance_m = 0.5;  // point-to-ray distance of an inlier after alignment
  // σ of a link's point-to-ray distance (also the scale of the Cauchy weights).
  double ray_sigma_m = 0.15;
  // Prior of the move: 1σ of the translation (east, north, up; metres) and of the heading
  // (degrees) the part's GNSS/IMU leaves; infinite = no prior.
  Eigen::Vector3d translation_sigma_m =
      Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  double heading_sigma_deg = std::numeric_limits<double>::infinity();
  int ransac_iterations = 400;
  int min_inliers = 6;
  bool estimate_heading = true;  // rotation about the vertical; else translation only
  uint32_t seed = 1;             // RANSAC is deterministic for a seed
};

struct RayAlignment {
  bool ok = false;
  // target = rotation · (source − pivot) + pivot + translation
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d pivot = Eigen::Vector3d::Zero();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();
  double heading_deg = 0;
  int links = 0, inliers = 0;
  double rms_distance_m = 0;  // of the inliers after alignment
  // A-posteriori 1σ of the move (links and prior, ray_sigma_m per link): what the links fixed.
  Eigen::Vector3d translation_sigma_m = Eigen::Vector3d::Zero();
  double heading_sigma_deg = 0;

  Eigen::Vector3d Apply(const Eigen::Vector3d& p) const {
    return rotation * (p - pivot) + pivot + translation;
  }
};

RayAlignment AlignPointsToRays(const std::vector<RayLink>& links,
                               const RayAlignmentOptions& options);

}  // namespace citymesh::sfm
