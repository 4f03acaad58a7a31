#include "schema/migrations.h"

#include <gtest/gtest.h>
#include <sqlite3.h>

#include <string>

namespace citymesh::schema {
namespace {

class Db {
 public:
  Db() { sqlite3_open(":memory:", &db_); }
  ~Db() { sqlite3_close(db_); }
  sqlite3* get() const { return db_; }
  void Exec(const std::string& sql) {
    char* error = nullptr;
    ASSERT_EQ(sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &error), SQLITE_OK) << error;
  }
  bool HasColumn(const std::string& table, const std::string& column) {
    sqlite3_stmt* stmt = nullptr;
    sqlite3_prepare_v2(db_, ("PRAGMA table_info(" + table + ")").c_str(), -1, &stmt, nullptr);
    bool found = false;
    while (sqlite3_step(stmt) == SQLITE_ROW) {
      if (column == reinterpret_cast<const char*>(sqlite3_column_text(stmt, 1))) found = true;
    }
    sqlite3_finalize(stmt);
    return found;
  }

 private:
  sqlite3* db_ = nullptr;
};

TEST(Migrations, AreNumberedWithoutGaps) {
  ASSERT_GE(Migrations().size(), 2u);
  for (size_t i = 0; i < Migrations().size(); ++i) {
    EXPECT_EQ(Migrations()[i].version, static_cast<int>(i) + 1) << Migrations()[i].name;
  }
  EXPECT_EQ(LatestVersion(), static_cast<int>(Migrations().size()));
}

TEST(Migrations, FreshDatabaseReachesLatestVersion) {
  Db db;
  ASSERT_TRUE(ApplyMigrations(db.get()).ok());
  EXPECT_EQ(*CurrentVersion(db.get()), LatestVersion());
  EXPECT_TRUE(db.HasColumn("tokens", "label"));
  EXPECT_TRUE(db.HasColumn("files", "stored_bytes"));
  // Applying again is a no-op.
  ASSERT_TRUE(ApplyMigrations(db.get()).ok());
  EXPECT_EQ(*CurrentVersion(db.get()), LatestVersion());
}

TEST(Migrations, UpgradesAnOlderDatabaseKeepingItsRows) {
  Db db;
  ASSERT_TRUE(ApplyMigrations(db.get(), 1).ok());
  EXPECT_EQ(*CurrentVersion(db.get()), 1);
  EXPECT_FALSE(db.HasColumn("tokens", "label"));
  db.Exec("INSERT INTO tenants VALUES ('acme', 1)");
  db.Exec("INSERT INTO tokens (sha256, kind, tenant_id, created_ms) VALUES ('ab', 'user', 'acme', 1)");
  ASSERT_TRUE(ApplyMigrations(db.get()).ok());
  EXPECT_EQ(*CurrentVersion(db.get()), LatestVersion());
  EXPECT_TRUE(db.HasColumn("tokens", "label"));
  sqlite3_stmt* stmt = nullptr;
  sqlite3_prepare_v2(db.get(), "SELECT kind, label FROM tokens", -1, &stmt, nullptr);
  ASSERT_EQ(sqlite3_step(stmt), SQLITE_ROW);
  EXPECT_STREQ(reinterpret_cast<const char*>(sqlite3_column_text(stmt, 0)), "user");
  EXPECT_STREQ(reinterpret_cast<const char*>(sqlite3_column_text(stmt, 1)), "");
  sqlite3_finalize(stmt);
}

TEST(Migrations, RefusesANewerDatabaseAndLeavesItUnchanged) {
  Db db;
  ASSERT_TRUE(ApplyMigrations(db.get()).ok());
  db.Exec("PRAGMA user_version = " + std::to_string(LatestVersion() + 5));
  absl::Status status = ApplyMigrations(db.get());
  EXPECT_EQ(status.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(status.message().find("newer"), std::string::npos) << status.message();
  EXPECT_EQ(*CurrentVersion(db.get()), LatestVersion() + 5);
}

TEST(Migrations, AFailingMigrationRollsBackWhole) {
  Db db;
  ASSERT_TRUE(ApplyMigrations(db.get(), 1).ok());
  // A column that migration 2 adds already exists: migration 2 fails and must leave version 1.
  db.Exec("ALTER TABLE tokens ADD COLUMN label TEXT");
  EXPECT_FALSE(ApplyMigrations(db.get()).ok());
  EXPECT_EQ(*CurrentVersion(db.get()), 1);
  EXPECT_FALSE(db.HasColumn("tokens", "last_used_ms"));
}

}  // namespace
}  // namespace citymesh::schema
