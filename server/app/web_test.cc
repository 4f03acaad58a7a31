#include "server/app/web.h"

#include <gtest/gtest.h>

#include <fstream>
#include <set>

#include "server/app/test_util.h"

namespace citymesh::server {
namespace {
namespace fs = std::filesystem;
using testing::Harness;
using testing::Reply;

// A console folder as build.mjs writes it, in a temporary directory.
struct WebDir {
  WebDir() {
    dir = fs::temp_directory_path() / ("citymesh-web-" + RandomHex(6));
    fs::create_directories(dir / "draco");
    Write("index.html", "<!doctype html><title>citymesh</title>");
    Write("app.js", "console.log(1)");
    Write("draco/draco_decoder.wasm", std::string("\0asm", 4));
    Write("openapi.yaml", "openapi: 3.1.0\n");
  }
  ~WebDir() {
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
  void Write(const std::string& name, const std::string& bytes) {
    std::ofstream(dir / name, std::ios::binary) << bytes;
  }
  fs::path dir;
};

ServerConfig WithWeb(const fs::path& dir) {
  ServerConfig config = Harness::WithTestStages();
  config.web_dir = dir.string();
  return config;
}

TEST(Web, LandingPageNegotiatesConsoleHtmlOrOgcJson) {
  WebDir web;
  Harness h(WithWeb(web.dir));
  std::string none;
  Reply json = h.Call("GET", "/", "", {{"accept", "*/*"}}, &none);
  EXPECT_EQ(json.status, 200) << json.body;
  EXPECT_EQ(json.content_type, "application/json");
  EXPECT_EQ(json.header("Vary"), "Accept");
  std::set<std::string> rels;
  const nlohmann::json landing =
      json.json();  // kept: a range-for over a temporary's member dangles
  for (const auto& link : landing["links"]) rels.insert(link["rel"].get<std::string>());
  for (const char* rel :
       {"self", "service-desc", "http://www.opengis.net/def/rel/ogc/1.0/conformance",
        "http://www.opengis.net/def/rel/ogc/1.0/processes",
        "http://www.opengis.net/def/rel/ogc/1.0/job-list"}) {
    EXPECT_TRUE(rels.count(rel)) << rel << " missing in " << json.body;
  }
  // A browser's Accept header gets the console.
  Reply html =
      h.Call("GET", "/", "",
             {{"accept", "text/html,application/xhtml+xml,application/xml;q=0.9,*/*"}}, &none);
  EXPECT_EQ(html.status, 200);
  EXPECT_EQ(html.content_type, "text/html; charset=utf-8");
  EXPECT_NE(html.file_bytes().find("<title>citymesh</title>"), std::string::npos);
  EXPECT_FALSE(html.header("Content-Security-Policy").empty());
  // ?f= overrides the Accept header both ways.
  EXPECT_EQ(h.Call("GET", "/?f=json", "", {{"accept", "text/html"}}, &none).content_type,
            "application/json");
  EXPECT_EQ(h.Call("GET", "/?f=html", "", {{"accept", "application/json"}}, &none).content_type,
            "text/html; charset=utf-8");
  EXPECT_EQ(h.Call("GET", "/", "", {{"accept", "application/json, text/html"}}, &none).content_type,
            "application/json");
  EXPECT_EQ(h.Call("POST", "/", "", {}, &none).status, 405);
}

TEST(Web, ConformanceListsProcessesCoreJsonAndProcessDescription) {
  Harness h(WithWeb(WebDir().dir));
  std::string none;
  Reply r = h.Call("GET", "/conformance", "", {}, &none);
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(r.header("Access-Control-Allow-Origin"), "*");
  std::set<std::string> classes;
  const nlohmann::json conformance = r.json();
  for (const auto& c : conformance["conformsTo"]) classes.insert(c.get<std::string>());
  for (const char* c : {"core", "json", "ogc-process-description"}) {
    EXPECT_TRUE(
        classes.count(std::string("http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/") + c))
        << c;
  }
}

TEST(Web, StaticFilesHaveMediaTypesEtagsAndStayInsideTheirFolder) {
  WebDir web;
  Harness h(WithWeb(web.dir));
  std::string none;
  Reply js = h.Call("GET", "/console/app.js", "", {}, &none);
  EXPECT_EQ(js.status, 200);
  EXPECT_EQ(js.content_type, "text/javascript; charset=utf-8");
  EXPECT_EQ(js.file_bytes(), "console.log(1)");
  EXPECT_EQ(
      h.Call("GET", "/console/app.js", "", {{"if-none-match", js.header("ETag")}}, &none).status,
      304);
  EXPECT_EQ(h.Call("GET", "/console/draco/draco_decoder.wasm", "", {}, &none).content_type,
            "application/wasm");
  Reply api = h.Call("GET", "/api", "", {}, &none);
  EXPECT_EQ(api.status, 200);
  EXPECT_EQ(api.file_bytes(), "openapi: 3.1.0\n");
  EXPECT_EQ(h.Call("GET", "/console/nope.js", "", {}, &none).status, 404);
  EXPECT_EQ(h.Call("GET", "/console/../router.h", "", {}, &none).status, 400);
  EXPECT_EQ(h.Call("GET", "/console/%2e%2e/x", "", {}, &none).status, 400);
  // The API paths still need a token.
  EXPECT_EQ(h.Call("GET", "/jobs", "", {}, &none).status, 401);
}

TEST(Web, WithoutABuiltConsoleTheHtmlAnswers503AndTheLandingJsonStillWorks) {
  fs::path empty = fs::temp_directory_path() / ("citymesh-noweb-" + RandomHex(6));
  fs::create_directories(empty);
  Harness h(WithWeb(empty));
  std::string none;
  Reply html = h.Call("GET", "/?f=html", "", {}, &none);
  EXPECT_EQ(html.status, 503);
  EXPECT_NE(html.body.find("server/web"), std::string::npos) << html.body;
  EXPECT_EQ(h.Call("GET", "/", "", {}, &none).status, 200);
  fs::remove_all(empty);
}

// Completes the job's only task with these outputs.
void CompleteWith(Harness& h, const std::map<std::string, std::string>& outputs) {
  auto task = h.Lease();
  ASSERT_TRUE(task.is_object());
  std::string base = "/v1/worker/tasks/" + task["id"].get<std::string>();
  nlohmann::json listed = nlohmann::json::array();
  for (const auto& [name, bytes] : outputs) {
    ASSERT_EQ(h.Call("PUT", base + "/outputs/" + name, bytes, {{"x-lease-id", task["lease_id"]}},
                     &h.worker())
                  .status,
              201)
        << name;
    listed.push_back({{"name", name}, {"sha256", Sha256Hex(bytes)}, {"size", bytes.size()}});
  }
  Reply done =
      h.Worker("POST", base + "/complete", {{"lease_id", task["lease_id"]}, {"outputs", listed}});
  ASSERT_EQ(done.status, 200) << done.body;
}

TEST(Web, StableResultUrlsServeTheTilesetItsTilesAndTheGlbWithCorsAndRange) {
  Harness h;
  std::string job = h.Submit({{"stages", {"validate"}}});
  const std::string tileset =
      R"({"asset":{"version":"1.1"},"root":{"content":{"uri":"0/0_0.glb"}}})";
  CompleteWith(h, {{"tiles/tileset.json", tileset},
                   {"tiles/0/0_0.glb", "tile-bytes"},
                   {"model.glb", "0123456789"}});
  std::string base = "/jobs/" + job + "/results/";
  Reply t = h.Call("GET", base + "tileset.json");
  ASSERT_EQ(t.status, 200) << t.body;
  EXPECT_EQ(t.content_type, "application/json");
  EXPECT_EQ(t.header("Access-Control-Allow-Origin"), "*");
  EXPECT_EQ(t.file_bytes(), tileset);
  // The tileset's relative tile URI resolves under the same prefix.
  EXPECT_EQ(h.Call("GET", base + "0/0_0.glb").file_bytes(), "tile-bytes");
  Reply glb = h.Call("GET", base + "model.glb", "", {{"range", "bytes=2-4"}});
  EXPECT_EQ(glb.status, 206);
  EXPECT_EQ(glb.content_type, "model/gltf-binary");
  EXPECT_EQ(glb.header("Content-Range"), "bytes 2-4/10");
  EXPECT_EQ(glb.header("Access-Control-Allow-Origin"), "*");
  EXPECT_EQ(glb.file_bytes(), "234");
  // A viewer that cannot send headers passes the token in the query; without one: 401.
  std::string none;
  EXPECT_EQ(h.Call("GET", base + "tileset.json?access_token=" + h.user(), "", {}, &none).status,
            200);
  EXPECT_EQ(h.Call("GET", base + "tileset.json", "", {}, &none).status, 401);
  // Another tenant does not see it; a missing file is a 404 a portal can read (CORS).
  EXPECT_EQ(h.Call("GET", base + "tileset.json", "", {}, &h.other()).status, 404);
  Reply missing = h.Call("GET", base + "cmd.glb");
  EXPECT_EQ(missing.status, 404);
  EXPECT_EQ(missing.header("Access-Control-Allow-Origin"), "*");
  EXPECT_EQ(h.Call("GET", base + "../x").status, 400);
  EXPECT_EQ(h.Call("PUT", base + "model.glb").status, 405);
}

}  // namespace
}  // namespace citymesh::server
