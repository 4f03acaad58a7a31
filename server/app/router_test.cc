#include <gtest/gtest.h>

#include "server/app/test_util.h"

namespace citymesh::server {
namespace {
using testing::Harness;
using testing::Reply;

void ExpectProblem(const Reply& r, int status, const std::string& what) {
  EXPECT_EQ(r.status, status) << what << ": " << r.body;
  EXPECT_EQ(r.content_type, "application/problem+json") << what;
  auto body = r.json();
  ASSERT_TRUE(body.is_object()) << what;
  EXPECT_EQ(body["status"], status) << what;
  EXPECT_EQ(body["type"].get<std::string>().rfind("urn:citymesh:problem:", 0), 0u) << what;
  EXPECT_TRUE(body.contains("field")) << what;
  EXPECT_FALSE(body["detail"].get<std::string>().empty()) << what;
}

TEST(Router, AuthMatrix) {
  Harness h;
  std::string none;
  std::string bad = "cmu_nope";
  std::string job = h.Submit({{"stages", {"validate"}}});
  struct Case {
    std::string method, target;
    const std::string* token;
    int status;
  };
  std::vector<Case> cases = {
      {"GET", "/health", &none, 200},
      {"GET", "/jobs", &none, 401},
      {"GET", "/jobs", &bad, 401},
      {"GET", "/jobs", &h.user(), 200},
      {"GET", "/jobs", &h.worker(), 403},
      {"GET", "/v1/datasets", &h.worker(), 403},
      {"POST", "/v1/worker/lease", &h.user(), 403},
      {"POST", "/v1/worker/lease", &none, 401},
      {"GET", "/jobs/" + job, &h.other(), 404},  // another tenant's job does not exist for it
      {"GET", "/jobs/" + job, &h.user(), 200},
      {"DELETE", "/jobs/" + job, &h.other(), 404},
      {"GET", "/jobs/" + job + "/results", &h.other(), 404},
      {"GET", "/jobs/" + job + "/log", &h.other(), 404},
      {"GET", "/jobs/" + job + "/events", &h.other(), 404},
      {"POST", "/jobs/" + job + "/restart", &h.other(), 404},
  };
  for (const auto& c : cases) {
    auto r =
        h.Call(c.method, c.target, c.method == "POST" ? "{\"worker\": \"x\"}" : "", {}, c.token);
    EXPECT_EQ(r.status, c.status) << c.method << " " << c.target << ": " << r.body;
    if (c.status >= 400) ExpectProblem(r, c.status, c.target);
  }
  // Another tenant's dataset is 404 too, and its jobs list is empty.
  std::string dataset = h.CreateDataset();
  ExpectProblem(h.Call("GET", "/v1/datasets/" + dataset, "", {}, &h.other()), 404, "dataset");
  ExpectProblem(
      h.Call("PUT", "/v1/datasets/" + dataset + "/files/images/b.jpg", "x", {}, &h.other()), 404,
      "upload");
  EXPECT_EQ(h.Call("GET", "/jobs", "", {}, &h.other()).json()["total"], 0);
  auto submit =
      h.Json("POST", "/processes/reconstruct/execution", {{"dataset", dataset}}, &h.other());
  ExpectProblem(submit, 404, "submit on another tenant's dataset");
}

TEST(Router, BadInputTableAnswersProblemsAndKeepsData) {
  ServerConfig config = Harness::WithTestStages();
  config.max_body_bytes = 100000;
  Harness h(config);
  std::string ready = h.ReadyDataset();
  std::string id = h.CreateDataset();
  nlohmann::json block = Harness::Block();
  auto with = [&](const std::string& pointer, const nlohmann::json& value) {
    nlohmann::json b = block;
    b[nlohmann::json::json_pointer(pointer)] = value;
    return b.dump();
  };
  nlohmann::json dup = block;
  dup["images"][1]["file"] = "images/a.jpg";
  struct Case {
    std::string what, method, target, body;
    int status;
    std::string field;  // "" = any
  };
  std::vector<Case> cases = {
      {"malformed JSON", "POST", "/v1/datasets", "{\"format\": ", 400, ""},
      {"not an object", "POST", "/v1/datasets", "[1, 2]", 400, ""},
      {"empty body", "POST", "/v1/datasets", "", 400, ""},
      {"deeply nested JSON", "POST", "/processes/reconstruct/execution",
       std::string(20000, '[') + std::string(20000, ']'), 400, ""},
      {"wrong format", "POST", "/v1/datasets", with("/format", "nope/2"), 400, "/format"},
      {"unknown sensor", "POST", "/v1/datasets", with("/images/1/sensor", "mms-9"), 400,
       "/images/1/sensor"},
      {"center not 3 numbers", "POST", "/v1/datasets", with("/images/0/center", {1, 2}), 400,
       "/images/0/center"},
      {"duplicate image", "POST", "/v1/datasets", dup.dump(), 400, ""},
      {"absolute image path", "POST", "/v1/datasets", with("/images/0/file", "/etc/passwd"), 400,
       ""},
      {"traversal image path", "POST", "/v1/datasets", with("/images/0/file", "../../x.jpg"), 400,
       ""},
      {"NaN-like pose", "POST", "/v1/datasets", with("/images/0/center/0", "NaN"), 400, ""},
      {"oversize body", "POST", "/v1/datasets", std::string(200000, ' '), 413, ""},
      {"upload traversal", "PUT", "/v1/datasets/" + id + "/files/..%2F..%2Fsecret", "x", 400, ""},
      {"upload absolute", "PUT", "/v1/datasets/" + id + "/files/%2Fetc%2Fshadow", "x", 400, ""},
      {"upload NUL", "PUT", "/v1/datasets/" + id + "/files/images%00a.jpg", "x", 400, ""},
      {"upload wrong sha", "PUT", "/v1/datasets/" + id + "/files/images/a.jpg",
       std::string(10000, 'q'), 422, "images/a.jpg"},
      {"unknown dataset", "GET", "/v1/datasets/ds_nope", "", 404, ""},
      {"job on unknown dataset", "POST", "/processes/reconstruct/execution",
       "{\"dataset\": \"ds_nope\"}", 404, "/dataset"},
      {"job on uncommitted dataset", "POST", "/processes/reconstruct/execution",
       "{\"dataset\": \"" + id + "\"}", 409, "/dataset"},
      {"job request schema", "POST", "/processes/reconstruct/execution",
       "{\"dataset\": \"" + ready + "\", \"bogus\": 1}", 400, ""},
      {"job unknown platform", "POST", "/processes/reconstruct/execution",
       "{\"dataset\": \"" + ready + "\", \"options\": {\"platforms\": [\"satellite\"]}}", 400, ""},
      {"unknown job", "GET", "/jobs/job_nope", "", 404, ""},
      {"bad status filter", "GET", "/jobs?status=sleeping", "", 400, "status"},
      {"bad limit", "GET", "/jobs?limit=100000", "", 400, "limit"},
      {"negative offset", "GET", "/v1/datasets?offset=-1", "", 400, "offset"},
      {"unknown route", "GET", "/v2/everything", "", 404, ""},
      {"wrong method", "PATCH", "/jobs", "", 405, ""},
      {"unknown process", "GET", "/processes/teleport", "", 404, ""},
      {"restart unknown stage", "POST", "/jobs/job_nope/restart?from=x", "", 404, ""},
  };
  for (const auto& c : cases) {
    auto r = h.Call(c.method, c.target, c.body);
    ExpectProblem(r, c.status, c.what);
    if (!c.field.empty()) {
      EXPECT_EQ(r.json()["field"], c.field) << c.what << ": " << r.body;
    }
  }
  EXPECT_GE(cases.size(), 25u);
  // Earlier data are intact and the app keeps serving.
  auto dataset = h.Call("GET", "/v1/datasets/" + ready);
  ASSERT_EQ(dataset.status, 200);
  EXPECT_EQ(dataset.json()["status"], "ready");
  EXPECT_EQ(*ReadFileToString(h.dir() / "datasets" / ready / "files" / "images" / "a.jpg"),
            Harness::ImageA());
  EXPECT_FALSE(std::filesystem::exists(h.dir().parent_path() / "secret"));
}

TEST(Router, ProcessesHealthMetricsAndPaging) {
  Harness h;
  EXPECT_EQ(h.Call("GET", "/health", "", {}, nullptr).json()["status"], "ok");
  auto processes = h.Call("GET", "/processes").json();
  EXPECT_EQ(processes["processes"][0]["id"], "reconstruct");
  auto process = h.Call("GET", "/processes/reconstruct").json();
  EXPECT_TRUE(process.contains("inputs"));
  std::string j1 = h.Submit({{"stages", {"validate"}}});
  std::string j2 = h.Submit({{"stages", {"validate"}}});
  auto page = h.Call("GET", "/jobs?limit=1").json();
  EXPECT_EQ(page["total"], 2);
  EXPECT_EQ(page["items"].size(), 1u);
  EXPECT_EQ(page["limit"], 1);
  bool has_next = false;
  for (const auto& link : page["links"]) has_next |= link["rel"] == "next";
  EXPECT_TRUE(has_next);
  EXPECT_EQ(h.Call("GET", "/jobs?status=accepted").json()["total"], 2);
  EXPECT_EQ(h.Call("GET", "/jobs?status=running").json()["total"], 0);
  auto metrics = h.Call("GET", "/metrics");
  EXPECT_EQ(metrics.status, 200);
  EXPECT_NE(metrics.body.find("citymesh_http_requests_total{method=\"GET\",code=\"200\"}"),
            std::string::npos);
  EXPECT_NE(metrics.body.find("citymesh_queue_depth 2"), std::string::npos) << metrics.body;
  EXPECT_NE(metrics.body.find("citymesh_jobs{status=\"accepted\"} 2"), std::string::npos);
  EXPECT_NE(metrics.body.find("citymesh_http_request_seconds_bucket{le=\"+Inf\"}"),
            std::string::npos);
  // One of the two tasks leased: the autoscaler's metric (deploy/k8s/hpa.yaml) counts both.
  ASSERT_FALSE(h.Lease().is_null());
  auto leased = h.Call("GET", "/metrics").body;
  EXPECT_NE(leased.find("citymesh_queue_depth 1\n"), std::string::npos) << leased;
  EXPECT_NE(leased.find("citymesh_leases_active 1\n"), std::string::npos) << leased;
  EXPECT_NE(leased.find("citymesh_tasks_outstanding 2\n"), std::string::npos) << leased;
  auto submit = h.Json("POST", "/processes/reconstruct/execution",
                       {{"dataset", h.ReadyDataset()}, {"options", {{"stages", {"validate"}}}}});
  EXPECT_EQ(submit.status, 201);
  EXPECT_EQ(submit.header("Location"), "/jobs/" + submit.json()["jobID"].get<std::string>());
  (void)j1;
  (void)j2;
}

TEST(Router, ArtifactsHaveRangeEtagMediaTypeAndCors) {
  Harness h;
  std::string job = h.Submit({{"stages", {"validate"}}});
  auto task = h.Lease();
  std::string bytes = "0123456789";
  std::string base = "/v1/worker/tasks/" + task["id"].get<std::string>();
  ASSERT_EQ(h.Call("PUT", base + "/outputs/model.glb", bytes, {{"x-lease-id", task["lease_id"]}},
                   &h.worker())
                .status,
            201);
  ASSERT_EQ(
      h.Worker("POST", base + "/complete",
               {{"lease_id", task["lease_id"]},
                {"outputs", {{{"name", "model.glb"}, {"sha256", Sha256Hex(bytes)}, {"size", 10}}}}})
          .status,
      200);
  std::string target = "/jobs/" + job + "/artifacts/model.glb";
  auto full = h.Call("GET", target);
  EXPECT_EQ(full.status, 200);
  EXPECT_EQ(full.content_type, "model/gltf-binary");
  EXPECT_EQ(full.header("Access-Control-Allow-Origin"), "*");
  EXPECT_EQ(full.header("ETag"), "\"" + Sha256Hex(bytes) + "\"");
  EXPECT_EQ(full.file_bytes(), bytes);
  auto part = h.Call("GET", target, "", {{"range", "bytes=2-4"}});
  EXPECT_EQ(part.status, 206);
  EXPECT_EQ(part.header("Content-Range"), "bytes 2-4/10");
  EXPECT_EQ(part.file_bytes(), "234");
  EXPECT_EQ(h.Call("GET", target, "", {{"range", "bytes=-3"}}).file_bytes(), "789");
  EXPECT_EQ(h.Call("GET", target, "", {{"range", "bytes=20-"}}).status, 416);
  EXPECT_EQ(h.Call("GET", target, "", {{"if-none-match", full.header("ETag")}}).status, 304);
  EXPECT_EQ(h.Call("GET", "/jobs/" + job + "/artifacts/nope.glb").status, 404);
  // A portal without headers may pass the token in the query.
  std::string none;
  EXPECT_EQ(h.Call("GET", target + "?access_token=" + h.user(), "", {}, &none).status, 200);
  EXPECT_EQ(h.Call("OPTIONS", target, "", {}, &none).status, 204);
}

TEST(Router, EventsStreamStatusAndLog) {
  Harness h;
  std::string job = h.Submit({{"stages", {"validate"}}});
  auto reply = h.Call("GET", "/jobs/" + job + "/events");
  ASSERT_EQ(reply.status, 200);
  ASSERT_NE(reply.raw.events, nullptr);
  bool done = false;
  std::string first = reply.raw.events->Poll(done);
  EXPECT_NE(first.find("event: status\ndata: {"), std::string::npos);
  EXPECT_NE(first.find("event: log"), std::string::npos);
  EXPECT_FALSE(done);
  EXPECT_EQ(reply.raw.events->Poll(done), "");  // nothing changed
  auto task = h.Lease();
  h.Worker("POST", "/v1/worker/tasks/" + task["id"].get<std::string>() + "/heartbeat",
           {{"lease_id", task["lease_id"]}, {"progress", 0.5}, {"log", {"matching 3 of 6"}}});
  std::string next = reply.raw.events->Poll(done);
  EXPECT_NE(next.find("matching 3 of 6"), std::string::npos);
  EXPECT_NE(next.find("\"progress\":50.0"), std::string::npos) << next;
  h.Call("DELETE", "/jobs/" + job);
  std::string last = reply.raw.events->Poll(done);
  EXPECT_NE(last.find("\"status\":\"dismissed\""), std::string::npos);
  EXPECT_TRUE(done);
  auto log = h.Call("GET", "/jobs/" + job + "/log");
  EXPECT_EQ(log.content_type, "text/plain; charset=utf-8");
  EXPECT_NE(log.body.find("validate#0: matching 3 of 6"), std::string::npos);
}

}  // namespace
}  // namespace citymesh::server

namespace citymesh::server {
namespace {

// Random mutations of valid requests: every answer is a well-formed status, every error is
// problem+json, and the data stored before stays readable.
TEST(Router, RandomRequestsNeverBreakTheApp) {
  Harness h;
  std::string kept = h.ReadyDataset();  // never a target: must come through untouched
  std::string dataset = h.CreateDataset();
  std::string job = h.Submit({{"stages", {"validate"}}});
  std::vector<std::string> targets = {"/v1/datasets",
                                      "/v1/datasets/" + dataset,
                                      "/v1/datasets/" + dataset + "/files/images/b.jpg",
                                      "/v1/datasets/" + dataset + "/archive",
                                      "/v1/datasets/" + dataset + "/commit",
                                      "/processes/reconstruct/execution",
                                      "/jobs/" + job,
                                      "/jobs/" + job + "/restart?from=",
                                      "/jobs?limit=",
                                      "/v1/worker/lease",
                                      "/v1/worker/tasks/x/heartbeat",
                                      "/jobs/" + job + "/artifacts/",
                                      "/v1/worker/tasks/x/outputs/a"};
  std::vector<std::string> methods = {"GET", "POST", "PUT", "DELETE", "HEAD", "PATCH"};
  std::vector<std::string> bodies = {"",
                                     "{}",
                                     "[]",
                                     "null",
                                     "{\"dataset\": 5}",
                                     Harness::Block().dump(),
                                     "{\"worker\": [1]}",
                                     "{\"lease_id\": {}}",
                                     std::string(3000, '{')};
  std::vector<std::string> noise = {"%", "%00",        "/..",     "//",       "\\",
                                    "?", "&offset=-5", "%2e%2e/", "\xff\xfe", "x"};
  uint32_t seed = 12345;
  auto next = [&] {
    seed = seed * 1664525u + 1013904223u;
    return seed >> 8;
  };
  for (int i = 0; i < 3000; ++i) {
    std::string target = targets[next() % targets.size()];
    if (next() % 2) target += noise[next() % noise.size()];
    std::string body = bodies[next() % bodies.size()];
    if (next() % 4 == 0 && !body.empty()) body[next() % body.size()] = static_cast<char>(next());
    std::map<std::string, std::string> headers;
    if (next() % 5 == 0)
      headers["content-range"] = "bytes " + std::to_string(next() % 100) + "-3/9";
    const std::string* token = next() % 7 == 0 ? &h.worker() : &h.user();
    auto r = h.Call(methods[next() % methods.size()], target, body, headers, token);
    ASSERT_GE(r.status, 200) << target;
    ASSERT_LT(r.status, 500) << target << " " << r.body;
    if (r.status >= 400) {
      ASSERT_EQ(r.content_type, "application/problem+json") << target;
    }
  }
  auto intact = h.Call("GET", "/v1/datasets/" + kept);
  ASSERT_EQ(intact.status, 200);
  EXPECT_EQ(intact.json()["status"], "ready");
  EXPECT_EQ(*ReadFileToString(h.dir() / "datasets" / kept / "files" / "images" / "a.jpg"),
            Harness::ImageA());
}

}  // namespace
}  // namespace citymesh::server
