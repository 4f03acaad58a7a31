#include "schema/migrations.h"

#include <algorithm>
#include <charconv>
#include <string>

#include "absl/strings/str_cat.h"
#include "schema/embedded_migrations.h"

namespace citymesh::schema {
namespace {

std::vector<Migration> BuildMigrations() {
  std::vector<Migration> migrations;
  for (const auto& [name, sql] : internal::EmbeddedMigrationFiles()) {
    Migration m;
    m.name = name;
    m.sql = sql;
    std::from_chars(name.data(), name.data() + std::min<size_t>(name.size(), 4), m.version);
    migrations.push_back(m);
  }
  std::sort(migrations.begin(), migrations.end(),
            [](const Migration& a, const Migration& b) { return a.version < b.version; });
  return migrations;
}

absl::Status Exec(sqlite3* db, const std::string& sql) {
  char* error = nullptr;
  if (sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &error) != SQLITE_OK) {
    std::string message = error != nullptr ? error : sqlite3_errmsg(db);
    sqlite3_free(error);
    return absl::InternalError(message);
  }
  return absl::OkStatus();
}

}  // namespace

const std::vector<Migration>& Migrations() {
  static const std::vector<Migration> migrations = BuildMigrations();
  return migrations;
}

int LatestVersion() { return Migrations().empty() ? 0 : Migrations().back().version; }

absl::StatusOr<int> CurrentVersion(sqlite3* db) {
  sqlite3_stmt* stmt = nullptr;
  if (sqlite3_prepare_v2(db, "PRAGMA user_version", -1, &stmt, nullptr) != SQLITE_OK) {
    return absl::InternalError(absl::StrCat("reading user_version: ", sqlite3_errmsg(db)));
  }
  int version = 0;
  int rc = sqlite3_step(stmt);
  if (rc == SQLITE_ROW) version = sqlite3_column_int(stmt, 0);
  sqlite3_finalize(stmt);
  if (rc != SQLITE_ROW) {
    return absl::InternalError(absl::StrCat("reading user_version: ", sqlite3_errmsg(db)));
  }
  return version;
}

absl::Status ApplyMigrations(sqlite3* db, int target_version) {
  const auto& migrations = Migrations();
  for (size_t i = 0; i < migrations.size(); ++i) {
    if (migrations[i].version != static_cast<int>(i) + 1) {
      return absl::InternalError(absl::StrCat("migration ", std::string(migrations[i].name),
                                              " is out of sequence: expected number ", i + 1));
    }
  }
  if (target_version < 0) target_version = LatestVersion();
  // BEGIN IMMEDIATE takes the write lock before reading the version, so two processes starting
  // on the same database cannot both apply the same migration.
  for (const Migration& m : migrations) {
    if (m.version > target_version) break;
    absl::Status begin = Exec(db, "BEGIN IMMEDIATE");
    if (!begin.ok()) return begin;
    absl::StatusOr<int> current = CurrentVersion(db);
    if (!current.ok()) {
      Exec(db, "ROLLBACK").IgnoreError();
      return current.status();
    }
    if (*current > LatestVersion()) {
      Exec(db, "ROLLBACK").IgnoreError();
      return absl::FailedPreconditionError(absl::StrCat(
          "the database has schema version ", *current, " but this citymesh-server knows only up "
          "to version ", LatestVersion(), "; it was written by a newer release. Run that release "
          "(or newer) on this data directory; the database was left unchanged"));
    }
    if (*current >= m.version) {
      Exec(db, "ROLLBACK").IgnoreError();
      continue;
    }
    absl::Status applied = Exec(db, std::string(m.sql));
    if (applied.ok()) applied = Exec(db, absl::StrCat("PRAGMA user_version = ", m.version));
    if (applied.ok()) applied = Exec(db, "COMMIT");
    if (!applied.ok()) {
      Exec(db, "ROLLBACK").IgnoreError();
      return absl::InternalError(
          absl::StrCat("applying migration ", std::string(m.name), ": ", applied.message()));
    }
  }
  // A database that needed no migration may still be newer than this binary.
  absl::StatusOr<int> current = CurrentVersion(db);
  if (!current.ok()) return current.status();
  if (*current > LatestVersion()) {
    return absl::FailedPreconditionError(absl::StrCat(
        "the database has schema version ", *current, " but this citymesh-server knows only up to "
        "version ", LatestVersion(), "; it was written by a newer release. Run that release (or "
        "newer) on this data directory; the database was left unchanged"));
  }
  return absl::OkStatus();
}

}  // namespace citymesh::schema
