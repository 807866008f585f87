// Access tokens of the server, without gRPC: a token file lists callers by
// name, scope and the SHA-256 of their token; requests carry the token as
// "authorization: Bearer <token>" metadata (the adapters pass the header's
// value here). Scopes: "score" (RewardService, read-only ModelService) and
// "admin" (everything: datasets, jobs, labels, rollouts). The file is re-read
// when it changes (checked at most once per second); tokens are compared by
// their digests in constant time and never logged.
//
// Token file: one caller per line, "NAME SCOPE SHA256_HEX [TENANT]"; '#'
// starts a comment. `reds-server --hash_token` prints the digest of a token.
// TENANT (a safe name, model/names.h) is whose models, datasets and jobs the
// caller works on (server/tenants.h); without it the caller belongs to the
// default tenant, which is a server without tenants.
//
// Thread safety: thread-safe.
#ifndef REDS_SERVER_AUTH_H_
#define REDS_SERVER_AUTH_H_

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace reds {

enum class Scope { kScore, kAdmin };
// The tenant of callers the token file gives none, and of every call on a
// server without tokens.
inline constexpr char kDefaultTenant[] = "default";
// The folder under each root that holds the other tenants' folders.
inline constexpr char kTenantsFolder[] = ".tenants";
// Where `tenant`'s objects live under one of the server's roots (repository,
// data root, feature cache): the root itself for the default tenant,
// <root>/.tenants/<tenant> for the others (server/tenants.h). `tenant` is a
// safe name (the token file's parse checks it).
std::string TenantFolder(const std::string& root, const std::string& tenant);
const char* ScopeName(Scope scope);  // "score", "admin"

struct Caller {
  std::string name;
  Scope scope = Scope::kScore;
  std::string tenant = kDefaultTenant;
};

// Lower-case hex SHA-256 of a token (what the token file stores).
std::string TokenDigest(absl::string_view token);

class TokenAuthorizer {
 public:
  // INVALID_ARGUMENT (naming the line) for a malformed file, NOT_FOUND if
  // it does not exist.
  static absl::StatusOr<std::unique_ptr<TokenAuthorizer>> FromFile(const std::string& path);

  // `authorization`: the request's "authorization" metadata ("" if absent).
  // UNAUTHENTICATED without a known bearer token; PERMISSION_DENIED if the
  // caller's scope does not cover `needed`.
  absl::StatusOr<Caller> Authorize(absl::string_view authorization, Scope needed);

  // The tenants the file names now (kDefaultTenant for callers without one).
  std::vector<std::string> Tenants();

  // The parse of a token file's text (what FromFile and the reloads use;
  // exposed for the fuzz target): the callers, or INVALID_ARGUMENT naming
  // the line.
  static absl::StatusOr<std::vector<Caller>> ParseCallers(const std::string& text);

 private:
  struct Entry {
    std::string name;
    Scope scope;
    std::string tenant;
    std::string digest;  // 64 hex characters
  };
  explicit TokenAuthorizer(std::string path) : path_(std::move(path)) {}
  static absl::StatusOr<std::vector<Entry>> Parse(const std::string& text);
  void MaybeReload() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const std::string path_;
  absl::Mutex mu_;
  std::vector<Entry> entries_ ABSL_GUARDED_BY(mu_);
  int64_t mtime_ns_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t size_ ABSL_GUARDED_BY(mu_) = -1;
  absl::Time last_check_ ABSL_GUARDED_BY(mu_) = absl::InfinitePast();
};

}  // namespace reds

#endif  // REDS_SERVER_AUTH_H_
