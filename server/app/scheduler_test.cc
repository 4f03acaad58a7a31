#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "server/app/test_util.h"

namespace citymesh::server {
namespace {
using testing::Harness;

std::string Path(const nlohmann::json& task, const std::string& action) {
  return "/v1/worker/tasks/" + task["id"].get<std::string>() + "/" + action;
}

void CompleteTask(Harness& h, const nlohmann::json& task, const std::string& output = "") {
  nlohmann::json outputs = nlohmann::json::array();
  if (!output.empty()) {
    std::string bytes = "{\"stage\": \"" + task["stage"].get<std::string>() + "\"}";
    auto put = h.Call("PUT", Path(task, "outputs/" + output), bytes,
                      {{"x-lease-id", task["lease_id"]}, {"x-content-sha256", Sha256Hex(bytes)}},
                      &h.worker());
    ASSERT_EQ(put.status, 201) << put.body;
    outputs.push_back({{"name", output}, {"sha256", Sha256Hex(bytes)}, {"size", bytes.size()}});
  }
  auto done = h.Worker("POST", Path(task, "complete"),
                       {{"lease_id", task["lease_id"]}, {"outputs", outputs}});
  ASSERT_EQ(done.status, 200) << done.body;
}

TEST(Scheduler, RunsStagesInDagOrderAndFansOut) {
  Harness h;
  std::string job =
      h.Submit({{"stages", {"validate", "testing_sleep"}}, {"testing", {{"tasks", 3}}}});
  auto status = h.Status(job);
  EXPECT_EQ(status["status"], "accepted");
  EXPECT_EQ(status["stages"][0]["status"], "queued");
  EXPECT_EQ(status["stages"][1]["status"], "waiting");
  auto validate = h.Lease();
  ASSERT_FALSE(validate.is_null());
  EXPECT_EQ(validate["stage"], "validate");
  // testing_sleep waits for validate: nothing else to lease.
  EXPECT_TRUE(h.Lease().is_null());
  EXPECT_EQ(h.Status(job)["status"], "running");
  CompleteTask(h, validate, "validate.json");
  std::set<int> indexes;
  std::vector<nlohmann::json> tasks;
  for (int i = 0; i < 3; ++i) {
    auto t = h.Lease();
    ASSERT_FALSE(t.is_null());
    EXPECT_EQ(t["stage"], "testing_sleep");
    EXPECT_EQ(t["count"], 3);
    indexes.insert(t["index"].get<int>());
    bool has_artifact = false;
    for (const auto& input : t["inputs"])
      has_artifact |= input["name"] == "artifacts/validate.json";
    EXPECT_TRUE(has_artifact) << t.dump();
    tasks.push_back(t);
  }
  EXPECT_EQ(indexes, (std::set<int>{0, 1, 2}));
  for (auto& t : tasks) CompleteTask(h, t);
  status = h.Status(job);
  EXPECT_EQ(status["status"], "successful");
  EXPECT_EQ(status["progress"], 100.0);
  EXPECT_FALSE(status["finished"].is_null());
  auto results = h.Call("GET", "/jobs/" + job + "/results").json();
  ASSERT_EQ(results["artifacts"].size(), 1u);
  EXPECT_EQ(results["artifacts"][0]["name"], "validate.json");
}

TEST(Scheduler, ProgressIsWeightedAndMovesWithinAStage) {
  Harness h;
  std::string job =
      h.Submit({{"stages", {"validate", "testing_sleep"}}, {"testing", {{"tasks", 2}}}});
  auto validate = h.Lease();
  auto hb = h.Worker("POST", Path(validate, "heartbeat"),
                     {{"lease_id", validate["lease_id"]}, {"progress", 0.5}});
  ASSERT_EQ(hb.status, 200) << hb.body;
  EXPECT_EQ(hb.json()["cancel"], false);
  // validate and testing_sleep weigh 1 each: half of validate is a quarter of the job.
  EXPECT_NEAR(h.Status(job)["progress"].get<double>(), 25.0, 0.1);
  EXPECT_NEAR(h.Status(job)["stages"][0]["progress"].get<double>(), 50.0, 0.1);
  CompleteTask(h, validate);
  EXPECT_NEAR(h.Status(job)["progress"].get<double>(), 50.0, 0.1);
  auto t0 = h.Lease();
  h.Worker("POST", Path(t0, "heartbeat"), {{"lease_id", t0["lease_id"]}, {"progress", 0.5}});
  EXPECT_NEAR(h.Status(job)["progress"].get<double>(), 62.5, 0.1);
  // Progress never goes back, even if a heartbeat reports less.
  h.Worker("POST", Path(t0, "heartbeat"), {{"lease_id", t0["lease_id"]}, {"progress", 0.1}});
  EXPECT_NEAR(h.Status(job)["progress"].get<double>(), 62.5, 0.1);
}

TEST(Scheduler, ExpiredLeaseIsRequeuedWithBackoffThenFailsTheJob) {
  ServerConfig config;
  config.lease_seconds = 10;
  config.max_attempts = 3;
  Harness h(config);
  std::string job = h.Submit({{"stages", {"validate"}}});
  auto first = h.Lease();
  ASSERT_FALSE(first.is_null());
  EXPECT_EQ(first["attempt"], 1);
  // A heartbeat extends the lease.
  h.Advance(8000);
  ASSERT_EQ(h.Worker("POST", Path(first, "heartbeat"), {{"lease_id", first["lease_id"]}}).status,
            200);
  h.Advance(8000);
  EXPECT_TRUE(h.Lease().is_null());  // still leased (16 s after lease, 8 s after heartbeat)
  h.Advance(3000);
  // Expired: re-queued, but not before the back-off of 2^1 s.
  EXPECT_TRUE(h.Lease().is_null());
  EXPECT_EQ(h.Status(job)["stages"][0]["status"], "running");
  auto lost = h.Worker("POST", Path(first, "heartbeat"), {{"lease_id", first["lease_id"]}});
  EXPECT_EQ(lost.status, 409) << lost.body;
  EXPECT_EQ(lost.json()["type"], "urn:citymesh:problem:lease-lost");
  h.Advance(2100);
  auto second = h.Lease();
  ASSERT_FALSE(second.is_null());
  EXPECT_EQ(second["attempt"], 2);
  EXPECT_EQ(second["id"], first["id"]);
  EXPECT_NE(second["lease_id"], first["lease_id"]);
  // The second attempt fails (retryable): back-off 2^2 s, then attempt 3 fails too.
  ASSERT_EQ(h.Worker("POST", Path(second, "fail"),
                     {{"lease_id", second["lease_id"]}, {"message", "boom 2"}, {"retryable", true}})
                .status,
            200);
  h.Advance(3000);
  EXPECT_TRUE(h.Lease().is_null());
  h.Advance(1100);
  auto third = h.Lease();
  ASSERT_FALSE(third.is_null());
  EXPECT_EQ(third["attempt"], 3);
  ASSERT_EQ(h.Worker("POST", Path(third, "fail"),
                     {{"lease_id", third["lease_id"]},
                      {"message", "out of disk in stage validate"},
                      {"retryable", true}})
                .status,
            200);
  auto status = h.Status(job);
  EXPECT_EQ(status["status"], "failed");
  EXPECT_NE(status["message"].get<std::string>().find("out of disk in stage validate"),
            std::string::npos)
      << status.dump();
  EXPECT_EQ(status["stages"][0]["status"], "failed");
  EXPECT_EQ(status["stages"][0]["message"], "out of disk in stage validate");
  EXPECT_EQ(status["stages"][0]["attempts"], 3);
}

TEST(Scheduler, NonRetryableFailureFailsAtOnce) {
  Harness h;
  std::string job = h.Submit({{"stages", {"validate"}}});
  auto task = h.Lease();
  h.Worker("POST", Path(task, "fail"),
           {{"lease_id", task["lease_id"]}, {"message", "manifest broken"}, {"retryable", false}});
  EXPECT_EQ(h.Status(job)["status"], "failed");
  EXPECT_TRUE(h.Lease().is_null());
}

TEST(Scheduler, CancelReachesTheWorkerOnItsNextHeartbeat) {
  Harness h;
  std::string job = h.Submit({{"stages", {"validate"}}});
  auto task = h.Lease();
  auto cancelled = h.Call("DELETE", "/jobs/" + job);
  ASSERT_EQ(cancelled.status, 200);
  EXPECT_EQ(cancelled.json()["status"], "dismissed");
  auto hb = h.Worker("POST", Path(task, "heartbeat"), {{"lease_id", task["lease_id"]}});
  ASSERT_EQ(hb.status, 200);
  EXPECT_EQ(hb.json()["cancel"], true);
  // Completing a dismissed task is refused; the job stays dismissed.
  auto done = h.Worker("POST", Path(task, "complete"), {{"lease_id", task["lease_id"]}});
  EXPECT_EQ(done.status, 409);
  EXPECT_EQ(h.Status(job)["status"], "dismissed");
  EXPECT_TRUE(h.Lease().is_null());
}

TEST(Scheduler, RestartFromAStageReusesEarlierArtifacts) {
  Harness h;
  std::string job = h.Submit({{"stages", {"validate", "testing_sleep"}}});
  auto validate = h.Lease();
  CompleteTask(h, validate, "validate.json");
  auto sleep = h.Lease();
  CompleteTask(h, sleep, "sleep.json");
  ASSERT_EQ(h.Status(job)["status"], "successful");
  auto restarted = h.Call("POST", "/jobs/" + job + "/restart?from=testing_sleep");
  ASSERT_EQ(restarted.status, 200) << restarted.body;
  auto status = restarted.json();
  EXPECT_EQ(status["status"], "accepted");
  EXPECT_EQ(status["stages"][0]["status"], "successful");
  EXPECT_EQ(status["stages"][1]["status"], "queued");
  auto results = h.Call("GET", "/jobs/" + job + "/results").json();
  ASSERT_EQ(results["artifacts"].size(), 1u);  // sleep.json is gone, validate.json kept
  EXPECT_EQ(results["artifacts"][0]["name"], "validate.json");
  auto again = h.Lease();
  ASSERT_FALSE(again.is_null());
  EXPECT_EQ(again["stage"], "testing_sleep");
  CompleteTask(h, again, "sleep.json");
  EXPECT_EQ(h.Status(job)["status"], "successful");
  // Unknown stage, and restarting a running job.
  EXPECT_EQ(h.Call("POST", "/jobs/" + job + "/restart?from=mesh").status, 400);
  h.Call("POST", "/jobs/" + job + "/restart?from=validate");
  EXPECT_EQ(h.Call("POST", "/jobs/" + job + "/restart").status, 409);
}

TEST(Scheduler, RunningTasksOfACrashedServerAreRequeuedAfterRestart) {
  ServerConfig config;
  config.lease_seconds = 5;
  Harness h(config);
  std::string job = h.Submit({{"stages", {"validate"}}});
  auto task = h.Lease();
  ASSERT_FALSE(task.is_null());
  h.Advance(6000);
  h.Reopen();  // start-up re-queues expired leases
  auto status = h.Status(job);
  EXPECT_EQ(status["stages"][0]["status"], "running");
  h.Advance(3000);
  auto again = h.Lease();
  ASSERT_FALSE(again.is_null());
  EXPECT_EQ(again["attempt"], 2);
}

TEST(Scheduler, OutputsMustBeUploadedAsListed) {
  Harness h;
  h.Submit({{"stages", {"validate"}}});
  auto task = h.Lease();
  auto missing =
      h.Worker("POST", Path(task, "complete"),
               {{"lease_id", task["lease_id"]},
                {"outputs", {{{"name", "validate.json"}, {"sha256", std::string(64, 'a')}}}}});
  EXPECT_EQ(missing.status, 422) << missing.body;
  auto bad_sha = h.Call(
      "PUT", Path(task, "outputs/validate.json"), "data",
      {{"x-lease-id", task["lease_id"]}, {"x-content-sha256", std::string(64, 'a')}}, &h.worker());
  EXPECT_EQ(bad_sha.status, 422);
  auto wrong_lease = h.Call("PUT", Path(task, "outputs/validate.json"), "data",
                            {{"x-lease-id", "nope"}}, &h.worker());
  EXPECT_EQ(wrong_lease.status, 409);
  auto escape = h.Call("PUT", Path(task, "outputs/..%2F..%2Fx"), "data",
                       {{"x-lease-id", task["lease_id"]}}, &h.worker());
  EXPECT_EQ(escape.status, 400);
  auto input = h.Call("GET", Path(task, "inputs/dataset/images/a.jpg"), "",
                      {{"x-lease-id", task["lease_id"]}}, &h.worker());
  EXPECT_EQ(input.status, 200);
  EXPECT_EQ(input.file_bytes(), Harness::ImageA());
}

// Shared storage: the lease names where inputs are stored and where outputs may be placed; a
// placed file is hashed by the server, refused when it differs or is not a plain file, and
// completes the task like an upload.
TEST(Scheduler, PlacedOutputsAreHashedByTheServerAndComplete) {
  Harness h;
  h.Submit({{"stages", {"validate"}}});
  auto task = h.Lease();
  ASSERT_TRUE(task.contains("placed_dir")) << task.dump();
  ASSERT_FALSE(task["inputs"].empty());
  for (const auto& input : task["inputs"]) {
    // Each input's path names the stored file (here: the same bytes the href serves).
    ASSERT_TRUE(input.contains("path")) << input.dump();
    EXPECT_TRUE(std::filesystem::is_regular_file(h.dir() / input["path"].get<std::string>()))
        << input["path"];
  }
  const std::filesystem::path placed_dir = h.dir() / task["placed_dir"].get<std::string>();
  std::filesystem::create_directories(placed_dir);
  const std::string bytes = "{\"valid\": true}";
  auto place = [&](const std::string& file, const std::string& sha) {
    return h.Worker("POST", Path(task, "placed"),
                    {{"lease_id", task["lease_id"]},
                     {"name", "validate.json"},
                     {"file", file},
                     {"sha256", sha},
                     {"size", bytes.size()}});
  };
  {
    std::ofstream(placed_dir / "out-0") << bytes;
  }
  // A wrong sha256 is refused and the placed file removed.
  auto wrong = place("out-0", std::string(64, 'a'));
  EXPECT_EQ(wrong.status, 422) << wrong.body;
  EXPECT_FALSE(std::filesystem::exists(placed_dir / "out-0"));
  // Only plain names inside placed_dir; symlinks (to anything) are not files the worker wrote.
  EXPECT_EQ(place("../../../../citymesh.db", Sha256Hex(bytes)).status, 400);
  std::filesystem::create_symlink(h.dir() / "citymesh.db", placed_dir / "link");
  EXPECT_EQ(place("link", Sha256Hex(bytes)).status, 422);
  EXPECT_EQ(place("absent", Sha256Hex(bytes)).status, 422);
  // Another lease's id is 409, as for an upload.
  auto other = h.Worker("POST", Path(task, "placed"),
                        {{"lease_id", "nope"}, {"name", "validate.json"}, {"file", "out-0"}});
  EXPECT_EQ(other.status, 409) << other.body;
  {
    std::ofstream(placed_dir / "out-0") << bytes;
  }
  auto ok = place("out-0", Sha256Hex(bytes));
  ASSERT_EQ(ok.status, 200) << ok.body;
  EXPECT_EQ(ok.json()["sha256"], Sha256Hex(bytes));
  EXPECT_FALSE(std::filesystem::exists(placed_dir / "out-0"));  // moved to its staging name
  auto done = h.Worker("POST", Path(task, "complete"),
                       {{"lease_id", task["lease_id"]},
                        {"outputs", {{{"name", "validate.json"},
                                      {"sha256", Sha256Hex(bytes)},
                                      {"size", bytes.size()}}}}});
  ASSERT_EQ(done.status, 200) << done.body;
}

TEST(Scheduler, TestStagesNeedTheFlag) {
  ServerConfig config;
  Harness h(config);
  std::string dataset = h.ReadyDataset();
  auto testing = h.Json("POST", "/processes/reconstruct/execution",
                        {{"dataset", dataset}, {"options", {{"stages", {"testing_sleep"}}}}});
  EXPECT_EQ(testing.status, 400) << testing.body;
  EXPECT_NE(testing.body.find("--enable-test-stages"), std::string::npos);
  auto r = h.Json("POST", "/processes/reconstruct/execution",
                  {{"dataset", dataset}, {"options", {{"stages", {"nosuchstage"}}}}});
  EXPECT_EQ(r.status, 400);
  EXPECT_EQ(r.json()["field"], "/options/stages/0");
  // The default job has only the non-testing stages.
  auto job = h.Json("POST", "/processes/reconstruct/execution", {{"dataset", dataset}});
  ASSERT_EQ(job.status, 201);
  const nlohmann::json body = job.json();  // the loop must not iterate a destroyed temporary
  for (const auto& stage : body["stages"]) EXPECT_NE(stage["name"], "testing_sleep");
}

TEST(Scheduler, TenantActiveJobQuotaAnswers429UntilAJobEnds) {
  ServerConfig config = Harness::WithTestStages();
  config.tenant_max_active_jobs = 1;
  Harness h(config);
  std::string first = h.Submit({{"stages", {"validate"}}});
  std::string dataset = h.ReadyDataset();
  auto refused = h.Json("POST", "/processes/reconstruct/execution",
                        {{"dataset", dataset}, {"options", {{"stages", {"validate"}}}}});
  EXPECT_EQ(refused.status, 429) << refused.body;
  EXPECT_NE(refused.body.find("too-many-jobs"), std::string::npos) << refused.body;
  EXPECT_EQ(h.Call("DELETE", "/jobs/" + first).status, 200);
  auto accepted = h.Json("POST", "/processes/reconstruct/execution",
                         {{"dataset", dataset}, {"options", {{"stages", {"validate"}}}}});
  EXPECT_EQ(accepted.status, 201) << accepted.body;
}

}  // namespace
}  // namespace citymesh::server
