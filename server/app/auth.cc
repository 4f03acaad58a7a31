#include "server/app/auth.h"

#include "server/http/message.h"
#include "server/store/blob.h"
#include "server/store/strings.h"

namespace citymesh::server {

bool IsValidTenantName(const std::string& tenant) {
  if (tenant.empty() || tenant.size() > 64) return false;
  for (char c : tenant) {
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-')) {
      return false;
    }
  }
  return true;
}

absl::StatusOr<std::string> CreateToken(Store& store, const std::string& tenant, TokenKind kind,
                                        const std::string& label) {
  if (!IsValidTenantName(tenant)) {
    return absl::InvalidArgumentError(
        Cat("tenant '", tenant, "': use 1 to 64 letters, digits, '.', '_' or '-'"));
  }
  std::string token = (kind == TokenKind::kUser ? "cmu_" : "cmw_") + RandomHex(24);
  absl::Status written = store.Write([&](Conn& c) {
    int64_t now = NowMs();
    c.Prepare("INSERT OR IGNORE INTO tenants (id, created_ms) VALUES (?, ?)")
        .BindAll(tenant, now)
        .Run();
    c.Prepare(
         "INSERT INTO tokens (sha256, kind, tenant_id, created_ms, label) VALUES (?, ?, ?, ?, ?)")
        .BindAll(Sha256Hex(token), kind == TokenKind::kUser ? "user" : "worker", tenant, now, label)
        .Run();
    return absl::OkStatus();
  });
  if (!written.ok()) return written;
  return token;
}

absl::StatusOr<Principal> Authenticator::Authenticate(const std::string& authorization) {
  if (authorization.empty()) {
    return HttpError(401, "unauthorized", "missing Authorization: Bearer <token> header",
                     "Authorization");
  }
  constexpr std::string_view kBearer = "Bearer ";
  if (authorization.size() <= kBearer.size() ||
      !std::equal(kBearer.begin(), kBearer.end(), authorization.begin(),
                  [](char a, char b) { return std::tolower(a) == std::tolower(b); })) {
    return HttpError(401, "unauthorized", "the Authorization header must be 'Bearer <token>'",
                     "Authorization");
  }
  return AuthenticateToken(authorization.substr(kBearer.size()));
}

absl::StatusOr<Principal> Authenticator::AuthenticateToken(const std::string& token) {
  std::string hash = Sha256Hex(token);
  auto now = std::chrono::steady_clock::now();
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = cache_.find(hash);
    if (it != cache_.end() && it->second.expires > now) return it->second.principal;
  }
  std::optional<Principal> found;
  absl::Status read = store_.Read([&](Conn& c) {
    auto s = c.Prepare("SELECT kind, tenant_id FROM tokens WHERE sha256 = ?").BindAll(hash);
    if (s.Step()) {
      found = Principal{s.Text(1), s.Text(0) == "worker" ? TokenKind::kWorker : TokenKind::kUser};
    }
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  if (!found) return HttpError(401, "unauthorized", "unknown token", "Authorization");
  std::lock_guard<std::mutex> lock(mutex_);
  if (cache_.size() > 10000) cache_.clear();
  cache_[hash] = Cached{*found, now + std::chrono::seconds(30)};
  return *found;
}

}  // namespace citymesh::server
