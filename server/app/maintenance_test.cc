#include "server/app/maintenance.h"

#include <gtest/gtest.h>

#include <fstream>
#include <set>

#include "server/app/test_util.h"

namespace citymesh::server {
namespace {
namespace fs = std::filesystem;
using testing::Harness;

std::set<std::string> Kinds(const FsckReport& report) {
  std::set<std::string> kinds;
  for (const FsckProblem& p : report.problems) kinds.insert(p.kind);
  return kinds;
}

FsckReport Check(Harness& h, FsckOptions options = {}) {
  auto report = Fsck(h.app().store(), BlobLayout(h.dir()), options);
  EXPECT_TRUE(report.ok()) << report.status();
  return report.ok() ? *report : FsckReport{};
}

void WriteFile(const fs::path& path, const std::string& bytes) {
  fs::create_directories(path.parent_path());
  std::ofstream(path, std::ios::binary) << bytes;
}

// A successful one-stage job whose task uploaded `bytes` as artifact `name`.
std::string JobWithArtifact(Harness& h, const std::string& name, const std::string& bytes) {
  std::string job = h.Submit({{"stages", {"validate"}}});
  nlohmann::json task = h.Lease();
  EXPECT_FALSE(task.is_null());
  std::string base = "/v1/worker/tasks/" + task["id"].get<std::string>();
  auto put = h.Call("PUT", base + "/outputs/" + name, bytes,
                    {{"x-lease-id", task["lease_id"]}, {"x-content-sha256", Sha256Hex(bytes)}},
                    &h.worker());
  EXPECT_EQ(put.status, 201) << put.body;
  nlohmann::json outputs = {{{"name", name}, {"sha256", Sha256Hex(bytes)}, {"size", bytes.size()}}};
  auto done =
      h.Worker("POST", base + "/complete", {{"lease_id", task["lease_id"]}, {"outputs", outputs}});
  EXPECT_EQ(done.status, 200) << done.body;
  EXPECT_EQ(h.Status(job)["status"], "successful");
  return job;
}

std::string ArtifactBlob(Harness& h, const std::string& job, const std::string& name) {
  std::string blob;
  EXPECT_TRUE(h.app()
                  .store()
                  .Read([&](Conn& c) {
                    auto s = c.Prepare(
                                  "SELECT blob_path FROM artifacts WHERE job_id = ? AND "
                                  "name = ?")
                                 .BindAll(job, name);
                    if (s.Step()) blob = s.Text(0);
                    return absl::OkStatus();
                  })
                  .ok());
  return blob;
}

TEST(Fsck, AFreshDataDirectoryChecksClean) {
  Harness h;
  std::string job = JobWithArtifact(h, "validate.json", "{\"ok\": true}");
  FsckReport report = Check(h, {.repair = false, .deep = true});
  EXPECT_TRUE(report.clean()) << report.ToJson().dump(2);
  EXPECT_TRUE(report.problems.empty()) << report.ToJson().dump(2);
  EXPECT_EQ(report.integrity_check, "ok");
  EXPECT_EQ(report.files_checked, 3);  // block.json, a.jpg, b.jpg
  EXPECT_EQ(report.artifacts_checked, 1);
  EXPECT_GT(report.bytes_hashed, 15000);
  // Blob paths are stored relative to the data directory, so the directory can move.
  EXPECT_EQ(ArtifactBlob(h, job, "validate.json"), "jobs/" + job + "/artifacts/validate.json");
}

TEST(Fsck, FindsLostFilesAndOrphansAndRepairsWithoutLosingAcknowledgedData) {
  Harness h;
  std::string job = JobWithArtifact(h, "validate.json", "{\"ok\": true}");
  std::string dataset = h.Status(job)["dataset"];
  BlobLayout layout(h.dir());
  fs::remove(layout.DatasetFile(dataset, "images/a.jpg"));
  fs::resize_file(layout.Resolve(ArtifactBlob(h, job, "validate.json")), 3);
  WriteFile(layout.DatasetFile(dataset, "stray.bin"), "x");
  WriteFile(layout.JobDir("no-such-job") / "artifacts" / "model.glb", "glb");

  FsckReport found = Check(h);
  EXPECT_FALSE(found.clean());
  EXPECT_EQ(Kinds(found),
            (std::set<std::string>{"file-missing", "artifact-size", "orphan-file", "orphan-dir"}))
      << found.ToJson().dump(2);
  // Checking changes nothing.
  EXPECT_TRUE(fs::exists(layout.DatasetFile(dataset, "stray.bin")));
  EXPECT_EQ(h.Status(job)["status"], "successful");

  FsckReport repaired = Check(h, {.repair = true, .deep = false});
  EXPECT_TRUE(repaired.clean()) << repaired.ToJson().dump(2);
  EXPECT_FALSE(fs::exists(layout.DatasetFile(dataset, "stray.bin")));
  EXPECT_FALSE(fs::exists(layout.JobDir("no-such-job")));
  h.Reopen();  // --repair runs with the server stopped; it starts again afterwards
  // The job with the lost artifact fails, naming the stage to restart from ...
  nlohmann::json status = h.Status(job);
  EXPECT_EQ(status["status"], "failed");
  EXPECT_NE(status["message"].get<std::string>().find("restart the job from stage 'validate'"),
            std::string::npos)
      << status.dump();
  // ... and the lost image is expected again: upload it, commit, and the dataset is whole.
  EXPECT_EQ(h.Call("GET", "/v1/datasets/" + dataset).json()["status"], "uploading");
  EXPECT_EQ(
      h.Call("PUT", "/v1/datasets/" + dataset + "/files/images/a.jpg", Harness::ImageA()).status,
      200);
  EXPECT_EQ(h.Call("POST", "/v1/datasets/" + dataset + "/commit").status, 200);
  FsckReport after = Check(h, {.repair = false, .deep = true});
  EXPECT_TRUE(after.problems.empty()) << after.ToJson().dump(2);
}

TEST(Fsck, DeepCheckFindsSilentCorruptionOfTheSameSize) {
  Harness h;
  std::string dataset = h.ReadyDataset();
  BlobLayout layout(h.dir());
  WriteFile(layout.DatasetFile(dataset, "images/b.jpg"), std::string(5000, 'c'));
  EXPECT_TRUE(Check(h).problems.empty());
  FsckReport deep = Check(h, {.repair = false, .deep = true});
  EXPECT_EQ(Kinds(deep), (std::set<std::string>{"file-sha256"})) << deep.ToJson().dump(2);
}

TEST(Fsck, AShortPartialUploadResumesFromWhatIsReallyThere) {
  Harness h;
  std::string dataset = h.CreateDataset();
  std::string a = Harness::ImageA();
  std::string target = "/v1/datasets/" + dataset + "/files/images/a.jpg";
  ASSERT_EQ(h.Call("PUT", target, a.substr(0, 4000),
                   {{"content-range", "bytes 0-3999/" + std::to_string(a.size())}})
                .status,
            200);
  BlobLayout layout(h.dir());
  fs::resize_file(layout.DatasetPart(dataset, "images/a.jpg"), 1500);
  FsckReport found = Check(h);
  EXPECT_EQ(Kinds(found), (std::set<std::string>{"part-short"})) << found.ToJson().dump(2);
  EXPECT_TRUE(Check(h, {.repair = true, .deep = false}).clean());
  auto head = h.Call("HEAD", target);
  EXPECT_EQ(head.header("Upload-Offset"), "1500");
  ASSERT_EQ(h.Call("PUT", target, a.substr(1500),
                   {{"content-range", "bytes 1500-" + std::to_string(a.size() - 1) + "/" +
                                          std::to_string(a.size())}})
                .status,
            200);
  EXPECT_TRUE(Check(h, {.repair = false, .deep = true}).problems.empty());
}

TEST(Backup, CopiesARunningServerAndRestoresIntoANewDirectory) {
  Harness h;
  std::string job = JobWithArtifact(h, "sfm/cameras.txt", "# cameras\n1 PINHOLE 10 10 5 5 5 5\n");
  std::string partial = h.CreateDataset();
  std::string a = Harness::ImageA();
  ASSERT_EQ(h.Call("PUT", "/v1/datasets/" + partial + "/files/images/a.jpg", a.substr(0, 3000),
                   {{"content-range", "bytes 0-2999/" + std::to_string(a.size())}})
                .status,
            200);
  fs::path root = fs::temp_directory_path() / ("citymesh-backup-" + RandomHex(6));
  fs::path backup = root / "backup", restored = root / "restored";

  auto summary = Backup(BlobLayout(h.dir()), backup);  // the harness's App stays open
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->files, 4);  // block.json + 2 images; the second dataset's block.json
  EXPECT_EQ(summary->parts, 1);
  EXPECT_EQ(summary->artifacts, 1);
  EXPECT_EQ(summary->hard_linked, 5);  // same file system: immutable files are linked
  EXPECT_FALSE(Backup(BlobLayout(h.dir()), backup).ok()) << "a backup never overwrites";

  auto report = Restore(backup, restored);
  ASSERT_TRUE(report.ok()) << report.status();
  EXPECT_TRUE(report->problems.empty()) << report->ToJson().dump(2);
  EXPECT_EQ(report->artifacts_checked, 1);
  EXPECT_EQ(report->parts_checked, 1);
  auto again = Restore(backup, restored);
  EXPECT_EQ(again.status().code(), absl::StatusCode::kAlreadyExists);

  // A server on the restored directory serves the artifact and resumes the partial upload.
  auto app = App::Open(restored, ServerConfig{}, SchedulerOptions{});
  ASSERT_TRUE(app.ok()) << app.status();
  std::string cameras;
  ASSERT_TRUE((*app)
                  ->store()
                  .Read([&](Conn& c) {
                    auto s =
                        c.Prepare("SELECT blob_path FROM artifacts WHERE job_id = ?").BindAll(job);
                    if (s.Step()) cameras = s.Text(0);
                    return absl::OkStatus();
                  })
                  .ok());
  auto bytes = ReadFileToString(BlobLayout(restored).Resolve(cameras));
  ASSERT_TRUE(bytes.ok());
  EXPECT_EQ(*bytes, "# cameras\n1 PINHOLE 10 10 5 5 5 5\n");
  EXPECT_EQ(FileSizeOrZero(BlobLayout(restored).DatasetPart(partial, "images/a.jpg")), 3000);
  // The restored copy does not share inodes with the backup: changing one leaves the other.
  fs::resize_file(BlobLayout(restored).Resolve(cameras), 1);
  EXPECT_TRUE(Check(h).problems.empty());
  std::error_code ec;
  fs::remove_all(root, ec);
}

TEST(DataDirLock, OneHolderAtATime) {
  fs::path dir = fs::temp_directory_path() / ("citymesh-lock-" + RandomHex(6));
  BlobLayout layout(dir);
  {
    auto first = DataDirLock::Acquire(layout);
    ASSERT_TRUE(first.ok()) << first.status();
    auto second = DataDirLock::Acquire(layout);
    ASSERT_FALSE(second.ok());
    EXPECT_EQ(second.status().code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_NE(std::string(second.status().message()).find("pid " + std::to_string(getpid())),
              std::string::npos)
        << second.status();
  }
  EXPECT_TRUE(DataDirLock::Acquire(layout).ok()) << "released when the holder goes";
  std::error_code ec;
  fs::remove_all(dir, ec);
}

TEST(NormaliseBlobPaths, AbsolutePathsUnderTheRootBecomeRelative) {
  Harness h;
  std::string job = JobWithArtifact(h, "validate.json", "{}");
  BlobLayout layout(h.dir());
  std::string absolute = layout.Artifact(job, "validate.json").string();
  ASSERT_TRUE(h.app()
                  .store()
                  .Write([&](Conn& c) {
                    c.Prepare("UPDATE artifacts SET blob_path = ?").BindAll(absolute).Run();
                    return absl::OkStatus();
                  })
                  .ok());
  EXPECT_TRUE(Check(h).problems.empty()) << "an absolute path still resolves";
  h.Reopen();  // the server normalises at start
  EXPECT_EQ(ArtifactBlob(h, job, "validate.json"), "jobs/" + job + "/artifacts/validate.json");
}

}  // namespace
}  // namespace citymesh::server
