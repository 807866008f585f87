#include "server/auth.h"

#include <openssl/crypto.h>
#include <sys/stat.h>

#include <algorithm>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "glog/logging.h"
#include "model/file_util.h"
#include "model/names.h"
#include "model/status_macros.h"

namespace reds {

const char* ScopeName(Scope scope) { return scope == Scope::kAdmin ? "admin" : "score"; }

std::string TenantFolder(const std::string& root, const std::string& tenant) {
  if (root.empty() || tenant == kDefaultTenant) return root;
  return absl::StrCat(root, "/", kTenantsFolder, "/", tenant);
}

std::string TokenDigest(absl::string_view token) { return Sha256Hex(std::string(token)); }

absl::StatusOr<std::unique_ptr<TokenAuthorizer>> TokenAuthorizer::FromFile(const std::string& path) {
  std::unique_ptr<TokenAuthorizer> auth(new TokenAuthorizer(path));
  ASSIGN_OR_RETURN(std::string text, ReadFile(path));
  ASSIGN_OR_RETURN(std::vector<Entry> entries, Parse(text));
  absl::MutexLock lock(&auth->mu_);
  auth->entries_ = std::move(entries);
  struct stat st;
  if (::stat(path.c_str(), &st) == 0) {
    auth->mtime_ns_ = int64_t{st.st_mtim.tv_sec} * 1000000000 + st.st_mtim.tv_nsec;
    auth->size_ = st.st_size;
  }
  auth->last_check_ = absl::Now();
  LOG(INFO) << "access tokens: " << auth->entries_.size() << " callers";
  return auth;
}

absl::StatusOr<std::vector<TokenAuthorizer::Entry>> TokenAuthorizer::Parse(const std::string& text) {
  std::vector<Entry> out;
  int number = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    ++number;
    const size_t hash = line.find('#');
    if (hash != absl::string_view::npos) line = line.substr(0, hash);
    std::vector<absl::string_view> fields = absl::StrSplit(line, absl::ByAnyChar(" \t\r"), absl::SkipEmpty());
    if (fields.empty()) continue;
    if (fields.size() != 3 && fields.size() != 4) {
      return absl::InvalidArgumentError(
          absl::StrCat("token file line ", number, ": expected NAME SCOPE SHA256_HEX [TENANT]"));
    }
    Entry e;
    e.name = std::string(fields[0]);
    if (!IsSafeName(e.name)) {
      return absl::InvalidArgumentError(absl::StrCat("token file line ", number, ": bad caller name"));
    }
    if (fields[1] == "admin") {
      e.scope = Scope::kAdmin;
    } else if (fields[1] == "score") {
      e.scope = Scope::kScore;
    } else {
      return absl::InvalidArgumentError(
          absl::StrCat("token file line ", number, ": scope must be score or admin"));
    }
    e.digest = absl::AsciiStrToLower(fields[2]);
    bool hex = e.digest.size() == 64;
    for (char c : e.digest) hex &= (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f');
    if (!hex) {
      return absl::InvalidArgumentError(absl::StrCat(
          "token file line ", number, ": the third field must be the token's SHA-256 (64 hex "
          "digits; reds-server --hash_token prints it), never the token itself"));
    }
    e.tenant = fields.size() == 4 ? std::string(fields[3]) : std::string(kDefaultTenant);
    if (!IsSafeName(e.tenant)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "token file line ", number, ": bad tenant name (letters, digits, '_', '-', '.'; not "
          "starting with '.')"));
    }
    out.push_back(std::move(e));
  }
  return out;
}

absl::StatusOr<std::vector<Caller>> TokenAuthorizer::ParseCallers(const std::string& text) {
  ASSIGN_OR_RETURN(std::vector<Entry> entries, Parse(text));
  std::vector<Caller> callers;
  for (const Entry& e : entries) callers.push_back(Caller{e.name, e.scope, e.tenant});
  return callers;
}

std::vector<std::string> TokenAuthorizer::Tenants() {
  absl::MutexLock lock(&mu_);
  MaybeReload();
  std::vector<std::string> tenants;
  for (const Entry& e : entries_) {
    if (std::find(tenants.begin(), tenants.end(), e.tenant) == tenants.end()) {
      tenants.push_back(e.tenant);
    }
  }
  return tenants;
}

void TokenAuthorizer::MaybeReload() {
  const absl::Time now = absl::Now();
  if (now - last_check_ < absl::Seconds(1)) return;
  last_check_ = now;
  struct stat st;
  if (::stat(path_.c_str(), &st) != 0) return;  // keep the tokens we have
  const int64_t mtime = int64_t{st.st_mtim.tv_sec} * 1000000000 + st.st_mtim.tv_nsec;
  if (mtime == mtime_ns_ && st.st_size == size_) return;
  absl::StatusOr<std::string> text = ReadFile(path_);
  absl::StatusOr<std::vector<Entry>> entries =
      text.ok() ? Parse(*text) : absl::StatusOr<std::vector<Entry>>(text.status());
  if (!entries.ok()) {
    LOG(WARNING) << "token file changed but is not valid, keeping the previous tokens: "
                 << entries.status();
    return;
  }
  entries_ = *std::move(entries);
  mtime_ns_ = mtime;
  size_ = st.st_size;
  LOG(INFO) << "access tokens re-read: " << entries_.size() << " callers";
}

absl::StatusOr<Caller> TokenAuthorizer::Authorize(absl::string_view authorization, Scope needed) {
  constexpr absl::string_view kBearer = "Bearer ";
  if (!absl::StartsWith(authorization, kBearer) || authorization.size() == kBearer.size()) {
    return absl::UnauthenticatedError(
        "this server needs an access token: send \"authorization: Bearer <token>\"");
  }
  const std::string digest = TokenDigest(authorization.substr(kBearer.size()));
  absl::MutexLock lock(&mu_);
  MaybeReload();
  const Entry* found = nullptr;
  for (const Entry& e : entries_) {
    // Every entry is compared (constant time per entry, no early exit).
    if (CRYPTO_memcmp(e.digest.data(), digest.data(), digest.size()) == 0) found = &e;
  }
  if (found == nullptr) return absl::UnauthenticatedError("the access token is not valid");
  if (needed == Scope::kAdmin && found->scope != Scope::kAdmin) {
    return absl::PermissionDeniedError(
        absl::StrCat("caller '", found->name, "' has scope score; this call needs admin"));
  }
  return Caller{found->name, found->scope, found->tenant};
}

}  // namespace reds
