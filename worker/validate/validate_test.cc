#include "worker/validate/validate.h"

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "api/problem.h"
#include "api/sha256.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace citymesh::validate {
namespace {
namespace fs = std::filesystem;
using ::testing::AllOf;
using ::testing::Contains;
using ::testing::Field;
using ::testing::HasSubstr;
using ::testing::StartsWith;

constexpr int kWidth = 64, kHeight = 48;

void WriteBytes(const fs::path& path, std::string_view bytes) {
  fs::create_directories(path.parent_path());
  std::ofstream(path, std::ios::binary)
      .write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

std::string ReadBytes(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

cv::Mat NoiseImage(int width, int height, int type) {
  cv::Mat image(height, width, type);
  cv::randu(image, cv::Scalar::all(0), cv::Scalar::all(255));
  return image;
}

void WriteImage(const fs::path& path, const cv::Mat& image) {
  fs::create_directories(path.parent_path());
  ASSERT_TRUE(cv::imwrite(path.string(), image)) << path;
}

nlohmann::json Pose(double x) {
  return {{"center", {x, 2.0, 30.0}},
          {"center_sigma_m", {0.05, 0.05, 0.1}},
          {"world_from_cam", {{1, 0, 0}, {0, -1, 0}, {0, 0, -1}}},
          {"rotation_sigma_deg", 0.1}};
}

// A small, valid block on disk: an aerial sensor with two JPEGs, an MMS sensor with a mask and
// two PNGs, GCPs and an ASCII PLY reference. Tests break one thing at a time.
class ValidateTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("citymesh_validate_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    nlohmann::json images = nlohmann::json::array();
    for (int i = 0; i < 2; ++i) {
      std::string file = "images/uav/000" + std::to_string(i) + ".jpg";
      WriteImage(dir_ / file, NoiseImage(kWidth, kHeight, CV_8UC3));
      nlohmann::json image = {{"file", file}, {"sensor", "uav-nadir"}};
      image.update(Pose(i));
      image["sha256"] = *api::Sha256File(dir_ / file);
      images.push_back(image);
    }
    for (int i = 0; i < 2; ++i) {
      std::string file = "images/mms/000" + std::to_string(i) + ".png";
      WriteImage(dir_ / file, NoiseImage(kWidth, kHeight, CV_8UC3));
      nlohmann::json image = {{"file", file}, {"sensor", "mms-front"}};
      image.update(Pose(10 + i));
      images.push_back(image);
    }
    WriteImage(dir_ / "masks/mms-front.png", cv::Mat(kHeight, kWidth, CV_8UC1, cv::Scalar(255)));
    WriteBytes(dir_ / "reference/lidar.ply",
               "ply\nformat ascii 1.0\ncomment test\nelement vertex 2\nproperty double x\n"
               "property double y\nproperty double z\nend_header\n0 0 0\n1 1 1\n");
    auto sensor = [](std::string id, std::string platform) {
      return nlohmann::json{{"id", id},           {"platform", platform}, {"width", kWidth},
                            {"height", kHeight},  {"fx", 50.0},           {"fy", 50.0},
                            {"cx", kWidth / 2.0}, {"cy", kHeight / 2.0}};
    };
    nlohmann::json mms = sensor("mms-front", "mms");
    mms["mask"] = "masks/mms-front.png";
    block_ = {
        {"format", "citymesh-block/1"},
        {"name", "unit"},
        {"crs", "LOCAL"},
        {"sensors", {sensor("uav-nadir", "aerial"), mms}},
        {"images", images},
        {"gcps",
         {{{"id", "G1"},
           {"role", "control"},
           {"xyz", {1.0, 2.0, 0.0}},
           {"sigma_m", {0.01, 0.01, 0.01}},
           {"observations",
            {{{"image", "images/uav/0000.jpg"}, {"u", 10.5}, {"v", 20.0}},
             {{"image", "images/mms/0001.png"}, {"u", 63.0}, {"v", 47.5}}}}},
          {{"id", "C1"},
           {"role", "check"},
           {"xyz", {3.0, 2.0, 0.0}},
           {"sigma_m", {0.01, 0.01, 0.01}},
           {"observations", {{{"image", "images/uav/0001.jpg"}, {"u", 1.0}, {"v", 1.0}}}}}}},
        {"reference", {{"file", "reference/lidar.ply"}, {"kind", "lidar"}}},
    };
  }
  void TearDown() override { fs::remove_all(dir_); }

  ValidateSummary Inspect() {
    WriteBytes(dir_ / "block.json", block_.dump(2));
    return InspectBlock(options_, {.dataset_dir = dir_}, progress_);
  }

  fs::path dir_;
  nlohmann::json block_;
  ValidateOptions options_;
  RecordingProgress progress_;
};

MATCHER_P2(IssueIs, field, message_part, "") {
  return arg.field == field && arg.message.find(message_part) != std::string::npos;
}

TEST_F(ValidateTest, GoodBlockPassesWithCounts) {
  ValidateSummary summary = Inspect();
  EXPECT_TRUE(summary.ok()) << summary.ToJson().dump(2);
  EXPECT_EQ(summary.images, 4);
  EXPECT_EQ(summary.images_per_platform.at("aerial"), 2);
  EXPECT_EQ(summary.images_per_platform.at("mms"), 2);
  EXPECT_EQ(summary.images_per_sensor.at("mms-front"), 2);
  EXPECT_EQ(summary.masks, 1);
  EXPECT_EQ(summary.control_gcps, 1);
  EXPECT_EQ(summary.check_gcps, 1);
  EXPECT_EQ(summary.gcp_observations, 3);
  ASSERT_TRUE(summary.reference.has_value());
  EXPECT_EQ(summary.reference->points, 2);
  EXPECT_EQ(summary.reference->format, "ply ascii");
  EXPECT_EQ(summary.warning_count, 0);
  nlohmann::json json = summary.ToJson();
  EXPECT_EQ(json["ok"], true);
  EXPECT_EQ(json["images_per_platform"]["aerial"], 2);
  EXPECT_EQ(json["gcps"]["control"], 1);
  // Progress once per image, then done.
  auto entries = progress_.entries();
  EXPECT_GE(entries.size(), 5u);
  EXPECT_THAT(entries, Contains(Field(&RecordingProgress::Entry::message,
                                      HasSubstr("image 3/4: images/mms/0000.png"))));
  EXPECT_DOUBLE_EQ(entries.back().fraction, 1.0);
  EXPECT_TRUE(RunValidate(options_, {.dataset_dir = dir_}, progress_).ok());
}

TEST_F(ValidateTest, WrongImageSizeNamesFileAndSensor) {
  WriteImage(dir_ / "images/mms/0000.png", NoiseImage(kWidth, kHeight + 1, CV_8UC3));
  ValidateSummary summary = Inspect();
  EXPECT_EQ(summary.error_count, 1);
  EXPECT_THAT(summary.errors, Contains(IssueIs("images/mms/0000.png",
                                               "is 64x49 pixels but sensor 'mms-front' is 64x48")));
  absl::Status status = StatusOfSummary(summary);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(status.message()), StartsWith("images/mms/0000.png: "));
  EXPECT_EQ(api::FieldOf(status), "images/mms/0000.png");
}

TEST_F(ValidateTest, ManyImagesAreCheckedInParallelAndReportedInManifestOrder) {
  nlohmann::json image = block_["images"][2];
  for (int i = 0; i < 40; ++i) {
    std::string file = "images/many/" + std::to_string(i) + ".png";
    cv::Mat pixels = NoiseImage(kWidth, (i == 7 || i == 30) ? kHeight - 1 : kHeight, CV_8UC3);
    WriteImage(dir_ / file, pixels);
    image["file"] = file;
    block_["images"].push_back(image);
  }
  ValidateSummary summary = Inspect();
  ASSERT_EQ(summary.error_count, 2);
  EXPECT_EQ(summary.errors[0].field, "images/many/7.png");
  EXPECT_EQ(summary.errors[1].field, "images/many/30.png");
  EXPECT_EQ(summary.images_per_sensor.at("mms-front"), 42);
  // One report per image, fractions never going back.
  auto entries = progress_.entries();
  EXPECT_GE(entries.size(), 44u);
  for (size_t i = 1; i < entries.size(); ++i) {
    EXPECT_GE(entries[i].fraction, entries[i - 1].fraction) << i;
  }
}

TEST_F(ValidateTest, UndecodableAndTruncatedImages) {
  WriteBytes(dir_ / "images/mms/0001.png", "this is not a PNG at all");
  std::string jpeg = ReadBytes(dir_ / "images/uav/0001.jpg");
  WriteBytes(dir_ / "images/uav/0001.jpg", jpeg.substr(0, jpeg.size() / 2));
  block_["images"][1].erase("sha256");  // the truncation, not the hash, is under test
  ValidateSummary summary = Inspect();
  EXPECT_EQ(summary.error_count, 2) << summary.ToJson().dump(2);
  EXPECT_THAT(summary.errors, Contains(IssueIs("images/mms/0001.png", "not a decodable image")));
  EXPECT_THAT(summary.errors, Contains(IssueIs("images/uav/0001.jpg", "images/uav/0001.jpg: ")));
}

TEST_F(ValidateTest, MissingFilesAreErrors) {
  fs::remove(dir_ / "images/uav/0000.jpg");
  fs::remove(dir_ / "masks/mms-front.png");
  fs::remove(dir_ / "reference/lidar.ply");
  ValidateSummary summary = Inspect();
  EXPECT_EQ(summary.error_count, 3);
  EXPECT_THAT(summary.errors, Contains(IssueIs("images/uav/0000.jpg", "missing from the dataset")));
  EXPECT_THAT(summary.errors, Contains(IssueIs("masks/mms-front.png", "missing")));
  EXPECT_THAT(summary.errors, Contains(IssueIs("reference/lidar.ply", "missing")));
  EXPECT_THAT(std::string(StatusOfSummary(summary).message()), HasSubstr("and 2 more errors"));
}

TEST_F(ValidateTest, WrongSha256) {
  block_["images"][0]["sha256"] = std::string(64, 'a');
  ValidateSummary summary = Inspect();
  EXPECT_EQ(summary.error_count, 1);
  EXPECT_THAT(summary.errors,
              Contains(IssueIs("images/uav/0000.jpg", "differs from the manifest's aaaa")));
  options_.verify_sha256 = false;
  EXPECT_TRUE(Inspect().ok());
}

TEST_F(ValidateTest, MaskMustBeSingleChannelWithSensorSize) {
  WriteImage(dir_ / "masks/mms-front.png", NoiseImage(kWidth, kHeight, CV_8UC3));
  ValidateSummary summary = Inspect();
  EXPECT_THAT(summary.errors, Contains(IssueIs("masks/mms-front.png", "has 3 channels")));
  WriteImage(dir_ / "masks/mms-front.png", cv::Mat(kHeight / 2, kWidth, CV_8UC1, cv::Scalar(255)));
  summary = Inspect();
  EXPECT_THAT(summary.errors, Contains(IssueIs("masks/mms-front.png", "is 64x24 pixels")));
}

TEST_F(ValidateTest, PerImageMaskIsCheckedAgainstItsSensor) {
  WriteImage(dir_ / "masks/uav-0.png", cv::Mat(10, 10, CV_8UC1, cv::Scalar(255)));
  block_["images"][0]["mask"] = "masks/uav-0.png";
  ValidateSummary summary = Inspect();
  EXPECT_EQ(summary.masks, 2);
  EXPECT_THAT(summary.errors,
              Contains(IssueIs("masks/uav-0.png", "is 10x10 pixels but sensor 'uav-nadir'")));
}

TEST_F(ValidateTest, ObservationOutsideTheImage) {
  block_["gcps"][0]["observations"][0]["u"] = 64.5;
  ValidateSummary summary = Inspect();
  ASSERT_FALSE(summary.ok());
  // ParseBlock may already reject it (field /gcps/0/observations/0/...); either way it names it.
  EXPECT_THAT(summary.errors.front().field, StartsWith("/gcps/0/observations/0"));
}

TEST_F(ValidateTest, ObservationOfUnknownImageIsRejectedByTheManifestCheck) {
  block_["gcps"][0]["observations"][0]["image"] = "images/uav/9999.jpg";
  ValidateSummary summary = Inspect();
  ASSERT_EQ(summary.error_count, 1);
  EXPECT_THAT(summary.errors.front().field, StartsWith("/gcps/0/observations/0"));
}

TEST_F(ValidateTest, ControlGcpWithOneObservationIsAWarning) {
  block_["gcps"][0]["observations"].erase(1);
  ValidateSummary summary = Inspect();
  EXPECT_TRUE(summary.ok());
  EXPECT_THAT(summary.warnings, Contains(IssueIs("/gcps/0", "control GCP 'G1' has 1 observation")));
  // A check point with one observation is fine.
  EXPECT_EQ(summary.warning_count, 1);
}

TEST_F(ValidateTest, UnobservedGcpIsAWarning) {
  block_["gcps"][1]["observations"] = nlohmann::json::array();
  block_["gcps"][0].erase("observations");
  ValidateSummary summary = Inspect();
  EXPECT_TRUE(summary.ok()) << summary.ToJson().dump(2);
  EXPECT_THAT(summary.warnings,
              Contains(IssueIs("/gcps/1", "check GCP 'C1' is not observed in any image")));
  EXPECT_THAT(summary.warnings,
              Contains(IssueIs("/gcps/0", "control GCP 'G1' is not observed in any image")));
  EXPECT_EQ(summary.warning_count, 2);
}

TEST_F(ValidateTest, ManifestErrorsComeFromParseBlockWithTheirPointer) {
  block_["images"][2]["sensor"] = "mms-9";
  ValidateSummary summary = Inspect();
  ASSERT_EQ(summary.error_count, 1);
  EXPECT_EQ(summary.errors.front().field, "/images/2/sensor");
  EXPECT_THAT(summary.errors.front().message, StartsWith("/images/2/sensor"));
}

TEST_F(ValidateTest, MalformedOrMissingManifest) {
  WriteBytes(dir_ / "block.json", "{not json");
  ValidateSummary summary = InspectBlock(options_, {.dataset_dir = dir_}, progress_);
  ASSERT_EQ(summary.error_count, 1);
  EXPECT_THAT(summary.errors.front().message, StartsWith("block.json: "));
  fs::remove(dir_ / "block.json");
  summary = InspectBlock(options_, {.dataset_dir = dir_}, progress_);
  EXPECT_THAT(summary.errors, Contains(IssueIs("block.json", "missing")));
}

TEST_F(ValidateTest, SensorWithoutImagesIsAWarning) {
  nlohmann::json extra = block_["sensors"][0];
  extra["id"] = "spare";
  block_["sensors"].push_back(extra);
  ValidateSummary summary = Inspect();
  EXPECT_TRUE(summary.ok());
  EXPECT_THAT(summary.warnings, Contains(IssueIs("/sensors/2", "sensor 'spare' has no images")));
}

TEST_F(ValidateTest, BrokenReferenceCloud) {
  WriteBytes(dir_ / "reference/lidar.ply", "ply\nformat ascii 1.0\nelement vertex 0\nend_header\n");
  EXPECT_THAT(Inspect().errors, Contains(IssueIs("reference/lidar.ply", "no points")));
  WriteBytes(dir_ / "reference/lidar.ply", "PK\x03\x04 zip file");
  EXPECT_THAT(Inspect().errors, Contains(IssueIs("reference/lidar.ply", "not a PLY file")));
}

TEST(ReadPlyHeader, BinaryBodyLengthIsChecked) {
  fs::path path = fs::temp_directory_path() / ("citymesh_ply_" + std::to_string(::getpid()));
  std::string header =
      "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty double x\n"
      "property double y\nproperty double z\nproperty uchar platform\nend_header\n";
  WriteBytes(path, header + std::string(3 * 25, '\0'));
  absl::StatusOr<ReferenceSummary> ok = ReadPlyHeader(path, "ref.ply");
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ(ok->points, 3);
  WriteBytes(path, header + std::string(2 * 25, '\0'));
  EXPECT_THAT(std::string(ReadPlyHeader(path, "ref.ply").status().message()),
              AllOf(StartsWith("ref.ply: "), HasSubstr("truncated")));
  fs::remove(path);
}

TEST(ReadLasHeader, ReadsSignatureAndPointCount) {
  fs::path path = fs::temp_directory_path() / ("citymesh_las_" + std::to_string(::getpid()));
  std::string header(227, '\0');
  header.replace(0, 4, "LASF");
  header[24] = 1;
  header[25] = 2;
  header[107] = 5;  // 5 points, little-endian uint32
  WriteBytes(path, header);
  absl::StatusOr<ReferenceSummary> las = ReadLasHeader(path, "ref.las");
  ASSERT_TRUE(las.ok()) << las.status();
  EXPECT_EQ(las->format, "las 1.2");
  EXPECT_EQ(las->points, 5);
  WriteBytes(path, "LASX");
  EXPECT_FALSE(ReadLasHeader(path, "ref.las").ok());
  fs::remove(path);
}

TEST(ValidateOptions, CheckNamesTheField) {
  ValidateOptions options;
  EXPECT_TRUE(options.Check().ok());
  options.max_listed_issues = 0;
  EXPECT_THAT(std::string(options.Check().message()), HasSubstr("max_listed_issues"));
}

}  // namespace
}  // namespace citymesh::validate
