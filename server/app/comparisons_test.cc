// POST /v1/comparisons over the real router, store and scheduler (in process): jobs are run
// through the worker endpoints, their single task uploading a report.json as the evaluate stage
// would.
#include "server/app/comparisons.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "api/schemas.h"
#include "server/app/test_util.h"

namespace citymesh::server {
namespace {

using nlohmann::json;
using testing::Harness;
using ::testing::HasSubstr;

json Stats(double mean_m) {
  return {{"count", 50}, {"mean_m", mean_m}, {"median_m", mean_m}, {"rmse_m", mean_m},
          {"p90_m", mean_m}};
}

json Report(const std::vector<std::string>& platforms, double alley_m, double facade_m,
            const std::string& block = "test") {
  json images = json::object();
  for (const std::string& p : platforms) images[p] = {{"total", 4}, {"registered", 4}};
  return {{"format", "citymesh-report/1"},
          {"block", block},
          {"platforms", platforms},
          {"sfm",
           {{"images", images},
            {"reprojection_rmse_px", 0.4},
            {"check_points", {{"count", 1}, {"rmse_m", 0.03}}}}},
          {"mesh",
           {{"regions",
             {{{"name", "alley"}, {"cmd", Stats(alley_m)}},
              {{"name", "facade"}, {"cmd", Stats(facade_m)}}}},
            {"overall", Stats((alley_m + facade_m) / 2)}}},
          {"stages", json::array()}};
}

std::string TaskPath(const json& task, const std::string& action) {
  return "/v1/worker/tasks/" + task["id"].get<std::string>() + "/" + action;
}

// A successful one-stage job whose task uploaded `report` (when given) as report.json.
std::string FinishedJob(Harness& h, const json& report) {
  const std::string job = h.Submit({{"stages", {"validate"}}});
  const json task = h.Lease();
  EXPECT_FALSE(task.is_null());
  json outputs = json::array();
  if (!report.is_null()) {
    const std::string bytes = report.dump();
    auto put = h.Call("PUT", TaskPath(task, "outputs/report.json"), bytes,
                      {{"x-lease-id", task["lease_id"]}, {"x-content-sha256", Sha256Hex(bytes)}},
                      &h.worker());
    EXPECT_EQ(put.status, 201) << put.body;
    outputs.push_back({{"name", "report.json"}, {"sha256", Sha256Hex(bytes)}, {"size", bytes.size()}});
  }
  auto done = h.Worker("POST", TaskPath(task, "complete"),
                       {{"lease_id", task["lease_id"]}, {"outputs", outputs}});
  EXPECT_EQ(done.status, 200) << done.body;
  EXPECT_EQ(h.Status(job)["status"], "successful");
  return job;
}

TEST(Comparisons, ComparesReportsOfFinishedJobsAndKeepsTheTable) {
  Harness h;
  const std::string aerial = FinishedJob(h, Report({"aerial"}, 0.9, 0.6));
  const std::string all = FinishedJob(h, Report({"aerial", "mms", "backpack"}, 0.04, 0.05));

  auto created = h.Json("POST", "/v1/comparisons", {{"jobs", {aerial, all}}});
  ASSERT_EQ(created.status, 201) << created.body;
  const json c = created.json();
  EXPECT_TRUE(api::ValidateAgainstSchema("comparison", c).ok()) << c.dump();
  const std::string id = c["id"];
  EXPECT_EQ(created.header("Location"), "/v1/comparisons/" + id);
  EXPECT_EQ(c["columns"][0]["job"], aerial);
  EXPECT_EQ(c["columns"][0]["label"], "aerial");
  EXPECT_EQ(c["columns"][1]["label"], "aerial + mms + backpack");
  EXPECT_EQ(c["regions"][0]["name"], "alley");
  EXPECT_DOUBLE_EQ(c["regions"][0]["cells"][1]["mean_m"].get<double>(), 0.04);
  EXPECT_EQ(c["regions"][0]["trend"], "falls");

  auto got = h.Call("GET", "/v1/comparisons/" + id);
  ASSERT_EQ(got.status, 200);
  EXPECT_EQ(got.json(), c);
  auto html = h.Call("GET", "/v1/comparisons/" + id + "/report.html");
  ASSERT_EQ(html.status, 200);
  EXPECT_THAT(html.content_type, HasSubstr("text/html"));
  EXPECT_THAT(html.body, HasSubstr("<svg"));
  auto list = h.Call("GET", "/v1/comparisons");
  ASSERT_EQ(list.status, 200);
  ASSERT_EQ(list.json()["items"].size(), 1u);
  EXPECT_EQ(list.json()["items"][0]["labels"][1], "aerial + mms + backpack");

  // Survives a restart: it is in SQLite.
  h.Reopen();
  EXPECT_EQ(h.Call("GET", "/v1/comparisons/" + id).json(), c);

  // Another tenant sees nothing, neither the comparison nor the jobs.
  EXPECT_EQ(h.Call("GET", "/v1/comparisons/" + id, "", {}, &h.other()).status, 404);
  EXPECT_EQ(h.Call("GET", "/v1/comparisons", "", {}, &h.other()).json()["items"].size(), 0u);
  auto foreign = h.Json("POST", "/v1/comparisons", {{"jobs", {aerial, all}}}, &h.other());
  EXPECT_EQ(foreign.status, 404);
  EXPECT_EQ(foreign.json()["field"], "/jobs/0");

  EXPECT_EQ(h.Call("DELETE", "/v1/comparisons/" + id).status, 204);
  EXPECT_EQ(h.Call("GET", "/v1/comparisons/" + id).status, 404);
}

TEST(Comparisons, RefusesWhatCannotBeComparedWithTheFieldAtFault) {
  Harness h;
  const std::string a = FinishedJob(h, Report({"aerial"}, 0.9, 0.6));
  const std::string b = FinishedJob(h, Report({"aerial", "mms"}, 0.2, 0.3));
  const std::string no_report = FinishedJob(h, nullptr);
  const std::string elsewhere = FinishedJob(h, Report({"aerial", "mms"}, 0.2, 0.3, "other"));
  const std::string running = h.Submit({{"stages", {"validate"}}});

  struct Case {
    json body;
    int status;
    std::string field;
  };
  const std::vector<Case> cases = {
      {json::array(), 400, ""},
      {{{"jobs", {a}}}, 400, "/jobs"},
      {{{"jobs", {a, a}}}, 400, "/jobs/1"},
      {{{"jobs", {a, 7}}}, 400, "/jobs/1"},
      {{{"jobs", {a, b}}, {"colour", "red"}}, 400, "/colour"},
      {{{"jobs", {a, "job_doesnotexist"}}}, 404, "/jobs/1"},
      {{{"jobs", {running, a}}}, 409, "/jobs/0"},
      {{{"jobs", {a, no_report}}}, 409, "/jobs/1"},
      {{{"jobs", {a, b, elsewhere}}}, 422, "/jobs/2"},
  };
  for (const Case& c : cases) {
    auto r = h.Json("POST", "/v1/comparisons", c.body);
    EXPECT_EQ(r.status, c.status) << c.body << " → " << r.body;
    EXPECT_THAT(r.content_type, HasSubstr("problem+json"));
    if (!c.field.empty()) {
      EXPECT_EQ(r.json()["field"], c.field) << r.body;
    }
  }
  auto malformed = h.Call("POST", "/v1/comparisons", "{\"jobs\": [", {{"content-type", "application/json"}});
  EXPECT_EQ(malformed.status, 400);
  // Nothing was stored by the refused requests.
  EXPECT_EQ(h.Call("GET", "/v1/comparisons").json()["total"], 0);
}

}  // namespace
}  // namespace citymesh::server
