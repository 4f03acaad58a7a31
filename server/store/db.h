// SQLite access for the server: a writer connection and a pool of reader connections on one
// database file in WAL mode. Every state change runs in Store::Write, a transaction that rolls
// back unless the callback returns OK; SQLITE_BUSY (another process, e.g. `token create`, holding
// the write lock) is retried there and never reaches a client.
#pragma once

#include <sqlite3.h>

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace citymesh::server {

// Thrown by Stmt/Conn on an SQLite error; Store::Read/Write turn it into a Status (and retry it
// when it is SQLITE_BUSY/SQLITE_LOCKED). Never escapes the store.
class DbError : public std::runtime_error {
 public:
  DbError(int code, const std::string& message) : std::runtime_error(message), code_(code) {}
  int code() const { return code_; }
  bool busy() const { return (code_ & 0xff) == SQLITE_BUSY || (code_ & 0xff) == SQLITE_LOCKED; }

 private:
  int code_;
};

// A prepared statement borrowed from a connection's cache; reset when it goes out of scope.
class Stmt {
 public:
  Stmt(sqlite3* db, sqlite3_stmt* stmt) : db_(db), stmt_(stmt) {}
  Stmt(Stmt&& other) noexcept : db_(other.db_), stmt_(other.stmt_) { other.stmt_ = nullptr; }
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;
  ~Stmt();

  Stmt& Bind(int index, int64_t value);
  Stmt& Bind(int index, int value) { return Bind(index, static_cast<int64_t>(value)); }
  Stmt& Bind(int index, double value);
  Stmt& Bind(int index, std::string_view value);
  Stmt& Bind(int index, const std::string& value) { return Bind(index, std::string_view(value)); }
  Stmt& Bind(int index, const char* value) { return Bind(index, std::string_view(value)); }
  Stmt& Bind(int index, std::nullopt_t);
  template <typename T>
  Stmt& Bind(int index, const std::optional<T>& value) {
    return value ? Bind(index, *value) : Bind(index, std::nullopt);
  }
  template <typename... Args>
  Stmt& BindAll(const Args&... args) & {
    int index = 1;
    (Bind(index++, args), ...);
    return *this;
  }
  // On a fresh statement (`auto s = c.Prepare(...).BindAll(...)`), hands the statement on.
  template <typename... Args>
  Stmt&& BindAll(const Args&... args) && {
    int index = 1;
    (Bind(index++, args), ...);
    return std::move(*this);
  }

  // Advances; true while there is a row.
  bool Step();
  // Runs a statement that returns no rows.
  void Run() {
    while (Step()) {
    }
  }

  bool IsNull(int column) const { return sqlite3_column_type(stmt_, column) == SQLITE_NULL; }
  int64_t Int(int column) const { return sqlite3_column_int64(stmt_, column); }
  double Real(int column) const { return sqlite3_column_double(stmt_, column); }
  std::string Text(int column) const;
  std::optional<std::string> OptText(int column) const {
    return IsNull(column) ? std::nullopt : std::optional<std::string>(Text(column));
  }
  std::optional<int64_t> OptInt(int column) const {
    return IsNull(column) ? std::nullopt : std::optional<int64_t>(Int(column));
  }

 private:
  sqlite3* db_;
  sqlite3_stmt* stmt_;
};

// One SQLite connection with a statement cache. Not thread-safe; the Store hands each one to a
// single thread at a time.
class Conn {
 public:
  static absl::StatusOr<std::unique_ptr<Conn>> Open(const std::string& path, bool read_only);
  ~Conn();

  Stmt Prepare(std::string_view sql);
  void Exec(const std::string& sql);
  int64_t Changes() const { return sqlite3_changes64(db_); }
  sqlite3* raw() const { return db_; }

 private:
  explicit Conn(sqlite3* db) : db_(db) {}
  sqlite3* db_;
  std::unordered_map<std::string, sqlite3_stmt*> cache_;
};

class Store {
 public:
  // Opens (creating if needed) the database at `path`, applies the schema migrations, and sets
  // WAL, synchronous=NORMAL, foreign_keys=ON, busy_timeout.
  static absl::StatusOr<std::unique_ptr<Store>> Open(const std::string& path);

  // Runs `fn` in BEGIN IMMEDIATE ... COMMIT on the writer connection. A non-OK return (or an
  // exception) rolls back. SQLITE_BUSY anywhere in it restarts the whole transaction.
  absl::Status Write(const std::function<absl::Status(Conn&)>& fn);
  // Runs `fn` in a read transaction (one consistent snapshot) on a pooled reader connection.
  absl::Status Read(const std::function<absl::Status(Conn&)>& fn);

  const std::string& path() const { return path_; }
  // Counts the retries Write/Read needed because of SQLITE_BUSY (exposed for tests and metrics).
  int64_t busy_retries() const { return busy_retries_; }
  // Reader connections opened with the store and kept between reads (db.cc says why this many).
  static constexpr size_t kReaderPoolSize = 8;
  // Reader connections open and idle in the pool (bounded; exposed for tests).
  size_t idle_readers() const;

 private:
  Store() = default;
  absl::StatusOr<std::unique_ptr<Conn>> AcquireReader();
  void ReleaseReader(std::unique_ptr<Conn> conn);

  std::string path_;
  std::mutex write_mutex_;
  std::unique_ptr<Conn> writer_;
  mutable std::mutex readers_mutex_;
  std::vector<std::unique_ptr<Conn>> idle_readers_;
  std::atomic<int64_t> busy_retries_{0};
};

// Milliseconds since the Unix epoch.
int64_t NowMs();

}  // namespace citymesh::server
