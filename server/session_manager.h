// Book-keeping of open Score streams: the session limit, idle expiry and
// draining. A session (the stream's reactor) registers when its stream
// opens and unregisters when it is done; a background thread expires
// sessions idle for longer than idle_timeout by calling Session::End with
// FAILED_PRECONDITION and a message saying why.
//
// Thread safety: thread-safe. Session::End is called without the manager's
// lock held, on a reference the manager took (Ref/Unref), so a session may
// unregister concurrently.
#ifndef REDS_SERVER_SESSION_MANAGER_H_
#define REDS_SERVER_SESSION_MANAGER_H_

#include <atomic>
#include <cstdint>
#include <map>
#include <string>
#include <thread>

#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace reds {

class ManagedSession {
 public:
  virtual ~ManagedSession() = default;
  // Ends the session with `why` (non-blocking, may be called more than once).
  virtual void End(const absl::Status& why) = 0;
  virtual void Ref() = 0;
  virtual void Unref() = 0;
  // When the session was last active (ns); a session that is busy (a step
  // in flight) is never idle.
  virtual int64_t last_active_ns() const = 0;
  virtual bool busy() const = 0;
};

struct SessionManagerOptions {
  int max_sessions = 256;
  absl::Duration idle_timeout = absl::Seconds(60);  // <= 0: never expire
};

class SessionManager {
 public:
  explicit SessionManager(SessionManagerOptions options);
  ~SessionManager();  // stops the expiry thread

  // RESOURCE_EXHAUSTED when max_sessions are open, or when `group` (a
  // tenant) has `group_limit` open already (> 0; the message names
  // `limit_name`, the flag that sets it); UNAVAILABLE while draining.
  absl::Status Add(ManagedSession* session, const std::string& group = "",
                   int group_limit = 0, const char* limit_name = "");
  void Remove(ManagedSession* session);

  // Refuse new sessions from now on.
  void StartDraining();
  bool draining() const;
  // Waits until no session is open or `timeout` passed; true if none is open.
  bool WaitUntilEmpty(absl::Duration timeout);
  // Ends every open session with `why`.
  void EndAll(const absl::Status& why);

  int size() const;
  int size(const std::string& group) const;  // open sessions of `group`
  int64_t expired_total() const { return expired_total_.load(); }
  const SessionManagerOptions& options() const { return options_; }

 private:
  void ExpiryLoop();

  const SessionManagerOptions options_;
  mutable absl::Mutex mu_;
  std::map<ManagedSession*, std::string> sessions_ ABSL_GUARDED_BY(mu_);  // -> group
  std::map<std::string, int> group_sizes_ ABSL_GUARDED_BY(mu_);
  bool draining_ ABSL_GUARDED_BY(mu_) = false;
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  std::atomic<int64_t> expired_total_{0};
  std::thread thread_;
};

}  // namespace reds

#endif  // REDS_SERVER_SESSION_MANAGER_H_
