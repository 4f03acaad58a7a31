// Bearer tokens: created by `citymesh-server token create` (or at start-up for local workers),
// stored as SHA-256 hashes with their kind and tenant, looked up per request (with a short
// cache, so a poll does not read the database for its token every time).
#pragma once

#include <chrono>
#include <mutex>
#include <string>
#include <unordered_map>

#include "absl/status/statusor.h"
#include "server/store/db.h"

namespace citymesh::server {

enum class TokenKind { kUser, kWorker };

struct Principal {
  std::string tenant;
  TokenKind kind = TokenKind::kUser;
};

// Creates the tenant if needed and a new token for it; returns the token text (cmu_… / cmw_…),
// which is shown once and never stored.
absl::StatusOr<std::string> CreateToken(Store& store, const std::string& tenant, TokenKind kind,
                                        const std::string& label = "");
// Tenant names: 1-64 of [A-Za-z0-9._-].
bool IsValidTenantName(const std::string& tenant);

class Authenticator {
 public:
  explicit Authenticator(Store& store) : store_(store) {}
  // From an Authorization header value ("Bearer <token>"): 401 problem when missing or unknown.
  absl::StatusOr<Principal> Authenticate(const std::string& authorization);
  absl::StatusOr<Principal> AuthenticateToken(const std::string& token);

 private:
  struct Cached {
    Principal principal;
    std::chrono::steady_clock::time_point expires;
  };
  Store& store_;
  std::mutex mutex_;
  std::unordered_map<std::string, Cached> cache_;  // token sha256 → principal
};

}  // namespace citymesh::server
