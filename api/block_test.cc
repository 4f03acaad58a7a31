#include "api/block.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/LU>
#include <cmath>
#include <functional>
#include <iostream>
#include <limits>

#include "api/problem.h"

namespace citymesh::api {
namespace {

using nlohmann::json;
using ::testing::HasSubstr;
using ::testing::StartsWith;

// DESIGN.md §4 canonical form, with a second sensor/image so cross-references have something
// to point at.
json CanonicalBlock() {
  return json::parse(R"({
    "format": "citymesh-block/1", "name": "kowloon-bay", "crs": "EPSG:2326",
    "sensors": [
      {"id": "uav-nadir", "platform": "aerial", "rig": "uav", "width": 8688, "height": 5792,
       "fx": 7000.0, "fy": 7000.0, "cx": 4344.0, "cy": 2896.0,
       "k1": 0.0, "k2": 0.0, "k3": 0.0, "p1": 0.0, "p2": 0.0, "mask": "masks/uav-nadir.png"},
      {"id": "mms-front", "platform": "mms", "rig": "car", "width": 2448, "height": 2048,
       "fx": 1800.5, "fy": 1801.25, "cx": 1224.0, "cy": 1024.0,
       "k1": -0.1, "k2": 0.01, "k3": 0.0, "p1": 0.0001, "p2": -0.0002, "mask": null}
    ],
    "images": [
      {"file": "images/uav/0001.jpg", "sensor": "uav-nadir", "time": "2016-11-07T02:31:05.120Z",
       "center": [839812.41, 819934.77, 231.20], "center_sigma_m": [0.05, 0.05, 0.08],
       "world_from_cam": [[1, 0, 0], [0, -1, 0], [0, 0, -1]], "rotation_sigma_deg": 0.01,
       "mask": null,
       "sha256": "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"},
      {"file": "images/mms/0001.jpg", "sensor": "mms-front", "time": "2016-11-07T03:00:00Z",
       "center": [839850.0, 819930.0, 3.2], "center_sigma_m": [0.1, 0.1, 0.2],
       "world_from_cam": [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], "rotation_sigma_deg": 0.5,
       "mask": "masks/mms/0001.png", "sha256": null, "x-exposure-ms": 2.5}
    ],
    "gcps": [{"id": "GCP01", "role": "control", "xyz": [839900.12, 819950.33, 5.21],
              "sigma_m": [0.01, 0.01, 0.01],
              "observations": [{"image": "images/uav/0001.jpg", "u": 1234.5, "v": 2345.6}]},
             {"id": "CHK01", "role": "check", "xyz": [839901.0, 819951.0, 5.0],
              "sigma_m": [0.02, 0.02, 0.03], "observations": []}],
    "reference": {"file": "reference/lidar.ply", "kind": "lidar"},
    "regions": [{"name": "alley", "min": [839850.0, 819900.0, 0.0],
                 "max": [839856.0, 819960.0, 30.0]}]
  })");
}

TEST(BlockTest, CanonicalBlockParses) {
  absl::StatusOr<Block> b = ParseBlock(CanonicalBlock());
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(b->name, "kowloon-bay");
  ASSERT_EQ(b->sensors.size(), 2u);
  EXPECT_EQ(b->sensors[1].platform, Platform::kMms);
  EXPECT_DOUBLE_EQ(b->sensors[1].k1, -0.1);
  EXPECT_EQ(b->sensors[0].mask, "masks/uav-nadir.png");
  EXPECT_FALSE(b->sensors[1].mask.has_value());
  ASSERT_EQ(b->images.size(), 2u);
  EXPECT_DOUBLE_EQ(b->images[0].center.x(), 839812.41);
  EXPECT_DOUBLE_EQ(b->images[0].world_from_cam(1, 1), -1);
  // Rows: the second image's camera z axis (third column) points along world +x.
  EXPECT_DOUBLE_EQ(b->images[1].world_from_cam(0, 2), 1);
  EXPECT_EQ(b->images[1].extra.at("x-exposure-ms"), 2.5);
  EXPECT_EQ(b->gcps[1].role, GcpRole::kCheck);
  ASSERT_TRUE(b->reference.has_value());
  EXPECT_EQ(b->regions[0].max.z(), 30.0);
}

TEST(BlockTest, CanonicalJsonRoundTrips) {
  json in = CanonicalBlock();
  absl::StatusOr<Block> b = ParseBlock(in);
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(ToJson(*b), in) << ToJson(*b).dump(1);
  absl::StatusOr<Block> again = ParseBlock(ToJson(*b));
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(*again, *b);
}

TEST(BlockTest, OptionalMembersTakeDefaults) {
  json j = CanonicalBlock();
  j.erase("gcps");
  j.erase("reference");
  j.erase("regions");
  for (const char* k : {"k1", "k2", "k3", "p1", "p2", "mask", "rig"}) j["sensors"][1].erase(k);
  j["images"][0].erase("time");
  j["images"][0].erase("sha256");
  absl::StatusOr<Block> b = ParseBlock(j);
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_TRUE(b->gcps.empty());
  EXPECT_FALSE(b->reference.has_value());
  EXPECT_EQ(b->sensors[1].k1, 0);
  EXPECT_EQ(b->sensors[1].rig, "");
  EXPECT_FALSE(b->images[0].time.has_value());
  EXPECT_FALSE(b->images[0].sha256.has_value());
  absl::StatusOr<Block> again = ParseBlock(ToJson(*b));
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(*again, *b);
}

TEST(BlockTest, UpperCaseSha256IsNormalised) {
  json j = CanonicalBlock();
  j["images"][0]["sha256"] = "E3B0C44298FC1C149AFBF4C8996FB92427AE41E4649B934CA495991B7852B855";
  absl::StatusOr<Block> b = ParseBlock(j);
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(*b->images[0].sha256,
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
}

TEST(BlockTest, NearlyOrthonormalRotationIsAccepted) {
  json j = CanonicalBlock();
  double a = 0.3;
  // Rounded to 7 digits, as survey software writes them.
  auto r7 = [](double x) { return std::round(x * 1e7) / 1e7; };
  j["images"][0]["world_from_cam"] = {
      {r7(std::cos(a)), r7(-std::sin(a)), 0}, {r7(std::sin(a)), r7(std::cos(a)), 0}, {0, 0, 1}};
  EXPECT_TRUE(ParseBlock(j).ok());
}

TEST(OpkTest, ZeroAnglesAreANadirImage) {
  // The canonical block's nadir image: camera x = world x, camera y (down in the image) =
  // world -y, viewing direction = world down.
  Eigen::Matrix3d nadir;
  nadir << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  EXPECT_TRUE(WorldFromCamFromOpk(0, 0, 0).isApprox(nadir));
  // Kappa turns the camera counter-clockwise seen from above: image right points to world +y.
  Eigen::Matrix3d k90 = WorldFromCamFromOpk(0, 0, 90);
  EXPECT_TRUE(k90.col(0).isApprox(Eigen::Vector3d(0, 1, 0)));
  EXPECT_TRUE(k90.col(2).isApprox(Eigen::Vector3d(0, 0, -1)));
  // Omega 90 about world x: the camera looks horizontally, along world +y.
  Eigen::Matrix3d w90 = WorldFromCamFromOpk(90, 0, 0);
  EXPECT_TRUE(w90.col(2).isApprox(Eigen::Vector3d(0, 1, 0), 1e-12));
}

TEST(OpkTest, RoundTrips) {
  const double angles[][3] = {
      {10, 20, 30}, {-45, 5, 170}, {179, -80, -179}, {0.5, 0, -90}, {30, 90, 40}};
  for (const auto& a : angles) {
    Eigen::Matrix3d r = WorldFromCamFromOpk(a[0], a[1], a[2]);
    EXPECT_NEAR((r * r.transpose() - Eigen::Matrix3d::Identity()).norm(), 0, 1e-12);
    EXPECT_NEAR(r.determinant(), 1, 1e-12);
    Eigen::Vector3d opk = OpkFromWorldFromCam(r);
    EXPECT_TRUE(WorldFromCamFromOpk(opk[0], opk[1], opk[2]).isApprox(r, 1e-9))
        << a[0] << " " << a[1] << " " << a[2] << " -> " << opk.transpose();
    if (std::abs(a[1]) < 89) {
      EXPECT_NEAR(opk[0], a[0], 1e-9);
      EXPECT_NEAR(opk[1], a[1], 1e-9);
      EXPECT_NEAR(opk[2], a[2], 1e-9);
    }
  }
}

TEST(OpkTest, BlockAcceptsOpkInsteadOfMatrix) {
  json j = CanonicalBlock();
  j["images"][1].erase("world_from_cam");
  j["images"][1]["opk_deg"] = {12.5, -3, 250};
  absl::StatusOr<Block> b = ParseBlock(j);
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_TRUE(b->images[1].world_from_cam.isApprox(WorldFromCamFromOpk(12.5, -3, 250)));
  // Converted at the edge: the canonical form carries the matrix only.
  json out = ToJson(*b);
  EXPECT_FALSE(out["images"][1].contains("opk_deg"));
  EXPECT_TRUE(out["images"][1].contains("world_from_cam"));

  j["images"][1]["world_from_cam"] = CanonicalBlock()["images"][1]["world_from_cam"];
  b = ParseBlock(j);
  ASSERT_FALSE(b.ok());
  EXPECT_EQ(FieldOf(b.status()), "/images/1/opk_deg");
  j["images"][1].erase("world_from_cam");
  j["images"][1].erase("opk_deg");
  b = ParseBlock(j);
  ASSERT_FALSE(b.ok());
  EXPECT_EQ(FieldOf(b.status()), "/images/1/world_from_cam") << b.status();
  j["images"][1]["opk_deg"] = {1, 2};
  EXPECT_EQ(FieldOf(ParseBlock(j).status()), "/images/1/opk_deg");
}

TEST(BlockTest, TruthCamerasUseTheSameParser) {
  json truth = CanonicalBlock();
  truth["format"] = "citymesh-truth-cameras/1";
  for (const char* k : {"name", "gcps", "reference", "regions"}) truth.erase(k);
  absl::StatusOr<Block> b = ParseTruthCameras(truth);
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(b->format, kTruthCamerasFormat);
  EXPECT_EQ(b->name, "");
  EXPECT_EQ(b->images.size(), 2u);
  truth["images"][1]["sensor"] = "nope";
  EXPECT_EQ(FieldOf(ParseTruthCameras(truth).status()), "/images/1/sensor");
  EXPECT_EQ(FieldOf(ParseTruthCameras(CanonicalBlock()).status()), "/format");
  // A truth file is not a block.
  truth["images"][1]["sensor"] = "mms-front";
  EXPECT_EQ(FieldOf(ParseBlock(truth).status()), "/format");
}

TEST(BlockTest, FilesListsEveryReferencedFileOnce) {
  json j = CanonicalBlock();
  j["images"][1]["mask"] = "masks/uav-nadir.png";  // shared with the sensor mask
  absl::StatusOr<Block> b = ParseBlock(j);
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_THAT(BlockFiles(*b), ::testing::ElementsAre("images/uav/0001.jpg", "images/mms/0001.jpg",
                                                     "masks/uav-nadir.png", "reference/lidar.ply"));
  EXPECT_EQ(FindSensor(*b, "mms-front"), &b->sensors[1]);
  EXPECT_EQ(FindSensor(*b, "nope"), nullptr);
  EXPECT_EQ(FindImage(*b, "images/mms/0001.jpg"), &b->images[1]);
}

TEST(BlockTest, DeepNestingIsRejectedNotACrash) {
  json j = CanonicalBlock();
  json deep = json::array();
  for (int i = 0; i < 100000; ++i) deep = json::array({std::move(deep)});
  j["images"][0]["x-deep"] = std::move(deep);
  absl::StatusOr<Block> b = ParseBlock(j);
  ASSERT_FALSE(b.ok());
  EXPECT_THAT(std::string(b.status().message()), HasSubstr("nested deeper"));
  EXPECT_THAT(FieldOf(b.status()), StartsWith("/images/0/x-deep/0/0/"));
}

TEST(BlockTest, MalformedTextNamesNoField) {
  absl::StatusOr<Block> b = ParseBlockText("{\"format\": ");
  ASSERT_FALSE(b.ok());
  EXPECT_EQ(b.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(b.status().message()), HasSubstr("malformed JSON"));
  EXPECT_EQ(FieldOf(b.status()), "");
  EXPECT_TRUE(ParseBlockText(CanonicalBlock().dump()).ok());
}

struct BadCase {
  const char* name;
  std::function<void(json&)> mutate;
  const char* field;
  const char* message;  // substring of the message after the pointer
};

class BadBlockTest : public ::testing::TestWithParam<BadCase> {};

TEST_P(BadBlockTest, NamesTheField) {
  const BadCase& c = GetParam();
  json j = CanonicalBlock();
  c.mutate(j);
  absl::StatusOr<Block> b = ParseBlock(j);
  ASSERT_FALSE(b.ok()) << c.name;
  EXPECT_EQ(b.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(FieldOf(b.status()), c.field) << b.status();
  std::string message(b.status().message());
  std::cout << "  " << c.name << " -> " << message << "\n";
  // The document itself has the empty pointer; its messages say "(document)" instead.
  EXPECT_THAT(message, StartsWith(*c.field ? std::string(c.field) + ": " : "(document): "));
  EXPECT_THAT(message, HasSubstr(c.message));
}

const double kNaN = std::numeric_limits<double>::quiet_NaN();
const double kInf = std::numeric_limits<double>::infinity();

INSTANTIATE_TEST_SUITE_P(
    Cases, BadBlockTest,
    ::testing::Values(
        BadCase{"unknown_sensor", [](json& j) { j["images"][1]["sensor"] = "mms-9"; },
                "/images/1/sensor", "unknown sensor 'mms-9'"},
        BadCase{"duplicate_image", [](json& j) { j["images"][1]["file"] = "images/uav/0001.jpg"; },
                "/images/1/file", "duplicate image file"},
        BadCase{"duplicate_sensor", [](json& j) { j["sensors"][1]["id"] = "uav-nadir"; },
                "/sensors/1/id", "duplicate sensor id 'uav-nadir'"},
        BadCase{"duplicate_gcp", [](json& j) { j["gcps"][1]["id"] = "GCP01"; }, "/gcps/1/id",
                "duplicate GCP id"},
        BadCase{"nan_center", [](json& j) { j["images"][0]["center"][1] = kNaN; },
                "/images/0/center/1", "not finite"},
        BadCase{"inf_fx", [](json& j) { j["sensors"][0]["fx"] = kInf; }, "/sensors/0/fx",
                "not finite"},
        BadCase{"string_for_number", [](json& j) { j["images"][0]["center"][0] = "839812.41"; },
                "/images/0/center/0", "got \"839812.41\""},
        BadCase{"scaled_rotation", [](json& j) { j["images"][0]["world_from_cam"][0][0] = 1.001; },
                "/images/0/world_from_cam", "not orthonormal"},
        BadCase{"reflection", [](json& j) { j["images"][0]["world_from_cam"][2][2] = 1; },
                "/images/0/world_from_cam", "determinant"},
        BadCase{"short_rotation", [](json& j) { j["images"][0]["world_from_cam"].erase(2); },
                "/images/0/world_from_cam", "no fewer than 3"},
        BadCase{"zero_sigma", [](json& j) { j["images"][0]["center_sigma_m"][2] = 0.0; },
                "/images/0/center_sigma_m/2", ""},
        BadCase{"negative_rotation_sigma",
                [](json& j) { j["images"][0]["rotation_sigma_deg"] = -1; },
                "/images/0/rotation_sigma_deg", ""},
        BadCase{"gcp_sigma_zero", [](json& j) { j["gcps"][0]["sigma_m"][0] = 0; },
                "/gcps/0/sigma_m/0", ""},
        BadCase{"gcp_unknown_image",
                [](json& j) { j["gcps"][0]["observations"][0]["image"] = "images/x.jpg"; },
                "/gcps/0/observations/0/image", "unknown image 'images/x.jpg'"},
        BadCase{"gcp_u_outside", [](json& j) { j["gcps"][0]["observations"][0]["u"] = 9000.0; },
                "/gcps/0/observations/0/u", "outside the image"},
        BadCase{"gcp_v_negative", [](json& j) { j["gcps"][0]["observations"][0]["v"] = -0.5; },
                "/gcps/0/observations/0/v", "outside the image"},
        BadCase{"width_zero", [](json& j) { j["sensors"][0]["width"] = 0; }, "/sensors/0/width",
                ""},
        BadCase{"height_fraction", [](json& j) { j["sensors"][0]["height"] = 10.5; },
                "/sensors/0/height", ""},
        BadCase{"absolute_path", [](json& j) { j["images"][0]["file"] = "/etc/passwd"; },
                "/images/0/file", "absolute"},
        BadCase{"dotdot_path", [](json& j) { j["images"][0]["file"] = "images/../../x.jpg"; },
                "/images/0/file", "'..'"},
        BadCase{"backslash_path", [](json& j) { j["images"][0]["file"] = "images\\0001.jpg"; },
                "/images/0/file", "backslash"},
        BadCase{"nul_path",
                [](json& j) { j["images"][0]["file"] = std::string("images/a\0b.jpg", 14); },
                "/images/0/file", "NUL"},
        BadCase{"empty_segment", [](json& j) { j["images"][0]["file"] = "images//0001.jpg"; },
                "/images/0/file", "empty segment"},
        BadCase{"leading_dot_slash", [](json& j) { j["images"][0]["file"] = "./images/a.jpg"; },
                "/images/0/file", "'.' segment"},
        BadCase{"manifest_name", [](json& j) { j["images"][0]["file"] = "block.json"; },
                "/images/0/file", "reserved"},
        BadCase{"sensor_mask_path", [](json& j) { j["sensors"][0]["mask"] = "../mask.png"; },
                "/sensors/0/mask", "'..'"},
        BadCase{"image_mask_path", [](json& j) { j["images"][1]["mask"] = "/tmp/m.png"; },
                "/images/1/mask", "absolute"},
        BadCase{"reference_path", [](json& j) { j["reference"]["file"] = "a/../../b.ply"; },
                "/reference/file", "'..'"},
        BadCase{"top_level_typo",
                [](json& j) {
                  j["regoins"] = j["regions"];
                  j.erase("regions");
                },
                "/regoins", "unknown property"},
        BadCase{"missing_crs", [](json& j) { j.erase("crs"); }, "/crs", "required"},
        BadCase{"bad_crs", [](json& j) { j["crs"] = "WGS84"; }, "/crs", ""},
        BadCase{"bad_format", [](json& j) { j["format"] = "citymesh-block/2"; }, "/format", ""},
        BadCase{"bad_platform", [](json& j) { j["sensors"][0]["platform"] = "drone"; },
                "/sensors/0/platform", ""},
        BadCase{"bad_role", [](json& j) { j["gcps"][0]["role"] = "tie"; }, "/gcps/0/role", ""},
        BadCase{"bad_time", [](json& j) { j["images"][0]["time"] = "yesterday"; }, "/images/0/time",
                ""},
        BadCase{"bad_sha256", [](json& j) { j["images"][0]["sha256"] = "abc"; }, "/images/0/sha256",
                ""},
        BadCase{"missing_image_sensor", [](json& j) { j["images"][0].erase("sensor"); },
                "/images/0/sensor", "required"},
        BadCase{"region_inverted", [](json& j) { j["regions"][0]["min"][0] = 839900.0; },
                "/regions/0/min/0", "above max"},
        BadCase{"duplicate_region", [](json& j) { j["regions"].push_back(j["regions"][0]); },
                "/regions/1/name", "duplicate region"},
        BadCase{"no_images", [](json& j) { j["images"] = json::array(); }, "/images", ""},
        BadCase{"not_an_object", [](json& j) { j = json::array(); }, "", ""}),
    [](const ::testing::TestParamInfo<BadCase>& info) { return std::string(info.param.name); });

TEST(CheckRelativePathTest, AcceptsOrdinaryPaths) {
  for (const char* p : {"a", "images/uav/0001.jpg", "a.b/c..d/.hidden", "x y/ü.png"}) {
    EXPECT_TRUE(CheckRelativePath(p).ok()) << p;
  }
}

TEST(CheckRelativePathTest, RejectsEscapesAndOddities) {
  const std::pair<std::string, const char*> cases[] = {
      {"", "empty"},
      {"/abs", "absolute"},
      {"..", "'..'"},
      {"a/../b", "'..'"},
      {"a/..", "'..'"},
      {"./a", "'.' segment"},
      {"a/./b", "'.' segment"},
      {"a//b", "empty segment"},
      {"a/", "empty segment"},
      {"a\\b", "backslash"},
      {std::string("a\0b", 3), "NUL"},
      {"a\nb", "control"},
      {std::string(1025, 'a'), "longer"},
      {std::string(256, 'a'), "segment longer"},
  };
  for (const auto& [path, why] : cases) {
    absl::Status s = CheckRelativePath(path);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << why;
    EXPECT_THAT(std::string(s.message()), HasSubstr(why));
  }
}

TEST(PlatformTest, NamesRoundTrip) {
  for (Platform p : {Platform::kAerial, Platform::kMms, Platform::kBackpack}) {
    EXPECT_EQ(ParsePlatform(PlatformName(p)), p);
  }
  EXPECT_FALSE(ParsePlatform("drone").has_value());
}

TEST(PlatformsOptionTest, AbsentMeansEveryPlatformAndBadValuesNameTheField) {
  EXPECT_EQ(PlatformsOption(json::object()).value(),
            (std::vector<Platform>{Platform::kAerial, Platform::kMms, Platform::kBackpack}));
  EXPECT_EQ(PlatformsOption(json{{"platforms", {"mms", "aerial"}}}).value(),
            (std::vector<Platform>{Platform::kAerial, Platform::kMms}));
  for (const json& bad : {json::array(), json{"aerial", "aerial"}, json{"satellite"}, json(3),
                          json{1}}) {
    absl::StatusOr<std::vector<Platform>> p = PlatformsOption(json{{"platforms", bad}});
    ASSERT_FALSE(p.ok()) << bad;
    EXPECT_EQ(p.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(FieldOf(p.status()), "/options/platforms") << p.status();
  }
}

TEST(RestrictToPlatformsTest, DropsImagesSensorsAndObservationsOfOtherPlatforms) {
  absl::StatusOr<Block> b = ParseBlock(CanonicalBlock());
  ASSERT_TRUE(b.ok()) << b.status();
  b->gcps[0].observations.push_back({.image = "images/mms/0001.jpg", .u = 10, .v = 20});
  EXPECT_EQ(BlockPlatforms(*b), (std::vector<Platform>{Platform::kAerial, Platform::kMms}));

  absl::StatusOr<Block> aerial = RestrictToPlatforms(*b, {Platform::kAerial});
  ASSERT_TRUE(aerial.ok()) << aerial.status();
  ASSERT_EQ(aerial->images.size(), 1u);
  EXPECT_EQ(aerial->images[0].file, "images/uav/0001.jpg");
  ASSERT_EQ(aerial->sensors.size(), 1u);
  EXPECT_EQ(aerial->sensors[0].id, "uav-nadir");
  ASSERT_EQ(aerial->gcps.size(), 2u);  // GCPs stay: check points are measured in every subset
  ASSERT_EQ(aerial->gcps[0].observations.size(), 1u);
  EXPECT_EQ(aerial->gcps[0].observations[0].image, "images/uav/0001.jpg");
  EXPECT_TRUE(aerial->reference.has_value());
  EXPECT_EQ(aerial->regions.size(), 1u);
  EXPECT_EQ(BlockPlatforms(*aerial), (std::vector<Platform>{Platform::kAerial}));

  absl::StatusOr<Block> both = RestrictToPlatforms(*b, {Platform::kAerial, Platform::kMms});
  ASSERT_TRUE(both.ok());
  EXPECT_EQ(*both, *b);

  absl::StatusOr<Block> none = RestrictToPlatforms(*b, {Platform::kBackpack});
  ASSERT_FALSE(none.ok());
  EXPECT_EQ(none.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(none.status().message(), HasSubstr("backpack"));
}

}  // namespace
}  // namespace citymesh::api
