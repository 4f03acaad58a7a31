#include <gtest/gtest.h>

#include <fstream>
#include <vector>

#include "server/app/test_util.h"

namespace citymesh::server {
namespace {
using testing::Harness;

std::string Range(size_t start, size_t end, size_t total) {
  return "bytes " + std::to_string(start) + "-" + std::to_string(end) + "/" + std::to_string(total);
}

TEST(Uploads, ChunksResumeFromTheStoredOffset) {
  Harness h;
  std::string id = h.CreateDataset();
  std::string a = Harness::ImageA();
  std::string target = "/v1/datasets/" + id + "/files/images/a.jpg";
  auto first =
      h.Call("PUT", target, a.substr(0, 4000), {{"content-range", Range(0, 3999, a.size())}});
  ASSERT_EQ(first.status, 200) << first.body;
  EXPECT_EQ(first.json()["stored_bytes"], 4000);
  EXPECT_EQ(first.json()["complete"], false);
  auto head = h.Call("HEAD", target);
  EXPECT_EQ(head.header("Upload-Offset"), "4000");
  EXPECT_EQ(head.header("X-Upload-Complete"), "false");
  // A chunk beyond the stored offset is refused, naming the offset.
  auto gap = h.Call("PUT", target, a.substr(6000),
                    {{"content-range", Range(6000, a.size() - 1, a.size())}});
  EXPECT_EQ(gap.status, 409);
  EXPECT_EQ(gap.json()["stored_bytes"], 4000);
  EXPECT_EQ(gap.json()["field"], "images/a.jpg");
  // The same chunk twice is harmless; an overlapping one skips what is stored.
  EXPECT_EQ(h.Call("PUT", target, a.substr(0, 4000), {{"content-range", Range(0, 3999, a.size())}})
                .status,
            200);
  auto rest = h.Call("PUT", target, a.substr(2000),
                     {{"content-range", Range(2000, a.size() - 1, a.size())}});
  ASSERT_EQ(rest.status, 200) << rest.body;
  EXPECT_EQ(rest.json()["complete"], true);
  EXPECT_EQ(rest.json()["sha256"], Sha256Hex(a));
  auto stored = ReadFileToString(h.dir() / "datasets" / id / "files" / "images" / "a.jpg");
  ASSERT_TRUE(stored.ok());
  EXPECT_EQ(*stored, a);
  // Re-sending a finished file is a no-op.
  auto again = h.Call("PUT", target, a);
  EXPECT_EQ(again.status, 200);
  EXPECT_EQ(again.json()["complete"], true);
}

TEST(Uploads, Sha256MismatchDiscardsTheStoredPart) {
  Harness h;
  std::string id = h.CreateDataset();
  std::string target = "/v1/datasets/" + id + "/files/images/a.jpg";
  std::string wrong(10000, 'x');
  auto r = h.Call("PUT", target, wrong);
  EXPECT_EQ(r.status, 422);
  EXPECT_EQ(r.json()["type"], "urn:citymesh:problem:sha256-mismatch");
  EXPECT_EQ(r.json()["field"], "images/a.jpg");
  EXPECT_EQ(h.Call("HEAD", target).header("Upload-Offset"), "0");
  // A header that disagrees with the manifest is refused before anything is stored.
  auto header =
      h.Call("PUT", target, Harness::ImageA(), {{"x-content-sha256", std::string(64, 'f')}});
  EXPECT_EQ(header.status, 422);
  EXPECT_EQ(h.Call("PUT", target, Harness::ImageA()).status, 200);
}

TEST(Uploads, HeaderShaIsVerifiedAndForgottenWhenWrong) {
  Harness h;
  std::string id = h.CreateDataset();
  std::string target = "/v1/datasets/" + id + "/files/images/b.jpg";  // no sha in the manifest
  std::string b = Harness::ImageB();
  auto chunk = h.Call(
      "PUT", target, b.substr(0, 1000),
      {{"content-range", Range(0, 999, b.size())}, {"x-content-sha256", std::string(64, '0')}});
  ASSERT_EQ(chunk.status, 200);
  auto last = h.Call("PUT", target, b.substr(1000),
                     {{"content-range", Range(1000, b.size() - 1, b.size())}});
  EXPECT_EQ(last.status, 422) << last.body;  // the announced hash was remembered
  auto fixed = h.Call("PUT", target, b, {{"x-content-sha256", Sha256Hex(b)}});
  EXPECT_EQ(fixed.status, 200) << fixed.body;
  EXPECT_EQ(fixed.json()["complete"], true);
}

TEST(Uploads, InterruptedBodyKeepsWhatArrivedAndStartupTrustsTheFile) {
  Harness h;
  std::string id = h.CreateDataset();
  std::string a = Harness::ImageA();
  Request head;
  head.method = "PUT";
  head.target = "/v1/datasets/" + id + "/files/images/a.jpg";
  head.headers = {{"authorization", "Bearer " + h.user()}};
  head.content_length = a.size();
  auto opened = h.app().OpenSink(head);
  ASSERT_NE(opened.sink, nullptr) << opened.response.body;
  ASSERT_TRUE(opened.sink->Write(a.data(), 3000).ok());
  opened.sink->Abort();  // the connection broke after 3000 bytes
  opened.sink.reset();
  EXPECT_EQ(h.Call("HEAD", head.target).header("Upload-Offset"), "3000");

  // kill -9 mid-chunk: bytes reached the .part file but their length was never recorded.
  head.headers["content-range"] = Range(3000, a.size() - 1, a.size());
  head.content_length = a.size() - 3000;
  auto again = h.app().OpenSink(head);
  ASSERT_NE(again.sink, nullptr);
  ASSERT_TRUE(again.sink->Write(a.data() + 3000, 2000).ok());
  // Abandoned on purpose: no Finish, no Abort, no destructor, as after SIGKILL. Kept reachable
  // from a global so LeakSanitizer (make test-asan) does not count it as a leak.
  static auto* killed_sinks = new std::vector<BodySink*>;
  killed_sinks->push_back(again.sink.release());
  h.Reopen();
  EXPECT_EQ(h.Call("HEAD", head.target).header("Upload-Offset"), "5000");
  auto rest = h.Call("PUT", head.target, a.substr(5000),
                     {{"content-range", Range(5000, a.size() - 1, a.size())}});
  ASSERT_EQ(rest.status, 200) << rest.body;
  EXPECT_EQ(rest.json()["complete"], true);
  EXPECT_EQ(rest.json()["sha256"], Sha256Hex(a));
  // The chunk hash lived in the old process: this file was hashed from disk.
  EXPECT_EQ(h.app().datasets().rehashed_bytes(), static_cast<int64_t>(a.size()));
  EXPECT_NE(h.Call("GET", "/metrics").body.find("citymesh_upload_rehashed_bytes_total " +
                                                 std::to_string(a.size())),
            std::string::npos);
}

// Pieces of 1 MiB and more are hashed on a helper thread while they are written, and every
// 8 MiB writeback is started and the pages dropped: the stored bytes and the sha256 must be
// exactly those of a serial upload, for whole files, resumed ones and wrong hashes alike.
TEST(Uploads, LargePiecesAreHashedAndStoredExactly) {
  Harness h;
  std::string id = h.CreateDataset();
  std::string big(int64_t{21} << 20, '\0');
  uint32_t state = 12345;
  for (char& c : big) {
    state = state * 1664525u + 1013904223u;
    c = static_cast<char>(state >> 24);
  }
  std::string target = "/v1/datasets/" + id + "/files/images/b.jpg";
  auto put = [&](size_t start, size_t end, const std::string& sha) {
    Request head;
    head.method = "PUT";
    head.target = target;
    head.headers = {{"authorization", "Bearer " + h.user()},
                    {"content-range", Range(start, end - 1, big.size())},
                    {"x-content-sha256", sha}};
    head.content_length = end - start;
    auto opened = h.app().OpenSink(head);
    EXPECT_NE(opened.sink, nullptr) << opened.response.body;
    if (opened.sink == nullptr) return opened.response;
    // Uneven pieces: large ones (parallel hash) and small ones (inline) mixed.
    size_t offset = start;
    for (size_t i = 0; offset < end; ++i) {
      size_t piece = std::min(end - offset, i % 3 == 2 ? size_t{1000} : (size_t{1} << 20) + 17);
      EXPECT_TRUE(opened.sink->Write(big.data() + offset, piece).ok());
      offset += piece;
    }
    return opened.sink->Finish();
  };
  // A wrong hash discards the part even after a large, parallel-hashed body.
  auto wrong = put(0, big.size(), std::string(64, '0'));
  EXPECT_EQ(wrong.status, 422) << wrong.body;
  EXPECT_EQ(h.Call("HEAD", target).header("Upload-Offset"), "0");

  std::string sha = Sha256Hex(big);
  size_t cut = (size_t{9} << 20) + 333;
  auto first = put(0, cut, sha);
  ASSERT_EQ(first.status, 200) << first.body;
  EXPECT_EQ(h.Call("HEAD", target).header("Upload-Offset"), std::to_string(cut));
  auto rest = put(cut, big.size(), sha);  // resumed: the first chunk's hash goes on
  ASSERT_EQ(rest.status, 200) << rest.body;
  EXPECT_EQ(h.app().datasets().rehashed_bytes(), 0) << "the file was read back to hash it";
  auto json = nlohmann::json::parse(rest.body);
  EXPECT_EQ(json["complete"], true);
  EXPECT_EQ(json["sha256"], sha);
  auto stored = ReadFileToString(h.dir() / "datasets" / id / "files" / "images" / "b.jpg");
  ASSERT_TRUE(stored.ok());
  EXPECT_TRUE(*stored == big);

  // The whole file in one request: the hash is computed while the body is written.
  std::string id2 = h.CreateDataset();
  target = "/v1/datasets/" + id2 + "/files/images/b.jpg";
  auto whole = put(0, big.size(), sha);
  ASSERT_EQ(whole.status, 200) << whole.body;
  EXPECT_EQ(nlohmann::json::parse(whole.body)["sha256"], sha);
  stored = ReadFileToString(h.dir() / "datasets" / id2 / "files" / "images" / "b.jpg");
  ASSERT_TRUE(stored.ok());
  EXPECT_TRUE(*stored == big);
}

TEST(Uploads, RefusesUnknownAndHostilePaths) {
  Harness h;
  std::string id = h.CreateDataset();
  std::string base = "/v1/datasets/" + id + "/files/";
  EXPECT_EQ(h.Call("PUT", base + "images/c.jpg", "x").status, 404);
  for (const char* bad : {"..%2F..%2Fetc%2Fpasswd", "images/..%2F..%2Fx", "%2Fetc%2Fpasswd",
                          "images%00/a.jpg", "images//a.jpg", "images%5Ca.jpg", "%zz"}) {
    auto r = h.Call("PUT", base + bad, "x");
    EXPECT_EQ(r.status, 400) << bad << " " << r.body;
    EXPECT_EQ(r.content_type, "application/problem+json");
  }
  EXPECT_FALSE(std::filesystem::exists(h.dir() / ".." / "etc"));
  auto range = h.Call("PUT", base + "images/a.jpg", "abc", {{"content-range", "bytes 5-1/10"}});
  EXPECT_EQ(range.status, 400);
  auto size = h.Call("PUT", base + "images/a.jpg", "abc", {{"content-range", "bytes 0-2/4"}});
  EXPECT_EQ(size.status, 200);
  auto longer = h.Call("PUT", base + "images/a.jpg", "abcdef", {{"content-range", "bytes 3-8/4"}});
  EXPECT_EQ(longer.status, 400);
}

TEST(Uploads, CommitNamesMissingFilesAndDeleteRemovesEverything) {
  Harness h;
  std::string id = h.CreateDataset();
  auto commit = h.Call("POST", "/v1/datasets/" + id + "/commit");
  EXPECT_EQ(commit.status, 409);
  EXPECT_EQ(commit.json()["missing"].size(), 2u);
  EXPECT_EQ(commit.json()["field"], "images/a.jpg");
  h.Call("PUT", "/v1/datasets/" + id + "/files/images/a.jpg", Harness::ImageA());
  h.Call("PUT", "/v1/datasets/" + id + "/files/images/b.jpg", Harness::ImageB());
  ASSERT_EQ(h.Call("POST", "/v1/datasets/" + id + "/commit").json()["status"], "ready");
  // A committed dataset takes no more data, but a finished file's resend stays a no-op.
  EXPECT_EQ(h.Call("PUT", "/v1/datasets/" + id + "/files/images/a.jpg", Harness::ImageA()).status,
            200);
  auto manifest = h.Call("GET", "/v1/datasets/" + id + "/manifest");
  EXPECT_EQ(manifest.status, 200);
  EXPECT_EQ(nlohmann::json::parse(manifest.file_bytes())["name"], "test");
  EXPECT_EQ(h.Call("DELETE", "/v1/datasets/" + id).status, 204);
  EXPECT_EQ(h.Call("GET", "/v1/datasets/" + id).status, 404);
  EXPECT_FALSE(std::filesystem::exists(h.dir() / "datasets" / id));
}

TEST(Uploads, DeleteIsRefusedWhileAJobRuns) {
  Harness h;
  std::string dataset = h.ReadyDataset();
  auto job = h.Json("POST", "/processes/reconstruct/execution", {{"dataset", dataset}});
  ASSERT_EQ(job.status, 201);
  EXPECT_EQ(h.Call("DELETE", "/v1/datasets/" + dataset).status, 409);
}

TEST(Uploads, TheTenantByteQuotaRefusesWhatDoesNotFitAndKeepsWhatDid) {
  ServerConfig config;
  config.tenant_max_bytes = 12000;  // block.json (< 2000 bytes) + a.jpg (10000) fit; b.jpg not
  Harness h(config);
  std::string id = h.CreateDataset();
  std::string base = "/v1/datasets/" + id + "/files/images/";
  EXPECT_EQ(h.Call("PUT", base + "a.jpg", Harness::ImageA()).status, 200);
  auto refused = h.Call("PUT", base + "b.jpg", Harness::ImageB());
  EXPECT_EQ(refused.status, 413) << refused.body;
  EXPECT_NE(refused.body.find("quota-exceeded"), std::string::npos) << refused.body;
  // Chunks without a declared total: the one that would pass the quota is refused, the
  // acknowledged ones before it stay.
  EXPECT_EQ(h.Call("PUT", base + "b.jpg", Harness::ImageB().substr(0, 300),
                   {{"content-range", "bytes 0-299/*"}})
                .status,
            200);
  auto chunked = h.Call("PUT", base + "b.jpg", Harness::ImageB().substr(300, 3700),
                        {{"content-range", "bytes 300-3999/*"}});
  EXPECT_EQ(chunked.status, 413) << chunked.body;
  EXPECT_EQ(h.Call("HEAD", base + "b.jpg").header("Upload-Offset"), "300");
  // What was stored before is intact, and another tenant has its own quota.
  auto files = h.Call("GET", "/v1/datasets/" + id).json()["files"];
  bool a_complete = false;
  for (const auto& f : files) a_complete |= f["path"] == "images/a.jpg" && f["complete"] == true;
  EXPECT_TRUE(a_complete) << files.dump();
  auto theirs = h.Json("POST", "/v1/datasets", Harness::Block(), &h.other());
  ASSERT_EQ(theirs.status, 201);
  EXPECT_EQ(h.Call("PUT",
                   "/v1/datasets/" + theirs.json()["id"].get<std::string>() + "/files/images/a.jpg",
                   Harness::ImageA(), {}, &h.other())
                .status,
            200);
}

TEST(Uploads, AFileFinishedButNotRecordedBeforeACrashIsFinishedByItsLastByteAgain) {
  Harness h;
  std::string id = h.CreateDataset();
  std::string a = Harness::ImageA();
  std::string target = "/v1/datasets/" + id + "/files/images/a.jpg";
  ASSERT_EQ(h.Call("PUT", target, a).status, 200);
  // The crash window: the part was renamed to its final name, the row not yet updated.
  ASSERT_TRUE(h.app()
                  .store()
                  .Write([&](Conn& c) {
                    c.Prepare("UPDATE files SET complete = 0, sha256 = NULL WHERE path = ?")
                        .BindAll("images/a.jpg")
                        .Run();
                    return absl::OkStatus();
                  })
                  .ok());
  h.Reopen();
  auto head = h.Call("HEAD", target);
  EXPECT_EQ(head.header("Upload-Offset"), std::to_string(a.size()));  // nothing forgotten
  EXPECT_EQ(head.header("X-Upload-Complete"), "false");
  std::string last = std::to_string(a.size() - 1);
  auto put =
      h.Call("PUT", target, a.substr(a.size() - 1),
             {{"content-range", "bytes " + last + "-" + last + "/" + std::to_string(a.size())}});
  ASSERT_EQ(put.status, 200) << put.body;
  EXPECT_EQ(put.json()["complete"], true) << put.body;
  EXPECT_EQ(put.json()["sha256"], Sha256Hex(a));
}

}  // namespace
}  // namespace citymesh::server
