#include "api/problem.h"

#include <gtest/gtest.h>

#include "api/schemas.h"

namespace citymesh::api {
namespace {

TEST(ProblemTest, FromStatusMapsCodes) {
  EXPECT_EQ(FromStatus(absl::InvalidArgumentError("x")).status, 400);
  EXPECT_EQ(FromStatus(absl::UnauthenticatedError("x")).status, 401);
  EXPECT_EQ(FromStatus(absl::PermissionDeniedError("x")).status, 403);
  EXPECT_EQ(FromStatus(absl::NotFoundError("x")).status, 404);
  EXPECT_EQ(FromStatus(absl::FailedPreconditionError("x")).status, 409);
  EXPECT_EQ(FromStatus(absl::OutOfRangeError("x")).status, 416);
  EXPECT_EQ(FromStatus(absl::UnavailableError("x")).status, 503);
  EXPECT_EQ(FromStatus(absl::InternalError("x")).status, 500);
}

TEST(ProblemTest, PayloadsOverrideAndCarryTheField) {
  absl::Status s = absl::InvalidArgumentError("/images/3/sensor: unknown sensor 'mms-9'");
  s = WithField(s, "/images/3/sensor");
  EXPECT_EQ(FieldOf(s), "/images/3/sensor");
  s = WithHttpStatus(s, 422);
  s = WithProblemType(s, "sha256-mismatch");
  s = WithExtra(s, {{"stored_bytes", 0}});
  s = WithExtra(s, {{"expected", "abc"}});
  Problem p = FromStatus(s);
  EXPECT_EQ(p.status, 422);
  EXPECT_EQ(p.type_slug, "sha256-mismatch");
  EXPECT_EQ(p.field, "/images/3/sensor");
  EXPECT_EQ(p.detail, "/images/3/sensor: unknown sensor 'mms-9'");
  nlohmann::json j = p.ToJson();
  EXPECT_EQ(j["type"], "urn:citymesh:problem:sha256-mismatch");
  EXPECT_EQ(j["stored_bytes"], 0);
  EXPECT_EQ(j["expected"], "abc");
  EXPECT_TRUE(ValidateAgainstSchema("problem", j).ok());
  EXPECT_EQ(FieldOf(absl::OkStatus()), "");
  EXPECT_TRUE(WithField(absl::OkStatus(), "/x").ok());
}

TEST(ProblemTest, NoFieldIsNull) {
  nlohmann::json j = FromStatus(absl::NotFoundError("no dataset 'x'")).ToJson();
  EXPECT_TRUE(j["field"].is_null());
  EXPECT_EQ(j["title"], "Not found");
  EXPECT_TRUE(ValidateAgainstSchema("problem", j).ok()) << j.dump();
}

TEST(ProblemTest, ClientSideRoundTrip) {
  Problem p;
  p.status = 409;
  p.type_slug = "upload-offset";
  p.title = "Chunk beyond the stored offset";
  p.detail = "chunk starts at 100, 40 bytes stored";
  p.field = "images/uav/0001.jpg";
  p.extra = {{"stored_bytes", 40}};
  absl::StatusOr<Problem> parsed = ProblemFromJson(p.ToJson());
  ASSERT_TRUE(parsed.ok());
  EXPECT_EQ(parsed->ToJson(), p.ToJson());
  absl::Status s = ToStatus(*parsed);
  EXPECT_EQ(s.code(), absl::StatusCode::kFailedPrecondition);
  Problem back = FromStatus(s);
  back.title = p.title;  // titles come from the code on the server side
  EXPECT_EQ(back.ToJson(), p.ToJson());
  EXPECT_FALSE(ProblemFromJson(nlohmann::json::array()).ok());
}

}  // namespace
}  // namespace citymesh::api
