#include "cli/progress_bar.h"

#include <cstdio>

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace citymesh::cli {
namespace {
using ::testing::ElementsAre;
using ::testing::HasSubstr;

TEST(FormatBytes, PicksTheUnit) {
  EXPECT_EQ(FormatBytes(0), "0 B");
  EXPECT_EQ(FormatBytes(1023), "1023 B");
  EXPECT_EQ(FormatBytes(1536), "1.5 KiB");
  EXPECT_EQ(FormatBytes(12ull << 20), "12.0 MiB");
  EXPECT_EQ(FormatBytes(3ull << 30), "3.00 GiB");
}

TEST(FormatBar, FillsProportionally) {
  EXPECT_EQ(FormatBar(0, 10), "[----------]   0%");
  EXPECT_EQ(FormatBar(0.5, 10), "[#####-----]  50%");
  EXPECT_EQ(FormatBar(1, 10), "[##########] 100%");
  EXPECT_EQ(FormatBar(2, 4), "[####] 100%");
  EXPECT_EQ(FormatBar(std::nan(""), 4), "[----]   0%");
}

TEST(FormatTransferLine, ShowsBytesRateAndFiles) {
  EXPECT_EQ(FormatTransferLine("upload", 4ull << 20, 8ull << 20, 2.0, 1, 3, 10),
            "upload [#####-----]  50%  4.0 MiB / 8.0 MiB  2.0 MiB/s  1/3 files");
  // No bytes to send (everything stored already) counts by files.
  EXPECT_THAT(FormatTransferLine("upload", 0, 0, 0, 2, 2, 4), HasSubstr("[####] 100%"));
}

TEST(FormatJobLines, OneLinePerStage) {
  nlohmann::json job = {
      {"jobID", "j1"},
      {"status", "running"},
      {"progress", 40},
      {"stages",
       {{{"name", "validate"}, {"status", "successful"}, {"progress", 100}, {"tasks", 1}},
        {{"name", "testing_sleep"},
         {"status", "running"},
         {"progress", 25},
         {"tasks", 4},
         {"tasks_done", 1},
         {"message", "sleeping"}}}}};
  EXPECT_THAT(FormatJobLines(job, 4),
              ElementsAre("job j1           [#---]  40%  running",
                          "  validate       [####] 100%  successful",
                          "  testing_sleep  [#---]  25%  running  1/4 tasks  sleeping"));
  // Missing members do not throw.
  EXPECT_EQ(FormatJobLines(nlohmann::json::object(), 4).size(), 1u);
}

std::string Captured(std::FILE* file) {
  std::rewind(file);
  std::string text;
  char buffer[4096];
  size_t n;
  while ((n = std::fread(buffer, 1, sizeof(buffer), file)) > 0) text.append(buffer, n);
  return text;
}

TEST(JobBoard, OnAPipePrintsOnlyChanges) {
  std::FILE* file = std::tmpfile();
  JobBoard board(file, /*interactive=*/false);
  nlohmann::json job = {
      {"jobID", "j"},
      {"status", "running"},
      {"stages", {{{"name", "validate"}, {"status", "running"}, {"progress", 10}}}}};
  board.Update(job);
  board.Update(job);  // no change: no line
  job["stages"][0]["progress"] = 15;
  board.Update(job);  // same decile: no line
  job["stages"][0]["progress"] = 100;
  job["stages"][0]["status"] = "successful";
  board.Update(job);
  board.Log("warning: something");
  std::string text = Captured(file);
  std::fclose(file);
  EXPECT_EQ(text,
            "  validate       [##------------------]  10%  running\n"
            "  validate       [####################] 100%  successful\n"
            "warning: something\n");
}

TEST(TransferProgress, PlainLinesWhenNotATerminal) {
  std::FILE* file = std::tmpfile();
  TransferProgress progress(file, false, "upload", 100, 2);
  progress.AddBytes(50);  // first render
  progress.AddBytes(50);  // throttled
  progress.FileDone();
  progress.FileDone();
  progress.Finish();
  std::string text = Captured(file);
  std::fclose(file);
  EXPECT_THAT(text, HasSubstr("upload [##########----------]  50%  50 B / 100 B"));
  EXPECT_THAT(text, HasSubstr("100%  100 B / 100 B"));
  EXPECT_THAT(text, HasSubstr("2/2 files\n"));
  EXPECT_EQ(text.find('\r'), std::string::npos);
}

}  // namespace
}  // namespace citymesh::cli
