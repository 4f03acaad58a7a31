#include "api/block.h"

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "api/absl_compat.h"
#include "api/problem.h"
#include "api/schemas.h"
#include "api/sha256.h"

namespace citymesh::api {
namespace {

using nlohmann::json;

// The dataset stores the manifest itself under this name, so no block file may use it.
constexpr std::string_view kManifestName = "block.json";
// Orthonormality tolerance of world_from_cam: manifests written with 6-7 significant digits
// still pass, a scaled or sheared matrix does not.
constexpr double kRotationTolerance = 1e-5;

absl::Status Bad(std::string pointer, std::string_view what) {
  std::string message = absl::StrCat(pointer, ": ", ToAbsl(what));
  return WithField(absl::InvalidArgumentError(message), std::move(pointer));
}

std::string Ptr(std::string_view array, std::size_t index, std::string_view member = {}) {
  std::string p = absl::StrCat("/", ToAbsl(array), "/", index);
  if (!member.empty()) absl::StrAppend(&p, "/", ToAbsl(member));
  return p;
}

// JSON has no NaN, but a document built in code can hold one; valijson's numeric checks are
// unreliable with NaN, so this runs before the schema.
// Manifests nest 5 levels deep; the bound keeps this recursion (and everyone's after it) far from
// the stack limit whatever a client sends.
constexpr int kMaxDepth = 64;

absl::Status CheckFinite(const json& j, std::string pointer, int depth = 0) {
  if (depth > kMaxDepth && (j.is_array() || j.is_object())) {
    return Bad(pointer, absl::StrCat("nested deeper than ", kMaxDepth, " levels"));
  }
  if (j.is_number_float()) {
    if (!std::isfinite(j.get<double>())) return Bad(pointer, "number is not finite (NaN or inf)");
  } else if (j.is_array()) {
    for (std::size_t i = 0; i < j.size(); ++i) {
      if (absl::Status s = CheckFinite(j[i], absl::StrCat(pointer, "/", i), depth + 1); !s.ok()) {
        return s;
      }
    }
  } else if (j.is_object()) {
    for (const auto& [key, value] : j.items()) {
      std::string token = key;
      std::string escaped;
      for (char c : token) {
        if (c == '~')
          escaped += "~0";
        else if (c == '/')
          escaped += "~1";
        else
          escaped += c;
      }
      if (absl::Status s = CheckFinite(value, absl::StrCat(pointer, "/", escaped), depth + 1);
          !s.ok()) {
        return s;
      }
    }
  }
  return absl::OkStatus();
}

bool IsPathField(std::string_view pointer) {
  return pointer.ends_with("/file") || pointer.ends_with("/mask");
}

Eigen::Vector3d Vec3(const json& j) {
  return {j[0].get<double>(), j[1].get<double>(), j[2].get<double>()};
}

json Vec3Json(const Eigen::Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); }

std::optional<std::string> OptionalString(const json& object, const char* key) {
  auto it = object.find(key);
  if (it == object.end() || it->is_null()) return std::nullopt;
  return it->get<std::string>();
}

double NumberOr(const json& object, const char* key, double fallback) {
  auto it = object.find(key);
  return it == object.end() ? fallback : it->get<double>();
}

json Extra(const json& object, const std::set<std::string_view>& known) {
  json extra = json::object();
  for (const auto& [key, value] : object.items()) {
    if (!known.count(key)) extra[key] = value;
  }
  return extra;
}

void MergeExtra(json& object, const json& extra) {
  if (!extra.is_object()) return;
  for (const auto& [key, value] : extra.items()) {
    if (!object.contains(key)) object[key] = value;
  }
}

json OptionalJson(const std::optional<std::string>& s) { return s ? json(*s) : json(nullptr); }

const std::set<std::string_view> kSensorKeys = {"id", "platform", "rig", "width", "height",
                                                "fx", "fy",       "cx",  "cy",    "k1",
                                                "k2", "k3",       "p1",  "p2",    "mask"};
const std::set<std::string_view> kImageKeys = {
    "file",           "sensor",         "time",    "center",
    "center_sigma_m", "world_from_cam", "opk_deg", "rotation_sigma_deg",
    "mask",           "sha256"};
const std::set<std::string_view> kBlockKeys = {"format", "name", "crs",       "sensors",
                                               "images", "gcps", "reference", "regions"};

// Schema has accepted `j`, so every get<> below finds the type it expects.
Block Convert(const json& j) {
  Block b;
  b.format = j.at("format").get<std::string>();
  b.name = j.at("name").get<std::string>();
  b.crs = j.at("crs").get<std::string>();
  for (const json& js : j.at("sensors")) {
    Sensor s;
    s.id = js.at("id").get<std::string>();
    s.platform = *ParsePlatform(js.at("platform").get<std::string>());
    s.rig = js.value("rig", std::string());
    s.width = js.at("width").get<int>();
    s.height = js.at("height").get<int>();
    s.fx = js.at("fx").get<double>();
    s.fy = js.at("fy").get<double>();
    s.cx = js.at("cx").get<double>();
    s.cy = js.at("cy").get<double>();
    s.k1 = NumberOr(js, "k1", 0);
    s.k2 = NumberOr(js, "k2", 0);
    s.k3 = NumberOr(js, "k3", 0);
    s.p1 = NumberOr(js, "p1", 0);
    s.p2 = NumberOr(js, "p2", 0);
    s.mask = OptionalString(js, "mask");
    s.extra = Extra(js, kSensorKeys);
    b.sensors.push_back(std::move(s));
  }
  for (const json& ji : j.at("images")) {
    Image im;
    im.file = ji.at("file").get<std::string>();
    im.sensor = ji.at("sensor").get<std::string>();
    im.time = OptionalString(ji, "time");
    im.center = Vec3(ji.at("center"));
    im.center_sigma_m = Vec3(ji.at("center_sigma_m"));
    if (auto r = ji.find("world_from_cam"); r != ji.end()) {
      for (int row = 0; row < 3; ++row) {
        for (int col = 0; col < 3; ++col) {
          im.world_from_cam(row, col) = (*r)[row][col].get<double>();
        }
      }
    } else {
      Eigen::Vector3d opk = Vec3(ji.at("opk_deg"));
      im.world_from_cam = WorldFromCamFromOpk(opk[0], opk[1], opk[2]);
    }
    im.rotation_sigma_deg = ji.at("rotation_sigma_deg").get<double>();
    im.mask = OptionalString(ji, "mask");
    im.sha256 = OptionalString(ji, "sha256");
    if (im.sha256) {
      for (char& c : *im.sha256) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    }
    im.extra = Extra(ji, kImageKeys);
    b.images.push_back(std::move(im));
  }
  if (auto it = j.find("gcps"); it != j.end()) {
    for (const json& jg : *it) {
      Gcp g;
      g.id = jg.at("id").get<std::string>();
      g.role = jg.at("role").get<std::string>() == "check" ? GcpRole::kCheck : GcpRole::kControl;
      g.xyz = Vec3(jg.at("xyz"));
      g.sigma_m = Vec3(jg.at("sigma_m"));
      if (auto obs = jg.find("observations"); obs != jg.end()) {
        for (const json& jo : *obs) {
          g.observations.push_back({jo.at("image").get<std::string>(), jo.at("u").get<double>(),
                                    jo.at("v").get<double>()});
        }
      }
      b.gcps.push_back(std::move(g));
    }
  }
  if (auto it = j.find("reference"); it != j.end()) {
    b.reference = Reference{it->at("file").get<std::string>(), it->value("kind", "lidar")};
  }
  if (auto it = j.find("regions"); it != j.end()) {
    for (const json& jr : *it) {
      b.regions.push_back(
          {jr.at("name").get<std::string>(), Vec3(jr.at("min")), Vec3(jr.at("max"))});
    }
  }
  b.extra = Extra(j, kBlockKeys);
  return b;
}

absl::Status CheckPathField(const std::string& pointer, std::string_view path) {
  if (absl::Status s = CheckRelativePath(path); !s.ok()) return Bad(pointer, ToStd(s.message()));
  if (path == kManifestName) {
    return Bad(pointer, absl::StrCat("'", ToAbsl(kManifestName), "' is reserved for the manifest"));
  }
  return absl::OkStatus();
}

bool Finite(const Eigen::Vector3d& v) { return v.allFinite(); }

absl::Status CheckSigma(const std::string& pointer, const Eigen::Vector3d& sigma) {
  for (int i = 0; i < 3; ++i) {
    if (!(sigma[i] > 0) || !std::isfinite(sigma[i])) {
      return Bad(absl::StrCat(pointer, "/", i), "sigma must be a finite number > 0");
    }
  }
  return absl::OkStatus();
}

absl::Status CrossCheck(const Block& b) {
  std::map<std::string_view, std::size_t> sensor_index;
  for (std::size_t i = 0; i < b.sensors.size(); ++i) {
    const Sensor& s = b.sensors[i];
    auto [it, inserted] = sensor_index.emplace(s.id, i);
    if (!inserted) {
      return Bad(Ptr("sensors", i, "id"), absl::StrCat("duplicate sensor id '", s.id,
                                                       "' (also /sensors/", it->second, "/id)"));
    }
    if (s.width <= 0) return Bad(Ptr("sensors", i, "width"), "must be > 0");
    if (s.height <= 0) return Bad(Ptr("sensors", i, "height"), "must be > 0");
    const std::pair<const char*, double> intrinsics[] = {{"fx", s.fx}, {"fy", s.fy}, {"cx", s.cx},
                                                         {"cy", s.cy}, {"k1", s.k1}, {"k2", s.k2},
                                                         {"k3", s.k3}, {"p1", s.p1}, {"p2", s.p2}};
    for (const auto& [name, value] : intrinsics) {
      if (!std::isfinite(value)) return Bad(Ptr("sensors", i, name), "number is not finite");
    }
    if (!(s.fx > 0)) return Bad(Ptr("sensors", i, "fx"), "must be > 0");
    if (!(s.fy > 0)) return Bad(Ptr("sensors", i, "fy"), "must be > 0");
    if (s.mask) {
      if (absl::Status st = CheckPathField(Ptr("sensors", i, "mask"), *s.mask); !st.ok()) return st;
    }
  }

  std::map<std::string_view, std::size_t> image_index;
  for (std::size_t i = 0; i < b.images.size(); ++i) {
    const Image& im = b.images[i];
    if (absl::Status st = CheckPathField(Ptr("images", i, "file"), im.file); !st.ok()) return st;
    auto [it, inserted] = image_index.emplace(im.file, i);
    if (!inserted) {
      return Bad(Ptr("images", i, "file"), absl::StrCat("duplicate image file '", im.file,
                                                        "' (also /images/", it->second, "/file)"));
    }
    if (!sensor_index.count(im.sensor)) {
      return Bad(Ptr("images", i, "sensor"), absl::StrCat("unknown sensor '", im.sensor, "'"));
    }
    if (!Finite(im.center)) return Bad(Ptr("images", i, "center"), "number is not finite");
    if (absl::Status st = CheckSigma(Ptr("images", i, "center_sigma_m"), im.center_sigma_m);
        !st.ok()) {
      return st;
    }
    if (!(im.rotation_sigma_deg > 0) || !std::isfinite(im.rotation_sigma_deg)) {
      return Bad(Ptr("images", i, "rotation_sigma_deg"), "sigma must be a finite number > 0");
    }
    const Eigen::Matrix3d& r = im.world_from_cam;
    if (!r.allFinite()) return Bad(Ptr("images", i, "world_from_cam"), "number is not finite");
    double off = (r * r.transpose() - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
    if (off > kRotationTolerance) {
      return Bad(Ptr("images", i, "world_from_cam"),
                 absl::StrCat("not orthonormal (|R·Rᵀ − I| = ", off, ", tolerance ",
                              kRotationTolerance, ")"));
    }
    double det = r.determinant();
    if (std::abs(det - 1) > kRotationTolerance) {
      return Bad(Ptr("images", i, "world_from_cam"),
                 absl::StrCat("determinant is ", det, ", a rotation needs +1 (a reflection?)"));
    }
    if (im.mask) {
      if (absl::Status st = CheckPathField(Ptr("images", i, "mask"), *im.mask); !st.ok()) return st;
    }
    if (im.sha256 && !IsSha256Hex(*im.sha256)) {
      return Bad(Ptr("images", i, "sha256"), "must be 64 hex digits");
    }
  }

  std::set<std::string_view> gcp_ids;
  for (std::size_t g = 0; g < b.gcps.size(); ++g) {
    const Gcp& gcp = b.gcps[g];
    if (!gcp_ids.insert(gcp.id).second) {
      return Bad(Ptr("gcps", g, "id"), absl::StrCat("duplicate GCP id '", gcp.id, "'"));
    }
    if (!Finite(gcp.xyz)) return Bad(Ptr("gcps", g, "xyz"), "number is not finite");
    if (absl::Status st = CheckSigma(Ptr("gcps", g, "sigma_m"), gcp.sigma_m); !st.ok()) return st;
    std::set<std::string_view> observed;
    for (std::size_t o = 0; o < gcp.observations.size(); ++o) {
      const GcpObservation& obs = gcp.observations[o];
      std::string base = absl::StrCat(Ptr("gcps", g, "observations"), "/", o);
      auto im = image_index.find(obs.image);
      if (im == image_index.end()) {
        return Bad(base + "/image", absl::StrCat("unknown image '", obs.image, "'"));
      }
      if (!observed.insert(obs.image).second) {
        return Bad(base + "/image",
                   absl::StrCat("image '", obs.image, "' observes this GCP twice"));
      }
      const Sensor& s = b.sensors[sensor_index.at(b.images[im->second].sensor)];
      if (!std::isfinite(obs.u) || obs.u < 0 || obs.u > s.width) {
        return Bad(base + "/u", absl::StrCat("u = ", obs.u, " is outside the image (0..", s.width,
                                             " px of sensor '", s.id, "')"));
      }
      if (!std::isfinite(obs.v) || obs.v < 0 || obs.v > s.height) {
        return Bad(base + "/v", absl::StrCat("v = ", obs.v, " is outside the image (0..", s.height,
                                             " px of sensor '", s.id, "')"));
      }
    }
  }

  if (b.reference) {
    if (absl::Status st = CheckPathField("/reference/file", b.reference->file); !st.ok()) return st;
  }

  std::set<std::string_view> region_names;
  for (std::size_t r = 0; r < b.regions.size(); ++r) {
    const Region& region = b.regions[r];
    if (!region_names.insert(region.name).second) {
      return Bad(Ptr("regions", r, "name"), absl::StrCat("duplicate region '", region.name, "'"));
    }
    if (!Finite(region.min)) return Bad(Ptr("regions", r, "min"), "number is not finite");
    if (!Finite(region.max)) return Bad(Ptr("regions", r, "max"), "number is not finite");
    for (int a = 0; a < 3; ++a) {
      if (region.min[a] > region.max[a]) {
        return Bad(absl::StrCat(Ptr("regions", r, "min"), "/", a),
                   absl::StrCat("min ", region.min[a], " is above max ", region.max[a]));
      }
    }
  }
  return absl::OkStatus();
}

}  // namespace

Eigen::Matrix3d WorldFromCamFromOpk(double omega_deg, double phi_deg, double kappa_deg) {
  constexpr double kRad = M_PI / 180;
  Eigen::Matrix3d r = (Eigen::AngleAxisd(omega_deg * kRad, Eigen::Vector3d::UnitX()) *
                       Eigen::AngleAxisd(phi_deg * kRad, Eigen::Vector3d::UnitY()) *
                       Eigen::AngleAxisd(kappa_deg * kRad, Eigen::Vector3d::UnitZ()))
                          .toRotationMatrix();
  // PATB camera axes (y up, z backwards) to OpenCV's (y down, z forward).
  return r * Eigen::Vector3d(1, -1, -1).asDiagonal();
}

Eigen::Vector3d OpkFromWorldFromCam(const Eigen::Matrix3d& world_from_cam) {
  Eigen::Matrix3d r = world_from_cam * Eigen::Vector3d(1, -1, -1).asDiagonal();
  // r = Rx(ω)·Ry(φ)·Rz(κ): r(0,2) = sin φ, r(1,2) = −sin ω cos φ, r(2,2) = cos ω cos φ,
  // r(0,1) = −cos φ sin κ, r(0,0) = cos φ cos κ.
  constexpr double kDeg = 180 / M_PI;
  double phi = std::asin(std::clamp(r(0, 2), -1.0, 1.0));
  double omega = std::atan2(-r(1, 2), r(2, 2));
  double kappa = std::atan2(-r(0, 1), r(0, 0));
  if (std::abs(r(0, 2)) > 1 - 1e-12) {  // gimbal lock: only ω ± κ is defined; put it all in κ
    omega = 0;
    kappa = std::atan2(r(1, 0), r(1, 1));
  }
  return {omega * kDeg, phi * kDeg, kappa * kDeg};
}

std::string_view PlatformName(Platform platform) {
  switch (platform) {
    case Platform::kAerial:
      return "aerial";
    case Platform::kMms:
      return "mms";
    case Platform::kBackpack:
      return "backpack";
  }
  return "aerial";
}

std::optional<Platform> ParsePlatform(std::string_view name) {
  if (name == "aerial") return Platform::kAerial;
  if (name == "mms") return Platform::kMms;
  if (name == "backpack") return Platform::kBackpack;
  return std::nullopt;
}

std::string_view GcpRoleName(GcpRole role) { return role == GcpRole::kCheck ? "check" : "control"; }

absl::StatusOr<Block> ParseBlock(const json& j) {
  if (absl::Status s = CheckFinite(j, ""); !s.ok()) return s;
  if (absl::Status s = ValidateAgainstSchema("block", j); !s.ok()) {
    // A path that breaks the schema's pattern gets CheckRelativePath's sentence, which says why.
    std::string field = FieldOf(s);
    if (IsPathField(field)) {
      const json* value = nullptr;
      try {
        value = &j.at(json::json_pointer(field));
      } catch (const json::exception&) {
      }
      if (value && value->is_string()) {
        if (absl::Status p = CheckRelativePath(value->get_ref<const std::string&>()); !p.ok()) {
          return Bad(field, ToStd(p.message()));
        }
      }
    }
    return s;
  }
  const json& images = j.at("images");
  for (std::size_t i = 0; i < images.size(); ++i) {
    if (images[i].contains("world_from_cam") && images[i].contains("opk_deg")) {
      return Bad(Ptr("images", i, "opk_deg"), "give either world_from_cam or opk_deg, not both");
    }
  }
  Block b = Convert(j);
  if (absl::Status s = CrossCheck(b); !s.ok()) return s;
  return b;
}

absl::StatusOr<Block> ParseTruthCameras(const json& j) {
  if (!j.is_object()) return Bad("", "truth cameras must be a JSON object");
  auto format = j.find("format");
  if (format == j.end() || *format != kTruthCamerasFormat) {
    return Bad("/format", absl::StrCat("must be \"", ToAbsl(kTruthCamerasFormat), "\""));
  }
  // Same members as a block, so the block schema and checks apply once the two members that
  // differ are filled in; the pointers in errors stay those of the truth file.
  json as_block = j;
  as_block["format"] = std::string(kBlockFormat);
  if (!as_block.contains("name")) as_block["name"] = "truth";
  absl::StatusOr<Block> b = ParseBlock(as_block);
  if (!b.ok()) return b.status();
  b->format = std::string(kTruthCamerasFormat);
  if (!j.contains("name")) b->name.clear();
  return b;
}

absl::StatusOr<Block> ParseBlockText(std::string_view text) {
  absl::StatusOr<json> j = ParseJsonText(text);
  if (!j.ok()) return j.status();
  return ParseBlock(*j);
}

json ToJson(const Block& b) {
  json j = json::object();
  j["format"] = b.format;
  j["name"] = b.name;
  j["crs"] = b.crs;
  json sensors = json::array();
  for (const Sensor& s : b.sensors) {
    json js = {{"id", s.id},
               {"platform", PlatformName(s.platform)},
               {"rig", s.rig},
               {"width", s.width},
               {"height", s.height},
               {"fx", s.fx},
               {"fy", s.fy},
               {"cx", s.cx},
               {"cy", s.cy},
               {"k1", s.k1},
               {"k2", s.k2},
               {"k3", s.k3},
               {"p1", s.p1},
               {"p2", s.p2},
               {"mask", OptionalJson(s.mask)}};
    MergeExtra(js, s.extra);
    sensors.push_back(std::move(js));
  }
  j["sensors"] = std::move(sensors);
  json images = json::array();
  for (const Image& im : b.images) {
    json rows = json::array();
    for (int r = 0; r < 3; ++r) {
      rows.push_back(
          json::array({im.world_from_cam(r, 0), im.world_from_cam(r, 1), im.world_from_cam(r, 2)}));
    }
    json ji = {{"file", im.file},
               {"sensor", im.sensor},
               {"center", Vec3Json(im.center)},
               {"center_sigma_m", Vec3Json(im.center_sigma_m)},
               {"world_from_cam", std::move(rows)},
               {"rotation_sigma_deg", im.rotation_sigma_deg},
               {"mask", OptionalJson(im.mask)},
               {"sha256", OptionalJson(im.sha256)}};
    if (im.time) ji["time"] = *im.time;
    MergeExtra(ji, im.extra);
    images.push_back(std::move(ji));
  }
  j["images"] = std::move(images);
  json gcps = json::array();
  for (const Gcp& g : b.gcps) {
    json obs = json::array();
    for (const GcpObservation& o : g.observations) {
      obs.push_back({{"image", o.image}, {"u", o.u}, {"v", o.v}});
    }
    gcps.push_back({{"id", g.id},
                    {"role", GcpRoleName(g.role)},
                    {"xyz", Vec3Json(g.xyz)},
                    {"sigma_m", Vec3Json(g.sigma_m)},
                    {"observations", std::move(obs)}});
  }
  j["gcps"] = std::move(gcps);
  if (b.reference) j["reference"] = {{"file", b.reference->file}, {"kind", b.reference->kind}};
  json regions = json::array();
  for (const Region& r : b.regions) {
    regions.push_back({{"name", r.name}, {"min", Vec3Json(r.min)}, {"max", Vec3Json(r.max)}});
  }
  j["regions"] = std::move(regions);
  MergeExtra(j, b.extra);
  return j;
}

std::vector<std::string> BlockFiles(const Block& b) {
  std::vector<std::string> files;
  std::set<std::string> seen;
  auto add = [&](const std::string& f) {
    if (seen.insert(f).second) files.push_back(f);
  };
  for (const Image& im : b.images) add(im.file);
  for (const Sensor& s : b.sensors) {
    if (s.mask) add(*s.mask);
  }
  for (const Image& im : b.images) {
    if (im.mask) add(*im.mask);
  }
  if (b.reference) add(b.reference->file);
  return files;
}

const Sensor* FindSensor(const Block& b, std::string_view id) {
  for (const Sensor& s : b.sensors) {
    if (s.id == id) return &s;
  }
  return nullptr;
}

const Image* FindImage(const Block& b, std::string_view file) {
  for (const Image& im : b.images) {
    if (im.file == file) return &im;
  }
  return nullptr;
}

absl::Status CheckRelativePath(std::string_view path) {
  auto bad = [&](std::string_view why) {
    std::string shown(path.substr(0, 200));
    for (char& c : shown) {
      if (static_cast<unsigned char>(c) < 0x20) c = '?';
    }
    return absl::InvalidArgumentError(absl::StrCat("path '", shown, "' ", ToAbsl(why)));
  };
  if (path.empty()) return bad("is empty");
  if (path.size() > 1024) return bad("is longer than 1024 bytes");
  for (char c : path) {
    if (c == '\0') return bad("contains a NUL byte");
    if (c == '\\') return bad("contains a backslash (use '/')");
    if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f)
      return bad("contains a control character");
  }
  if (path.front() == '/') return bad("is absolute (must be relative to the block folder)");
  for (absl::string_view segment : absl::StrSplit(ToAbsl(path), '/')) {
    if (segment.empty()) return bad("has an empty segment ('//' or a trailing '/')");
    if (segment == "..") return bad("contains '..'");
    if (segment == ".") return bad("contains a '.' segment");
    if (segment.size() > 255) return bad("has a segment longer than 255 bytes");
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<Platform>> PlatformsOption(const nlohmann::json& job_options) {
  const std::vector<Platform> all = {Platform::kAerial, Platform::kMms, Platform::kBackpack};
  if (!job_options.is_object() || !job_options.contains("platforms")) return all;
  const json& value = job_options["platforms"];
  auto bad = [](const std::string& why) {
    return WithField(absl::InvalidArgumentError("/options/platforms: " + why),
                     "/options/platforms");
  };
  if (!value.is_array() || value.empty()) {
    return bad("expected a non-empty array of \"aerial\", \"mms\", \"backpack\"");
  }
  std::set<Platform> chosen;
  for (const json& item : value) {
    std::optional<Platform> platform =
        item.is_string() ? ParsePlatform(item.get<std::string>()) : std::nullopt;
    if (!platform) return bad("unknown platform " + item.dump() + " (aerial, mms or backpack)");
    if (!chosen.insert(*platform).second) return bad("platform " + item.dump() + " given twice");
  }
  return std::vector<Platform>(chosen.begin(), chosen.end());
}

absl::StatusOr<Block> RestrictToPlatforms(Block block, const std::vector<Platform>& platforms) {
  const std::set<Platform> keep(platforms.begin(), platforms.end());
  std::erase_if(block.sensors, [&](const Sensor& s) { return !keep.count(s.platform); });
  std::set<std::string> kept_sensors;
  for (const Sensor& s : block.sensors) kept_sensors.insert(s.id);
  std::erase_if(block.images, [&](const Image& i) { return !kept_sensors.count(i.sensor); });
  if (block.images.empty()) {
    std::string names;
    for (Platform p : platforms) names += (names.empty() ? "" : ", ") + std::string(PlatformName(p));
    return absl::FailedPreconditionError(
        absl::StrCat("the block has no image of the platforms chosen (", names,
                     "); option /options/platforms"));
  }
  std::set<std::string> kept_images;
  for (const Image& i : block.images) kept_images.insert(i.file);
  for (Gcp& gcp : block.gcps) {
    std::erase_if(gcp.observations,
                  [&](const GcpObservation& o) { return !kept_images.count(o.image); });
  }
  return block;
}

std::vector<Platform> BlockPlatforms(const Block& block) {
  std::set<Platform> seen;
  for (const Image& image : block.images) {
    if (const Sensor* sensor = FindSensor(block, image.sensor)) seen.insert(sensor->platform);
  }
  return std::vector<Platform>(seen.begin(), seen.end());
}

}  // namespace citymesh::api
