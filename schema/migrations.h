// The SQLite schema of the citymesh store as numbered migrations (schema/NNNN_name.sql), embedded
// into the binary and applied in order at start-up.
#pragma once

#include <sqlite3.h>

#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace citymesh::schema {

struct Migration {
  int version = 0;         // NNNN of the file name; PRAGMA user_version after it is applied
  std::string_view name;   // file name, e.g. "0001_initial.sql"
  std::string_view sql;
};

// Every migration, sorted by version; versions are 1, 2, ... without gaps (checked at start-up).
const std::vector<Migration>& Migrations();

// The version this binary's schema reaches: the last migration's number.
int LatestVersion();

// Reads PRAGMA user_version.
absl::StatusOr<int> CurrentVersion(sqlite3* db);

// Brings `db` to `target_version` (default: LatestVersion()), one transaction per migration that
// also sets PRAGMA user_version, so a crash leaves the database at a whole version. A database
// whose version is newer than this binary knows is refused with FailedPrecondition and left as
// it is.
absl::Status ApplyMigrations(sqlite3* db, int target_version = -1);

}  // namespace citymesh::schema
