#include "worker/stages/job_options.h"

#include <gtest/gtest.h>

namespace citymesh::stages {
namespace {

TEST(JobOptionsReader, ReadsPresentMembersAndKeepsDefaults) {
  const nlohmann::json options = {{"features", {{"max_features", 4000}, {"root_sift", false}}},
                                  {"match", {{"ratio", 0.7}}}};
  int max_features = 8000, octaves = 3;
  bool root_sift = true;
  double ratio = 0.8;
  std::string name = "x";
  EXPECT_TRUE(JobOptionsReader(options, "features")
                  .Read("max_features", &max_features)
                  .Read("octave_layers", &octaves)
                  .Read("root_sift", &root_sift)
                  .Finish()
                  .ok());
  EXPECT_EQ(max_features, 4000);
  EXPECT_EQ(octaves, 3);
  EXPECT_FALSE(root_sift);
  EXPECT_TRUE(
      JobOptionsReader(options, "match").Read("ratio", &ratio).Read("n", &name).Finish().ok());
  EXPECT_EQ(ratio, 0.7);
  EXPECT_EQ(name, "x");
  // No member at all: everything stays default.
  EXPECT_TRUE(
      JobOptionsReader(nlohmann::json::object(), "sfm").Read("ratio", &ratio).Finish().ok());
}

TEST(JobOptionsReader, NamesTheFieldOfATypeErrorOrUnknownMember) {
  int max_features = 8000;
  absl::Status wrong_type = JobOptionsReader({{"features", {{"max_features", "many"}}}}, "features")
                                .Read("max_features", &max_features)
                                .Finish();
  EXPECT_EQ(wrong_type.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(wrong_type.message().find("/options/features/max_features"), std::string::npos)
      << wrong_type;
  EXPECT_EQ(max_features, 8000);

  absl::Status fraction = JobOptionsReader({{"features", {{"max_features", 1.5}}}}, "features")
                              .Read("max_features", &max_features)
                              .Finish();
  EXPECT_FALSE(fraction.ok());

  absl::Status typo = JobOptionsReader({{"features", {{"max_featurs", 10}}}}, "features")
                          .Read("max_features", &max_features)
                          .Finish();
  EXPECT_NE(typo.message().find("/options/features/max_featurs: unknown option"), std::string::npos)
      << typo;
  EXPECT_NE(typo.message().find("max_features"), std::string::npos);

  absl::Status not_object =
      JobOptionsReader({{"features", 3}}, "features").Read("max_features", &max_features).Finish();
  EXPECT_NE(not_object.message().find("/options/features: expected an object"), std::string::npos);
}

TEST(JobOptionsReader, ReadsSixtyFourBitIntegers) {
  int64_t points = 2'000'000;
  EXPECT_TRUE(JobOptionsReader({{"mesh", {{"max_tile_points", 5'000'000'000}}}}, "mesh")
                  .Read("max_tile_points", &points)
                  .Finish()
                  .ok());
  EXPECT_EQ(points, 5'000'000'000);
  for (const nlohmann::json& bad :
       {nlohmann::json(2.5), nlohmann::json("many"), nlohmann::json(18'446'744'073'709'551'615u)}) {
    int64_t kept = 7;
    EXPECT_FALSE(JobOptionsReader({{"mesh", {{"max_tile_points", bad}}}}, "mesh")
                     .Read("max_tile_points", &kept)
                     .Finish()
                     .ok())
        << bad;
    EXPECT_EQ(kept, 7);
  }
}

}  // namespace
}  // namespace citymesh::stages
