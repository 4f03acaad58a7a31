#include "api/schemas.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <thread>

#include "api/problem.h"

namespace citymesh::api {
namespace {

using nlohmann::json;
using ::testing::HasSubstr;
using ::testing::StartsWith;

TEST(SchemasTest, AllSchemasAreEmbeddedDraft07) {
  EXPECT_THAT(SchemaNames(), ::testing::UnorderedElementsAre("block", "comparison", "job_request", "job_status",
                                                             "problem", "report"));
  for (std::string_view name : SchemaNames()) {
    json schema = json::parse(SchemaText(name));
    EXPECT_EQ(schema["$schema"], "http://json-schema.org/draft-07/schema#") << name;
  }
  EXPECT_EQ(SchemaText("nope"), "");
  EXPECT_EQ(ValidateAgainstSchema("nope", json::object()).code(), absl::StatusCode::kNotFound);
}

TEST(SchemasTest, JobRequest) {
  EXPECT_TRUE(ValidateAgainstSchema("job_request", {{"dataset", "ds1"}}).ok());
  json full = json::parse(R"({"dataset": "ds1", "options": {"platforms": ["aerial", "mms"],
      "stages": ["validate"], "testing": {"seconds": 0.5, "fail": false, "tasks": 3},
      "future_option": 1}})");
  EXPECT_TRUE(ValidateAgainstSchema("job_request", full).ok());
  absl::Status s = ValidateAgainstSchema(
      "job_request", json::parse(R"({"dataset": "d", "options": {"platforms": ["drone"]}})"));
  EXPECT_EQ(FieldOf(s), "/options/platforms/0");
  s = ValidateAgainstSchema("job_request", json::parse(R"({"options": {}})"));
  EXPECT_EQ(FieldOf(s), "/dataset");
  EXPECT_THAT(std::string(s.message()), StartsWith("/dataset: required"));
  s = ValidateAgainstSchema("job_request", json::parse(R"({"dataset": "d", "datset": "d"})"));
  EXPECT_EQ(FieldOf(s), "/datset");
  s = ValidateAgainstSchema(
      "job_request", json::parse(R"({"dataset": "d", "options": {"testing": {"tasks": 0}}})"));
  EXPECT_EQ(FieldOf(s), "/options/testing/tasks");
}

TEST(SchemasTest, JobStatus) {
  json status = json::parse(R"({
    "jobID": "j1", "processID": "reconstruct", "dataset": "ds1", "type": "process",
    "status": "running", "progress": 42.5, "message": "dense 3/10",
    "created": "2026-12-13T03:00:00Z", "started": "2026-12-13T03:00:01.5Z", "finished": null,
    "updated": "2026-12-13T03:01:00+00:00",
    "stages": [{"name": "validate", "status": "successful", "progress": 100, "tasks": 1,
                "tasks_done": 1, "attempts": 1, "message": null}],
    "links": [{"href": "/jobs/j1", "rel": "self", "type": "application/json"}]})");
  EXPECT_TRUE(ValidateAgainstSchema("job_status", status).ok())
      << ValidateAgainstSchema("job_status", status);
  json bad = status;
  bad["stages"][0]["status"] = "done";
  EXPECT_EQ(FieldOf(ValidateAgainstSchema("job_status", bad)), "/stages/0/status");
  bad = status;
  bad["progress"] = 101;
  EXPECT_EQ(FieldOf(ValidateAgainstSchema("job_status", bad)), "/progress");
  bad = status;
  bad["created"] = "yesterday";
  EXPECT_EQ(FieldOf(ValidateAgainstSchema("job_status", bad)), "/created");
}

// valijson applies "format" to any value and aborts on an array or a boolean; the schemas are
// loaded with every format guarded, so such a value is a 400 naming the field, not a crash
// (found by the block fuzzer: {"time": [1]} in a manifest killed the server).
TEST(SchemasTest, FormatOnANonStringIsAnErrorNotACrash) {
  json status = json::parse(R"({
    "jobID": "j1", "processID": "reconstruct", "dataset": "ds1", "type": "process",
    "status": "running", "progress": 1, "message": "", "created": "2026-12-13T03:00:00Z",
    "started": null, "finished": null, "updated": "2026-12-13T03:01:00Z",
    "stages": [], "links": []})");
  ASSERT_TRUE(ValidateAgainstSchema("job_status", status).ok())
      << ValidateAgainstSchema("job_status", status);
  for (const json& value : {json::array({1}), json(true), json::object(), json(7)}) {
    json bad = status;
    bad["started"] = value;
    absl::Status refused = ValidateAgainstSchema("job_status", bad);
    EXPECT_FALSE(refused.ok()) << value;
    EXPECT_EQ(FieldOf(refused), "/started") << value << ": " << refused;
  }
  // The format itself still applies to strings.
  json bad = status;
  bad["started"] = "tomorrow";
  absl::Status refused = ValidateAgainstSchema("job_status", bad);
  EXPECT_EQ(FieldOf(refused), "/started");
  EXPECT_THAT(refused.message(), HasSubstr("date-time"));
}

TEST(SchemasTest, Problem) {
  EXPECT_TRUE(
      ValidateAgainstSchema("problem", json::parse(R"({"type": "urn:citymesh:problem:not-found",
                      "title": "Not found", "status": 404, "detail": "x", "field": null})"))
          .ok());
  EXPECT_EQ(FieldOf(ValidateAgainstSchema(
                "problem", json::parse(R"({"type": "about:blank", "title": "t", "status": 404})"))),
            "/type");
  EXPECT_EQ(FieldOf(ValidateAgainstSchema(
                "problem", json::parse(R"({"type": "urn:citymesh:problem:x", "title": "t",
                    "status": 200})"))),
            "/status");
}

TEST(SchemasTest, ReportWithIssue8Keys) {
  json report = json::parse(R"({
    "format": "citymesh-report/1",
    "sfm": {"images": {"aerial": {"total": 10, "registered": 10},
                       "mms": {"total": 5, "registered": 4}},
            "reprojection_rmse_px": 0.61, "check_points": {"count": 3, "rmse_m": 0.021},
            "truth": {"backpack": {"center_rmse_m": 0.03, "rotation_rmse_deg": 0.05}}},
    "mesh": {"regions": [{"name": "alley", "cmd": {"count": 1000, "mean_m": 0.04,
                          "median_m": 0.03, "rmse_m": 0.05, "p90_m": 0.08}}]},
    "stages": [{"name": "validate", "seconds": 0.4, "peak_rss_mb": 12.5}]})");
  EXPECT_TRUE(ValidateAgainstSchema("report", report).ok());
  // The evaluate stage exists: the members issue 8 names are required.
  EXPECT_FALSE(ValidateAgainstSchema("report", json::object()).ok());
  json drone = report;
  drone["sfm"]["images"]["drone"] = {{"total", 1}, {"registered", 1}};
  EXPECT_EQ(FieldOf(ValidateAgainstSchema("report", drone)), "/sfm/images/drone");
  report["mesh"]["regions"][0]["cmd"]["mean_m"] = -1;
  EXPECT_EQ(FieldOf(ValidateAgainstSchema("report", report)), "/mesh/regions/0/cmd/mean_m");
}

TEST(SchemasTest, PointerTokensAreEscaped) {
  absl::Status s =
      ValidateAgainstSchema("job_request", json::parse(R"({"dataset": "d", "a/b~c": 1})"));
  EXPECT_EQ(FieldOf(s), "/a~1b~0c");
}

TEST(SchemasTest, ParseJsonText) {
  EXPECT_TRUE(ParseJsonText("{\"a\": 1}").ok());
  absl::StatusOr<json> bad = ParseJsonText("{\"a\": }");
  ASSERT_FALSE(bad.ok());
  EXPECT_THAT(std::string(bad.status().message()), HasSubstr("malformed JSON"));
  EXPECT_FALSE(ParseJsonText("").ok());
  std::string deep = std::string(1'000'000, '[') + std::string(1'000'000, ']');
  absl::StatusOr<json> too_deep = ParseJsonText(deep);
  ASSERT_FALSE(too_deep.ok());
  EXPECT_THAT(std::string(too_deep.status().message()), HasSubstr("nested deeper"));
  EXPECT_TRUE(ParseJsonText(std::string(60, '[') + std::string(60, ']')).ok());
}

// The same files are checked with ajv --spec=draft7 (ctest api/schemas_ajv_instances), so the
// two validators are shown to agree on them.
TEST(SchemasTest, TestdataAgreesWithAjv) {
  int valid = 0, invalid = 0;
  const char* source_dir = std::getenv("CITYMESH_SOURCE_DIR");  // set by ctest
  ASSERT_NE(source_dir, nullptr) << "run through ctest, or set CITYMESH_SOURCE_DIR";
  for (const auto& entry : std::filesystem::directory_iterator(
           std::filesystem::path(source_dir) / "api/testdata")) {
    std::string name = entry.path().filename().string();
    if (!name.starts_with("block_")) continue;
    std::ifstream in(entry.path());
    json j = json::parse(in);
    absl::Status s = ValidateAgainstSchema("block", j);
    if (name.starts_with("block_valid")) {
      EXPECT_TRUE(s.ok()) << name << ": " << s;
      ++valid;
    } else {
      EXPECT_FALSE(s.ok()) << name;
      EXPECT_FALSE(FieldOf(s).empty()) << name << ": " << s;
      ++invalid;
    }
  }
  EXPECT_GE(valid, 2);
  EXPECT_GE(invalid, 9);
}

TEST(SchemasTest, ConcurrentValidation) {
  std::atomic<int> failures{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&] {
      for (int i = 0; i < 200; ++i) {
        if (!ValidateAgainstSchema("job_request", {{"dataset", "d"}}).ok()) ++failures;
        if (ValidateAgainstSchema("job_request", {{"dataset", 1}}).ok()) ++failures;
      }
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_EQ(failures, 0);
}

}  // namespace
}  // namespace citymesh::api
