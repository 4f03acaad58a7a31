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

}  // namespace
}  // namespace citymesh::stages
