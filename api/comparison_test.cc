#include "api/comparison.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "api/problem.h"
#include "api/schemas.h"

namespace citymesh::api {
namespace {

using nlohmann::json;
using ::testing::HasSubstr;

json Stats(double mean_m, int64_t count = 100) {
  return {{"count", count},           {"mean_m", mean_m},
          {"median_m", mean_m * 0.9}, {"rmse_m", mean_m * 1.2},
          {"p90_m", mean_m * 2},      {"histogram_max_m", 1.0},
          {"histogram", {count / 2, count / 4, count / 4}}};
}

// A report as the evaluate stage writes it, reduced to what the schema requires.
json Report(const std::vector<std::string>& platforms,
            const std::vector<std::pair<std::string, double>>& region_means, double overall_m) {
  json images = json::object();
  for (const std::string& p : platforms) images[p] = {{"total", 10}, {"registered", 9}};
  json regions = json::array();
  for (const auto& [name, mean] : region_means) {
    regions.push_back({{"name", name}, {"cmd", Stats(mean)}});
  }
  return {{"format", "citymesh-report/1"},
          {"block", "kowloon-bay-tiny"},
          {"platforms", platforms},
          {"sfm",
           {{"images", images},
            {"reprojection_rmse_px", 0.5},
            {"check_points", {{"count", 2}, {"rmse_m", 0.04}}}}},
          {"mesh", {{"faces", 1000}, {"regions", regions}, {"overall", Stats(overall_m, 300)}}},
          {"stages", json::array()}};
}

TEST(CompareReportsTest, TableFollowsTheColumnsAndNamesTheTrend) {
  std::vector<ComparedReport> reports = {
      {.job = "job-a", .report = Report({"aerial"}, {{"alley", 0.8}, {"facade", 0.5}}, 0.6)},
      {.job = "job-am",
       .report = Report({"aerial", "mms"}, {{"alley", 0.4}, {"facade", 0.2}}, 0.3)},
      {.job = "job-amb",
       .report = Report({"aerial", "mms", "backpack"},
                        {{"alley", 0.05}, {"facade", 0.3}, {"roof", 0.1}}, 0.1)}};
  absl::StatusOr<json> c = CompareReports(reports);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_TRUE(ValidateAgainstSchema("comparison", *c).ok());
  EXPECT_EQ((*c)["block"], "kowloon-bay-tiny");
  ASSERT_EQ((*c)["columns"].size(), 3u);
  EXPECT_EQ((*c)["columns"][0]["label"], "aerial");
  EXPECT_EQ((*c)["columns"][2]["label"], "aerial + mms + backpack");
  EXPECT_EQ((*c)["columns"][1]["job"], "job-am");
  EXPECT_DOUBLE_EQ((*c)["columns"][1]["check_points_rmse_m"].get<double>(), 0.04);

  ASSERT_EQ((*c)["regions"].size(), 3u);  // alley, facade (first report), roof (third only)
  const json& alley = (*c)["regions"][0];
  EXPECT_EQ(alley["name"], "alley");
  EXPECT_DOUBLE_EQ(alley["cells"][1]["mean_m"].get<double>(), 0.4);
  EXPECT_EQ(alley["trend"], "falls");
  EXPECT_EQ(alley["best_column"], 2);
  EXPECT_NEAR(alley["change_m"].get<double>(), 0.05 - 0.8, 1e-12);
  const json& facade = (*c)["regions"][1];
  EXPECT_EQ(facade["trend"], "mixed");
  EXPECT_EQ(facade["best_column"], 1);
  const json& roof = (*c)["regions"][2];
  EXPECT_TRUE(roof["cells"][0].is_null());
  EXPECT_TRUE(roof["cells"][1].is_null());
  EXPECT_EQ(roof["trend"], "n/a");
  EXPECT_EQ(roof["best_column"], 2);
  EXPECT_EQ((*c)["overall"]["trend"], "falls");
  EXPECT_DOUBLE_EQ((*c)["overall"]["cells"][0]["mean_m"].get<double>(), 0.6);

  const std::string html = ComparisonHtml(*c);
  EXPECT_THAT(html, HasSubstr("<svg"));
  EXPECT_THAT(html, HasSubstr("aerial + mms + backpack"));
  EXPECT_THAT(html, HasSubstr("0.050"));  // the alley cell of the last column
  EXPECT_THAT(html, HasSubstr("<polyline"));
  EXPECT_EQ(html.find("<script"), std::string::npos);
  EXPECT_EQ(html.find("http://"), html.find("http://www.w3.org/2000/svg"));  // nothing fetched
}

TEST(CompareReportsTest, OlderReportsWithoutPlatformsAreLabelledFromTheirImages) {
  json old = Report({"aerial", "mms"}, {{"alley", 0.3}}, 0.3);
  old.erase("platforms");
  absl::StatusOr<json> c = CompareReports(
      {{.job = "a", .report = Report({"aerial"}, {{"alley", 0.3}}, 0.3)}, {.job = "b", .report = old}});
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ((*c)["columns"][1]["label"], "aerial + mms");
  EXPECT_EQ((*c)["regions"][0]["trend"], "flat");
}

TEST(CompareReportsTest, RejectsWhatCannotBeComparedNamingTheColumn) {
  const json good = Report({"aerial"}, {{"alley", 0.3}}, 0.3);
  absl::StatusOr<json> one = CompareReports({{.job = "a", .report = good}});
  ASSERT_FALSE(one.ok());
  EXPECT_EQ(FieldOf(one.status()), "/jobs");

  json other_block = good;
  other_block["block"] = "somewhere-else";
  absl::StatusOr<json> mixed =
      CompareReports({{.job = "a", .report = good}, {.job = "b", .report = other_block}});
  ASSERT_FALSE(mixed.ok());
  EXPECT_EQ(FieldOf(mixed.status()), "/jobs/1");
  EXPECT_THAT(mixed.status().message(), HasSubstr("somewhere-else"));

  json no_reference = good;
  no_reference["mesh"].erase("overall");
  absl::StatusOr<json> no_cmd =
      CompareReports({{.job = "a", .report = no_reference}, {.job = "b", .report = good}});
  ASSERT_FALSE(no_cmd.ok());
  EXPECT_EQ(FieldOf(no_cmd.status()), "/jobs/0");
  EXPECT_THAT(no_cmd.status().message(), HasSubstr("reference cloud"));

  absl::StatusOr<json> broken = CompareReports(
      {{.job = "a", .report = good}, {.job = "b", .report = json{{"format", "nonsense"}}}});
  ASSERT_FALSE(broken.ok());
  EXPECT_EQ(FieldOf(broken.status()), "/jobs/1");
}

}  // namespace
}  // namespace citymesh::api
