#include "cli/upload_plan.h"

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace citymesh::cli {
namespace {
using ::testing::ElementsAre;
using ::testing::IsEmpty;

TEST(PlanChunks, SplitsTheRestOfTheFile) {
  EXPECT_THAT(PlanChunks(10, 0, 4), ElementsAre(Chunk{0, 4}, Chunk{4, 4}, Chunk{8, 2}));
  EXPECT_THAT(PlanChunks(8, 0, 4), ElementsAre(Chunk{0, 4}, Chunk{4, 4}));
}

TEST(PlanChunks, ResumesFromTheStoredOffset) {
  EXPECT_THAT(PlanChunks(10, 5, 4), ElementsAre(Chunk{5, 4}, Chunk{9, 1}));
  EXPECT_THAT(PlanChunks(10, 9, 4), ElementsAre(Chunk{9, 1}));
  // All stored but not finished: the last byte again, so the server finishes the file.
  EXPECT_THAT(PlanChunks(10, 10, 4), ElementsAre(Chunk{9, 1}));
  EXPECT_THAT(PlanChunks(10, 11, 4), IsEmpty());  // the caller reports the inconsistency
}

TEST(PlanChunks, EmptyFileIsOneEmptyPut) {
  EXPECT_THAT(PlanChunks(0, 0, 4), ElementsAre(Chunk{0, 0}));
  EXPECT_THAT(PlanChunks(0, 0, 0), ElementsAre(Chunk{0, 0}));
}

TEST(PlanChunks, ZeroChunkSizeMeansTheDefault) {
  EXPECT_THAT(PlanChunks(kDefaultChunkBytes + 1, 0, 0),
              ElementsAre(Chunk{0, kDefaultChunkBytes}, Chunk{kDefaultChunkBytes, 1}));
}

TEST(ContentRange, IsInclusive) {
  EXPECT_EQ(ContentRange({0, 4}, 10), "bytes 0-3/10");
  EXPECT_EQ(ContentRange({8, 2}, 10), "bytes 8-9/10");
  EXPECT_EQ(ContentRange({0, 0}, 0), "");
}

TEST(BackoffMillis, DoublesUpToTheCap) {
  EXPECT_EQ(BackoffMillis(1), 250u);
  EXPECT_EQ(BackoffMillis(2), 500u);
  EXPECT_EQ(BackoffMillis(3), 1000u);
  EXPECT_EQ(BackoffMillis(30), 8000u);
  EXPECT_EQ(BackoffMillis(0), 250u);
}

}  // namespace
}  // namespace citymesh::cli
