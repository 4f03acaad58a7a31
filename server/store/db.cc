#include "server/store/db.h"

#include <chrono>
#include <thread>

#include "api/problem.h"
#include "schema/migrations.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace {
// A full disk is the operator's to fix, not a server bug: 507 with a sentence the client can act
// on (the transaction rolled back, so nothing half-done is stored).
absl::Status DatabaseError(const DbError& e) {
  if ((e.code() & 0xff) == SQLITE_FULL) {
    absl::Status status = absl::ResourceExhaustedError(
        "the server's disk is full (database); nothing of this request was stored: retry once "
        "space is freed");
    status = api::WithHttpStatus(std::move(status), 507);
    return api::WithProblemType(std::move(status), "insufficient-storage");
  }
  return absl::InternalError(Cat("database: ", e.what()));
}
}  // namespace

int64_t NowMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

namespace {
void Check(sqlite3* db, int rc, std::string_view what) {
  if (rc != SQLITE_OK && rc != SQLITE_ROW && rc != SQLITE_DONE) {
    throw DbError(rc, Cat(std::string(what), ": ", sqlite3_errmsg(db)));
  }
}
constexpr int kBusyTimeoutMs = 5000;
constexpr int kMaxBusyRetries = 50;
// Reader connections kept open between reads. Each costs two descriptors (the database and its
// WAL). The pool is filled when the store opens, with as many readers as the server has threads
// that read at once (two I/O threads, four blocking-pool threads, the validator, the lease
// reaper), so a steady server neither opens nor closes readers and its descriptor count stays
// flat; a burst beyond that opens extra readers, which are closed again when released. (SQLite
// keeps a closed connection's database descriptor open while other connections hold locks on
// the file, so closing is not free either.)
constexpr size_t kMaxIdleReaders = Store::kReaderPoolSize;
}  // namespace

Stmt::~Stmt() {
  if (stmt_ != nullptr) {
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }
}

Stmt& Stmt::Bind(int index, int64_t value) {
  Check(db_, sqlite3_bind_int64(stmt_, index, value), "bind");
  return *this;
}
Stmt& Stmt::Bind(int index, double value) {
  Check(db_, sqlite3_bind_double(stmt_, index, value), "bind");
  return *this;
}
Stmt& Stmt::Bind(int index, std::string_view value) {
  Check(
      db_,
      sqlite3_bind_text64(stmt_, index, value.data(), value.size(), SQLITE_TRANSIENT, SQLITE_UTF8),
      "bind");
  return *this;
}
Stmt& Stmt::Bind(int index, std::nullopt_t) {
  Check(db_, sqlite3_bind_null(stmt_, index), "bind");
  return *this;
}

bool Stmt::Step() {
  int rc = sqlite3_step(stmt_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  throw DbError(rc, Cat(sqlite3_errmsg(db_), " in: ", sqlite3_sql(stmt_)));
}

std::string Stmt::Text(int column) const {
  const unsigned char* text = sqlite3_column_text(stmt_, column);
  if (text == nullptr) return {};
  return std::string(reinterpret_cast<const char*>(text), sqlite3_column_bytes(stmt_, column));
}

absl::StatusOr<std::unique_ptr<Conn>> Conn::Open(const std::string& path, bool read_only) {
  sqlite3* db = nullptr;
  int flags = (read_only ? SQLITE_OPEN_READONLY : SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE) |
              SQLITE_OPEN_NOMUTEX;
  int rc = sqlite3_open_v2(path.c_str(), &db, flags, nullptr);
  if (rc != SQLITE_OK) {
    std::string message = db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
    sqlite3_close(db);
    return absl::UnavailableError(Cat("opening database ", path, ": ", message));
  }
  sqlite3_busy_timeout(db, kBusyTimeoutMs);
  sqlite3_extended_result_codes(db, 1);
  std::unique_ptr<Conn> conn(new Conn(db));
  try {
    conn->Exec("PRAGMA foreign_keys = ON");
    conn->Exec("PRAGMA synchronous = NORMAL");
  } catch (const DbError& e) {
    return absl::UnavailableError(e.what());
  }
  return conn;
}

Conn::~Conn() {
  for (auto& [sql, stmt] : cache_) sqlite3_finalize(stmt);
  sqlite3_close(db_);
}

Stmt Conn::Prepare(std::string_view sql) {
  auto it = cache_.find(std::string(sql));
  if (it == cache_.end()) {
    sqlite3_stmt* stmt = nullptr;
    Check(db_,
          sqlite3_prepare_v3(db_, sql.data(), static_cast<int>(sql.size()),
                             SQLITE_PREPARE_PERSISTENT, &stmt, nullptr),
          Cat("prepare ", std::string(sql)));
    it = cache_.emplace(std::string(sql), stmt).first;
  }
  return Stmt(db_, it->second);
}

void Conn::Exec(const std::string& sql) {
  char* error = nullptr;
  int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &error);
  if (rc != SQLITE_OK) {
    std::string message = error != nullptr ? error : sqlite3_errmsg(db_);
    sqlite3_free(error);
    throw DbError(rc, Cat(message, " in: ", sql));
  }
}

absl::StatusOr<std::unique_ptr<Store>> Store::Open(const std::string& path) {
  std::unique_ptr<Store> store(new Store());
  store->path_ = path;
  auto writer = Conn::Open(path, /*read_only=*/false);
  if (!writer.ok()) return writer.status();
  store->writer_ = std::move(*writer);
  try {
    // journal_mode=WAL is persistent in the file; readers never block the writer and a separate
    // process (token create) can write while the server runs.
    store->writer_->Exec("PRAGMA journal_mode = WAL");
  } catch (const DbError& e) {
    return absl::UnavailableError(Cat("enabling WAL on ", path, ": ", e.what()));
  }
  for (int attempt = 0;; ++attempt) {
    absl::Status migrated = schema::ApplyMigrations(store->writer_->raw());
    if (migrated.ok()) break;
    if (migrated.code() == absl::StatusCode::kFailedPrecondition || attempt >= 10) {
      return migrated;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  for (size_t i = 0; i < kMaxIdleReaders; ++i) {
    auto reader = Conn::Open(path, /*read_only=*/true);
    if (!reader.ok()) return reader.status();
    try {
      // A first read transaction opens the WAL too, so the reader's descriptors are all open now.
      (*reader)->Exec("BEGIN; SELECT count(*) FROM sqlite_master; COMMIT");
    } catch (const DbError& e) {
      return absl::UnavailableError(Cat("opening a reader on ", path, ": ", e.what()));
    }
    store->idle_readers_.push_back(std::move(*reader));
  }
  return store;
}

absl::Status Store::Write(const std::function<absl::Status(Conn&)>& fn) {
  std::lock_guard<std::mutex> lock(write_mutex_);
  for (int attempt = 0;; ++attempt) {
    bool in_transaction = false;
    try {
      writer_->Exec("BEGIN IMMEDIATE");
      in_transaction = true;
      absl::Status status = fn(*writer_);
      if (!status.ok()) {
        writer_->Exec("ROLLBACK");
        return status;
      }
      writer_->Exec("COMMIT");
      return absl::OkStatus();
    } catch (const DbError& e) {
      if (in_transaction && !sqlite3_get_autocommit(writer_->raw())) {
        try {
          writer_->Exec("ROLLBACK");
        } catch (const DbError&) {
        }
      }
      if (e.busy() && attempt < kMaxBusyRetries) {
        ++busy_retries_;
        std::this_thread::sleep_for(std::chrono::milliseconds(5 + 5 * attempt));
        continue;
      }
      return DatabaseError(e);
    } catch (...) {
      if (!sqlite3_get_autocommit(writer_->raw())) writer_->Exec("ROLLBACK");
      throw;
    }
  }
}

absl::StatusOr<std::unique_ptr<Conn>> Store::AcquireReader() {
  {
    std::lock_guard<std::mutex> lock(readers_mutex_);
    if (!idle_readers_.empty()) {
      auto conn = std::move(idle_readers_.back());
      idle_readers_.pop_back();
      return conn;
    }
  }
  return Conn::Open(path_, /*read_only=*/true);
}

void Store::ReleaseReader(std::unique_ptr<Conn> conn) {
  {
    std::lock_guard<std::mutex> lock(readers_mutex_);
    if (idle_readers_.size() < kMaxIdleReaders) {
      idle_readers_.push_back(std::move(conn));
      return;
    }
  }
  conn.reset();  // closed outside the lock
}

size_t Store::idle_readers() const {
  std::lock_guard<std::mutex> lock(readers_mutex_);
  return idle_readers_.size();
}

absl::Status Store::Read(const std::function<absl::Status(Conn&)>& fn) {
  auto conn = AcquireReader();
  if (!conn.ok()) return conn.status();
  for (int attempt = 0;; ++attempt) {
    try {
      (*conn)->Exec("BEGIN");
      absl::Status status = fn(**conn);
      (*conn)->Exec("COMMIT");
      ReleaseReader(std::move(*conn));
      return status;
    } catch (const DbError& e) {
      if (!sqlite3_get_autocommit((*conn)->raw())) {
        try {
          (*conn)->Exec("ROLLBACK");
        } catch (const DbError&) {
        }
      }
      if (e.busy() && attempt < kMaxBusyRetries) {
        ++busy_retries_;
        std::this_thread::sleep_for(std::chrono::milliseconds(5 + 5 * attempt));
        continue;
      }
      ReleaseReader(std::move(*conn));
      return DatabaseError(e);
    }
  }
}

}  // namespace citymesh::server
