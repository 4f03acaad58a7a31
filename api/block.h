// The survey block manifest (block.json, DESIGN.md §4): typed structs, parsing with validation
// against schemas/block.schema.json plus the cross-field checks a schema cannot express, and
// conversion back to canonical JSON.
#pragma once

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace citymesh::api {

inline constexpr std::string_view kBlockFormat = "citymesh-block/1";

enum class Platform { kAerial, kMms, kBackpack };

// "aerial", "mms", "backpack": the names used in JSON, job options and reports.
std::string_view PlatformName(Platform platform);
std::optional<Platform> ParsePlatform(std::string_view name);

// Interior orientation of one camera, pixels; Brown–Conrady distortion in OpenCV's order.
struct Sensor {
  std::string id;
  Platform platform = Platform::kAerial;
  std::string rig;  // cameras mounted together share a rig name; "" when not given
  int width = 0;    // pixels
  int height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  double k1 = 0, k2 = 0, k3 = 0, p1 = 0, p2 = 0;
  std::optional<std::string> mask;  // relative path of the platform mask (white = usable)
  // Members the schema allows but this struct does not name, kept so ToJson round-trips them.
  nlohmann::json extra = nlohmann::json::object();
  bool operator==(const Sensor&) const = default;
};

// One image with its initial exterior orientation from GNSS/IMU.
struct Image {
  std::string file;                                  // relative path inside the block folder
  std::string sensor;                                // Sensor::id
  std::optional<std::string> time;                   // capture time, RFC 3339
  Eigen::Vector3d center = Eigen::Vector3d::Zero();  // camera centre, block CRS, metres
  Eigen::Vector3d center_sigma_m = Eigen::Vector3d::Ones();  // a-priori σ of the centre per axis
  // Rotation from camera (x right, y down, z forward) to world axes.
  Eigen::Matrix3d world_from_cam = Eigen::Matrix3d::Identity();
  double rotation_sigma_deg = 1.0;    // a-priori σ of the attitude
  std::optional<std::string> mask;    // per-image mask, overrides the sensor's
  std::optional<std::string> sha256;  // lower-case hex of the file's SHA-256
  nlohmann::json extra = nlohmann::json::object();
  bool operator==(const Image&) const = default;
};

struct GcpObservation {
  std::string image;    // Image::file
  double u = 0, v = 0;  // pixels, (0, 0) = top-left corner of the top-left pixel
  bool operator==(const GcpObservation&) const = default;
};

enum class GcpRole { kControl, kCheck };
std::string_view GcpRoleName(GcpRole role);

struct Gcp {
  std::string id;
  GcpRole role = GcpRole::kControl;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();  // block CRS, metres
  Eigen::Vector3d sigma_m = Eigen::Vector3d::Ones();
  std::vector<GcpObservation> observations;
  bool operator==(const Gcp&) const = default;
};

// Reference LiDAR cloud for the accuracy report.
struct Reference {
  std::string file;  // relative path, .ply or .las
  std::string kind = "lidar";
  bool operator==(const Reference&) const = default;
};

// Named axis-aligned box in block coordinates for per-region report figures.
struct Region {
  std::string name;
  Eigen::Vector3d min = Eigen::Vector3d::Zero();
  Eigen::Vector3d max = Eigen::Vector3d::Zero();
  bool operator==(const Region&) const = default;
};

struct Block {
  std::string format = std::string(kBlockFormat);
  std::string name;
  std::string crs;  // "EPSG:NNNN" or "LOCAL"
  std::vector<Sensor> sensors;
  std::vector<Image> images;
  std::vector<Gcp> gcps;
  std::optional<Reference> reference;
  std::vector<Region> regions;
  nlohmann::json extra = nlohmann::json::object();  // top-level "x-..." extension members
  bool operator==(const Block&) const = default;
};

// Omega-phi-kappa (degrees) of survey software, Pix4D / PATB convention: R = Rx(ω)·Ry(φ)·Rz(κ)
// turns world axes into camera axes x right, y up, z backwards (the camera looks along −z), so
// ω = φ = κ = 0 is a nadir image with its top towards world +Y. world_from_cam (OpenCV axes) is
// R·diag(1, −1, −1). Images may give "opk_deg" instead of "world_from_cam"; ParseBlock converts.
Eigen::Matrix3d WorldFromCamFromOpk(double omega_deg, double phi_deg, double kappa_deg);
// Inverse of WorldFromCamFromOpk for a rotation matrix, angles in (−180, 180], φ in [−90, 90].
Eigen::Vector3d OpkFromWorldFromCam(const Eigen::Matrix3d& world_from_cam);

// Validates `json` against block.schema.json, converts it, then checks what the schema cannot:
// unknown sensor of an image, duplicate image file / sensor id / GCP id, non-finite numbers,
// world_from_cam not a rotation, GCP observation of an unknown image or outside the image, and
// every path through CheckRelativePath. InvalidArgument whose message starts with the JSON
// pointer of the field at fault ("/images/3/sensor: unknown sensor 'mms-9'"); the pointer is
// also in the status payload (problem.h FieldOf).
absl::StatusOr<Block> ParseBlock(const nlohmann::json& json);

// Simulator truth (truth/cameras.json, DESIGN.md §4): the block's "sensors" and "images" with
// the true values, format "citymesh-truth-cameras/1", no name. Read with the same parser and
// checks as a block; the result has format kTruthCamerasFormat and no gcps/reference/regions.
inline constexpr std::string_view kTruthCamerasFormat = "citymesh-truth-cameras/1";
absl::StatusOr<Block> ParseTruthCameras(const nlohmann::json& json);

// Parses JSON text first (malformed JSON → InvalidArgument with field ""), then ParseBlock.
absl::StatusOr<Block> ParseBlockText(std::string_view text);

// Canonical JSON of the block; ParseBlock(ToJson(b)) == b.
nlohmann::json ToJson(const Block& block);

// Every file the block references, each once, in manifest order: images, then sensor and image
// masks, then the reference cloud.
std::vector<std::string> BlockFiles(const Block& block);

// Lookups by id / file name; nullptr when absent.
const Sensor* FindSensor(const Block& block, std::string_view id);
const Image* FindImage(const Block& block, std::string_view file);

// The job option "platforms" (job_request.schema.json): the platforms whose images take part.
// Absent → every platform. InvalidArgument naming "/options/platforms" for a value that is not a
// non-empty array of distinct platform names.
absl::StatusOr<std::vector<Platform>> PlatformsOption(const nlohmann::json& job_options);

// The block restricted to `platforms`: images (and their sensors) of other platforms are
// dropped, and so are GCP observations in dropped images; GCPs, the reference cloud and the
// regions stay, so the accuracy report of a platform subset is measured against the same truth
// (the paper's UAV / UAV + MMS / UAV + MMS + backpack comparison, issue [G]).
// FailedPrecondition when no image is left.
absl::StatusOr<Block> RestrictToPlatforms(Block block, const std::vector<Platform>& platforms);

// The platforms that have at least one image in the block, in enum order.
std::vector<Platform> BlockPlatforms(const Block& block);

// A path inside a dataset: relative, '/'-separated, no empty segment, no "." or ".." segment,
// no NUL, backslash or other control character, at most 1024 bytes. InvalidArgument saying why.
absl::Status CheckRelativePath(std::string_view path);

}  // namespace citymesh::api
