#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <thread>
#include <vector>

#include "server/store/blob.h"
#include "server/store/db.h"

namespace citymesh::server {
namespace {
namespace fs = std::filesystem;

fs::path TempDir(const std::string& name) {
  fs::path dir = fs::temp_directory_path() / ("citymesh-store-" + name + "-" + RandomHex(4));
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

TEST(Store, OpensInWalModeWithForeignKeys) {
  fs::path dir = TempDir("wal");
  auto store = Store::Open((dir / "db").string());
  ASSERT_TRUE(store.ok()) << store.status();
  std::string mode;
  int64_t fk = 0;
  ASSERT_TRUE((*store)->Read([&](Conn& c) {
    auto s = c.Prepare("PRAGMA journal_mode");
    if (s.Step()) mode = s.Text(0);
    auto f = c.Prepare("PRAGMA foreign_keys");
    if (f.Step()) fk = f.Int(0);
    return absl::OkStatus();
  }).ok());
  EXPECT_EQ(mode, "wal");
  EXPECT_EQ(fk, 1);
  fs::remove_all(dir);
}

TEST(Store, WriteRollsBackUnlessOk) {
  fs::path dir = TempDir("rollback");
  auto store = *Store::Open((dir / "db").string());
  ASSERT_TRUE(store->Write([](Conn& c) {
    c.Prepare("INSERT INTO tenants VALUES (?, ?)").BindAll("kept", int64_t{1}).Run();
    return absl::OkStatus();
  }).ok());
  absl::Status failed = store->Write([](Conn& c) {
    c.Prepare("INSERT INTO tenants VALUES (?, ?)").BindAll("dropped", int64_t{1}).Run();
    return absl::InvalidArgumentError("changed my mind");
  });
  EXPECT_EQ(failed.code(), absl::StatusCode::kInvalidArgument);
  // A constraint violation (duplicate key) is an error status, and rolls back too.
  absl::Status duplicate = store->Write([](Conn& c) {
    c.Prepare("INSERT INTO tenants VALUES (?, ?)").BindAll("other", int64_t{1}).Run();
    c.Prepare("INSERT INTO tenants VALUES (?, ?)").BindAll("kept", int64_t{1}).Run();
    return absl::OkStatus();
  });
  EXPECT_FALSE(duplicate.ok());
  int64_t count = 0;
  ASSERT_TRUE(store->Read([&](Conn& c) {
    auto s = c.Prepare("SELECT count(*) FROM tenants");
    if (s.Step()) count = s.Int(0);
    return absl::OkStatus();
  }).ok());
  EXPECT_EQ(count, 1);
  fs::remove_all(dir);
}

// A burst of concurrent reads opens one reader connection each; after the burst the pool keeps
// only a bounded number open, so a load spike does not leave its descriptors behind.
TEST(Store, ReaderPoolShrinksBackAfterABurst) {
  fs::path dir = TempDir("readers");
  auto store = *Store::Open((dir / "db").string());
  EXPECT_EQ(store->idle_readers(), Store::kReaderPoolSize);
  constexpr int kConcurrent = static_cast<int>(Store::kReaderPoolSize) + 3;
  std::atomic<int> inside{0};
  std::vector<std::thread> readers;
  for (int i = 0; i < kConcurrent; ++i) {
    readers.emplace_back([&] {
      EXPECT_TRUE(store->Read([&](Conn& c) {
        c.Prepare("SELECT count(*) FROM tenants").Step();
        ++inside;
        // Hold the connection until every reader has its own one open at the same time.
        while (inside.load() < kConcurrent) std::this_thread::yield();
        return absl::OkStatus();
      }).ok());
    });
  }
  for (auto& t : readers) t.join();
  EXPECT_EQ(inside.load(), kConcurrent);
  // Filled on open, back to the same size after the burst.
  EXPECT_EQ(store->idle_readers(), Store::kReaderPoolSize);
  // The pooled connections still work.
  EXPECT_TRUE(store->Read([](Conn& c) {
    c.Prepare("SELECT 1").Step();
    return absl::OkStatus();
  }).ok());
  fs::remove_all(dir);
}

TEST(Store, BusyWriterInAnotherConnectionIsRetriedNotSurfaced) {
  fs::path dir = TempDir("busy");
  auto store = *Store::Open((dir / "db").string());
  // A second connection (as `token create` in another process would) holds the write lock for
  // longer than one busy_timeout slice; the store's write must wait, then succeed.
  sqlite3* other = nullptr;
  ASSERT_EQ(sqlite3_open((dir / "db").c_str(), &other), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(other, "BEGIN IMMEDIATE; INSERT INTO tenants VALUES ('x', 1);", nullptr,
                         nullptr, nullptr),
            SQLITE_OK);
  std::thread release([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    sqlite3_exec(other, "COMMIT", nullptr, nullptr, nullptr);
  });
  absl::Status written = store->Write([](Conn& c) {
    c.Prepare("INSERT INTO tenants VALUES ('y', 2)").Run();
    return absl::OkStatus();
  });
  release.join();
  sqlite3_close(other);
  EXPECT_TRUE(written.ok()) << written;
  fs::remove_all(dir);
}

TEST(Store, RefusesADatabaseFromANewerRelease) {
  fs::path dir = TempDir("newer");
  { auto store = *Store::Open((dir / "db").string()); }
  sqlite3* db = nullptr;
  sqlite3_open((dir / "db").c_str(), &db);
  sqlite3_exec(db, "PRAGMA user_version = 999", nullptr, nullptr, nullptr);
  sqlite3_close(db);
  auto reopened = Store::Open((dir / "db").string());
  ASSERT_FALSE(reopened.ok());
  EXPECT_NE(reopened.status().message().find("newer"), std::string::npos);
  fs::remove_all(dir);
}

TEST(Blob, AtomicWriteLeavesNoTemporaryFiles) {
  fs::path dir = TempDir("atomic");
  ASSERT_TRUE(WriteFileAtomically(dir / "a" / "b.json", "{}").ok());
  EXPECT_EQ(*ReadFileToString(dir / "a" / "b.json"), "{}");
  ASSERT_TRUE(WriteFileAtomically(dir / "a" / "b.json", "[1]").ok());
  EXPECT_EQ(*ReadFileToString(dir / "a" / "b.json"), "[1]");
  int entries = 0;
  for (auto& e : fs::directory_iterator(dir / "a")) {
    (void)e;
    ++entries;
  }
  EXPECT_EQ(entries, 1);
  fs::remove_all(dir);
}

TEST(Blob, Sha256MatchesKnownVectors) {
  EXPECT_EQ(Sha256Hex(""), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  EXPECT_EQ(Sha256Hex("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  fs::path dir = TempDir("sha");
  ASSERT_TRUE(WriteFileAtomically(dir / "f", "abcdef").ok());
  EXPECT_EQ(*Sha256OfFile(dir / "f", 3), Sha256Hex("abc"));
  EXPECT_EQ(*Sha256OfFile(dir / "f"), Sha256Hex("abcdef"));
  fs::remove_all(dir);
}

TEST(Blob, PathUnderRefusesEscapes) {
  for (const char* bad : {"", "/etc/passwd", "../x", "a/../../x", "a//b", "a/./b", "a\\b", "a/",
                          "..", "."}) {
    EXPECT_FALSE(PathUnder("/data", bad).ok()) << bad;
  }
  EXPECT_FALSE(PathUnder("/data", std::string("a\0b", 3)).ok());
  auto ok = PathUnder("/data", "images/uav/0001.jpg");
  ASSERT_TRUE(ok.ok());
  EXPECT_EQ(ok->string(), "/data/images/uav/0001.jpg");
}

}  // namespace
}  // namespace citymesh::server
