#include "server/session_manager.h"

#include <algorithm>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace reds {

SessionManager::SessionManager(SessionManagerOptions options) : options_(options) {
  if (options_.idle_timeout > absl::ZeroDuration()) {
    thread_ = std::thread([this] { ExpiryLoop(); });
  }
}

SessionManager::~SessionManager() {
  {
    absl::MutexLock lock(&mu_);
    stop_ = true;
  }
  if (thread_.joinable()) thread_.join();
}

absl::Status SessionManager::Add(ManagedSession* session, const std::string& group,
                                 int group_limit, const char* limit_name) {
  absl::MutexLock lock(&mu_);
  if (draining_) return absl::UnavailableError("server is shutting down; no new sessions");
  if (static_cast<int>(sessions_.size()) >= options_.max_sessions) {
    return absl::ResourceExhaustedError(
        absl::StrCat("too many sessions (limit ", options_.max_sessions, ")"));
  }
  auto in_group = group_sizes_.find(group);
  const int open = in_group == group_sizes_.end() ? 0 : in_group->second;
  if (group_limit > 0 && open >= group_limit) {
    return absl::ResourceExhaustedError(absl::StrCat(
        "tenant quota: ", open, " sessions are open, the most this tenant may have (",
        limit_name, " ", group_limit, ")"));
  }
  ++group_sizes_[group];
  sessions_.emplace(session, group);
  return absl::OkStatus();
}

void SessionManager::Remove(ManagedSession* session) {
  absl::MutexLock lock(&mu_);
  auto it = sessions_.find(session);
  if (it == sessions_.end()) return;
  auto group = group_sizes_.find(it->second);
  if (group != group_sizes_.end() && --group->second <= 0) group_sizes_.erase(group);
  sessions_.erase(it);
}

int SessionManager::size(const std::string& group) const {
  absl::MutexLock lock(&mu_);
  auto it = group_sizes_.find(group);
  return it == group_sizes_.end() ? 0 : it->second;
}

void SessionManager::StartDraining() {
  absl::MutexLock lock(&mu_);
  draining_ = true;
}

bool SessionManager::draining() const {
  absl::MutexLock lock(&mu_);
  return draining_;
}

bool SessionManager::WaitUntilEmpty(absl::Duration timeout) {
  absl::MutexLock lock(&mu_);
  auto empty = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return sessions_.empty(); };
  return mu_.AwaitWithTimeout(absl::Condition(&empty), timeout);
}

void SessionManager::EndAll(const absl::Status& why) {
  std::vector<ManagedSession*> all;
  {
    absl::MutexLock lock(&mu_);
    for (const auto& [s, group] : sessions_) {
      s->Ref();
      all.push_back(s);
    }
  }
  for (ManagedSession* s : all) {
    s->End(why);
    s->Unref();
  }
}

int SessionManager::size() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(sessions_.size());
}

void SessionManager::ExpiryLoop() {
  const absl::Duration period =
      std::clamp(options_.idle_timeout / 8, absl::Milliseconds(5), absl::Seconds(1));
  const int64_t timeout_ns = absl::ToInt64Nanoseconds(options_.idle_timeout);
  absl::MutexLock lock(&mu_);
  while (!stop_) {
    mu_.AwaitWithTimeout(absl::Condition(&stop_), period);
    if (stop_) break;
    const int64_t now = absl::GetCurrentTimeNanos();
    std::vector<ManagedSession*> idle;
    for (const auto& [s, group] : sessions_) {
      if (!s->busy() && now - s->last_active_ns() > timeout_ns) {
        s->Ref();
        idle.push_back(s);
      }
    }
    if (idle.empty()) continue;
    mu_.Unlock();
    const absl::Status why = absl::FailedPreconditionError(absl::StrFormat(
        "session expired: idle for more than %s (server --idle_timeout)",
        absl::FormatDuration(options_.idle_timeout)));
    for (ManagedSession* s : idle) {
      s->End(why);
      s->Unref();
      expired_total_.fetch_add(1);
    }
    mu_.Lock();
  }
}

}  // namespace reds
