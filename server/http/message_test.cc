#include "server/http/message.h"

#include <gtest/gtest.h>

namespace citymesh::server {
namespace {

TEST(Message, ProblemResponseCarriesStatusTypeAndField) {
  Response r = ProblemResponse(HttpError(422, "sha256-mismatch", "bad hash", "images/a.jpg"));
  EXPECT_EQ(r.status, 422);
  EXPECT_EQ(r.content_type, "application/problem+json");
  auto body = nlohmann::json::parse(r.body);
  EXPECT_EQ(body["type"], "urn:citymesh:problem:sha256-mismatch");
  EXPECT_EQ(body["status"], 422);
  EXPECT_EQ(body["field"], "images/a.jpg");
  EXPECT_EQ(body["detail"], "bad hash");
}

TEST(Message, InternalErrorsHideTheirCause) {
  Response r = ProblemResponse(absl::InternalError("sqlite: disk I/O error at /secret/path"));
  EXPECT_EQ(r.status, 500);
  EXPECT_EQ(r.body.find("/secret/path"), std::string::npos);
}

TEST(Message, PercentDecodeAndQuery) {
  EXPECT_EQ(*PercentDecode("a%2Fb%20c"), "a/b c");
  EXPECT_FALSE(PercentDecode("%zz").has_value());
  EXPECT_FALSE(PercentDecode("abc%4").has_value());
  EXPECT_EQ(*PercentDecode("x%00y"), std::string("x\0y", 3));
  std::string path;
  std::map<std::string, std::string> query;
  SplitTarget("/jobs?status=running&limit=5&x", path, query);
  EXPECT_EQ(path, "/jobs");
  EXPECT_EQ(query["status"], "running");
  EXPECT_EQ(query["limit"], "5");
  EXPECT_EQ(query.count("x"), 1u);
}

}  // namespace
}  // namespace citymesh::server
