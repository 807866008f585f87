// ThreadSanitizer builds only (REDS_SANITIZE=thread): makes Debian's
// uninstrumented Abseil synchronisation visible to TSan.
//
// absl::Mutex, absl::CondVar and absl::Notification are implemented in
// libabsl_synchronization.so with their own atomics and futexes, not with
// pthread calls, and Debian builds that library without TSan, so its
// annotations are compiled out: TSan sees no lock, and reports every
// mutex-guarded access of two threads as a race (hundreds of false reports
// in the suite). This file, linked into every executable of a TSan build,
// defines the library's entry points itself. Each definition forwards to
// the library's own (dlsym(RTLD_NEXT)) and tells TSan what it did, with the
// annotations Abseil itself issues when it is built with TSan. The
// executable's definitions take precedence over the library's for every
// caller, the library's internal calls and gRPC's included (they go through
// the PLT). Pinned to Debian 12's Abseil (20220623, inline namespace
// debian3): the layout checks below fail the build on another version.
#include <dlfcn.h>
#include <sanitizer/tsan_interface.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>

#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"

namespace {

// The library's definition of the entry point whose mangled name is `name`.
template <typename Fn>
Fn Next(const char* name) {
  void* found = dlsym(RTLD_NEXT, name);
  if (found == nullptr) {
    std::fprintf(stderr, "tsan_absl_annotations: %s not found after the executable\n", name);
    std::abort();
  }
  return reinterpret_cast<Fn>(found);
}

#define REDS_NEXT(type, mangled)             \
  static const auto next = Next<type>(mangled)

// The library's entry points call each other (WaitWithTimeout calls
// WaitWithDeadline, Notify locks its mutex, ...), and those calls reach the
// definitions below too: only the outermost call of a thread annotates.
thread_local int depth = 0;
class Outermost {
 public:
  Outermost() : outer_(depth++ == 0) {}
  ~Outermost() { --depth; }
  Outermost(const Outermost&) = delete;
  Outermost& operator=(const Outermost&) = delete;
  explicit operator bool() const { return outer_; }

 private:
  const bool outer_;
};

// Notification's layout (a Mutex, then the atomic flag that the inline
// HasBeenNotified() reads with acquire order): Notify() releases on the flag
// so that an instrumented acquire load of it synchronises with the notifier.
struct NotificationLayout {
  absl::Mutex mutex;
  std::atomic<bool> notified_yet;
};
static_assert(sizeof(NotificationLayout) == sizeof(absl::Notification),
              "absl::Notification's layout changed: update tsan_absl_annotations.cc");

void* Flag(const absl::Notification* n) {
  return &reinterpret_cast<NotificationLayout*>(const_cast<absl::Notification*>(n))->notified_yet;
}

constexpr unsigned kRead = __tsan_mutex_read_lock;

// A wait that releases the mutex and holds it again when it returns
// (Await, CondVar::Wait): TSan sees an unlock before and a lock after, and
// ignores what the library does in between (conditions it evaluates
// included), as Abseil's own annotations do.
template <typename Fn>
auto Waiting(absl::Mutex* mu, Fn wait) {
  __tsan_mutex_pre_unlock(mu, 0);
  const auto result = wait();
  __tsan_mutex_post_unlock(mu, 0);
  __tsan_mutex_pre_lock(mu, 0);
  __tsan_mutex_post_lock(mu, 0, 0);
  return result;
}

}  // namespace

namespace absl {
ABSL_NAMESPACE_BEGIN

Mutex::~Mutex() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35MutexD2Ev");
  const Outermost outer;
  if (outer) __tsan_mutex_destroy(this, __tsan_mutex_not_static);
  next(this);
}

void Mutex::Lock() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35Mutex4LockEv");
  const Outermost outer;
  if (!outer) return next(this);
  __tsan_mutex_pre_lock(this, 0);
  next(this);
  __tsan_mutex_post_lock(this, 0, 0);
}

void Mutex::Unlock() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35Mutex6UnlockEv");
  const Outermost outer;
  if (!outer) return next(this);
  __tsan_mutex_pre_unlock(this, 0);
  next(this);
  __tsan_mutex_post_unlock(this, 0);
}

bool Mutex::TryLock() {
  REDS_NEXT(bool (*)(Mutex*), "_ZN4absl7debian35Mutex7TryLockEv");
  const Outermost outer;
  if (!outer) return next(this);
  __tsan_mutex_pre_lock(this, __tsan_mutex_try_lock);
  const bool locked = next(this);
  __tsan_mutex_post_lock(this, locked ? __tsan_mutex_try_lock : __tsan_mutex_try_lock_failed, 0);
  return locked;
}

void Mutex::ReaderLock() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35Mutex10ReaderLockEv");
  const Outermost outer;
  if (!outer) return next(this);
  __tsan_mutex_pre_lock(this, kRead);
  next(this);
  __tsan_mutex_post_lock(this, kRead, 0);
}

void Mutex::ReaderUnlock() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35Mutex12ReaderUnlockEv");
  const Outermost outer;
  if (!outer) return next(this);
  __tsan_mutex_pre_unlock(this, kRead);
  next(this);
  __tsan_mutex_post_unlock(this, kRead);
}

bool Mutex::ReaderTryLock() {
  REDS_NEXT(bool (*)(Mutex*), "_ZN4absl7debian35Mutex13ReaderTryLockEv");
  const Outermost outer;
  if (!outer) return next(this);
  __tsan_mutex_pre_lock(this, __tsan_mutex_try_read_lock);
  const bool locked = next(this);
  __tsan_mutex_post_lock(
      this, locked ? __tsan_mutex_try_read_lock : __tsan_mutex_try_read_lock_failed, 0);
  return locked;
}

void Mutex::LockWhen(const Condition& cond) {
  REDS_NEXT(void (*)(Mutex*, const Condition&), "_ZN4absl7debian35Mutex8LockWhenERKNS0_9ConditionE");
  const Outermost outer;
  if (!outer) return next(this, cond);
  __tsan_mutex_pre_lock(this, 0);
  next(this, cond);
  __tsan_mutex_post_lock(this, 0, 0);
}

bool Mutex::LockWhenWithTimeout(const Condition& cond, Duration timeout) {
  REDS_NEXT(bool (*)(Mutex*, const Condition&, Duration),
            "_ZN4absl7debian35Mutex19LockWhenWithTimeoutERKNS0_9ConditionENS0_8DurationE");
  const Outermost outer;
  if (!outer) return next(this, cond, timeout);
  __tsan_mutex_pre_lock(this, 0);
  const bool met = next(this, cond, timeout);
  __tsan_mutex_post_lock(this, 0, 0);  // held either way
  return met;
}

bool Mutex::LockWhenWithDeadline(const Condition& cond, Time deadline) {
  REDS_NEXT(bool (*)(Mutex*, const Condition&, Time),
            "_ZN4absl7debian35Mutex20LockWhenWithDeadlineERKNS0_9ConditionENS0_4TimeE");
  const Outermost outer;
  if (!outer) return next(this, cond, deadline);
  __tsan_mutex_pre_lock(this, 0);
  const bool met = next(this, cond, deadline);
  __tsan_mutex_post_lock(this, 0, 0);
  return met;
}

void Mutex::Await(const Condition& cond) {
  REDS_NEXT(void (*)(Mutex*, const Condition&), "_ZN4absl7debian35Mutex5AwaitERKNS0_9ConditionE");
  const Outermost outer;
  if (!outer) return next(this, cond);
  Waiting(this, [&] { return next(this, cond), true; });
}

bool Mutex::AwaitWithTimeout(const Condition& cond, Duration timeout) {
  REDS_NEXT(bool (*)(Mutex*, const Condition&, Duration),
            "_ZN4absl7debian35Mutex16AwaitWithTimeoutERKNS0_9ConditionENS0_8DurationE");
  const Outermost outer;
  if (!outer) return next(this, cond, timeout);
  return Waiting(this, [&] { return next(this, cond, timeout); });
}

bool Mutex::AwaitWithDeadline(const Condition& cond, Time deadline) {
  REDS_NEXT(bool (*)(Mutex*, const Condition&, Time),
            "_ZN4absl7debian35Mutex17AwaitWithDeadlineERKNS0_9ConditionENS0_4TimeE");
  const Outermost outer;
  if (!outer) return next(this, cond, deadline);
  return Waiting(this, [&] { return next(this, cond, deadline); });
}

void CondVar::Wait(Mutex* mu) {
  REDS_NEXT(void (*)(CondVar*, Mutex*), "_ZN4absl7debian37CondVar4WaitEPNS0_5MutexE");
  const Outermost outer;
  if (!outer) return next(this, mu);
  Waiting(mu, [&] { return next(this, mu), true; });
}

bool CondVar::WaitWithTimeout(Mutex* mu, Duration timeout) {
  REDS_NEXT(bool (*)(CondVar*, Mutex*, Duration),
            "_ZN4absl7debian37CondVar15WaitWithTimeoutEPNS0_5MutexENS0_8DurationE");
  const Outermost outer;
  if (!outer) return next(this, mu, timeout);
  return Waiting(mu, [&] { return next(this, mu, timeout); });
}

bool CondVar::WaitWithDeadline(Mutex* mu, Time deadline) {
  REDS_NEXT(bool (*)(CondVar*, Mutex*, Time),
            "_ZN4absl7debian37CondVar16WaitWithDeadlineEPNS0_5MutexENS0_4TimeE");
  const Outermost outer;
  if (!outer) return next(this, mu, deadline);
  return Waiting(mu, [&] { return next(this, mu, deadline); });
}

void Notification::Notify() {
  REDS_NEXT(void (*)(Notification*), "_ZN4absl7debian312Notification6NotifyEv");
  const Outermost outer;
  if (!outer) return next(this);
  __tsan_release(Flag(this));
  next(this);
}

void Notification::WaitForNotification() const {
  REDS_NEXT(void (*)(const Notification*), "_ZNK4absl7debian312Notification19WaitForNotificationEv");
  const Outermost outer;
  if (!outer) return next(this);
  next(this);
  __tsan_acquire(Flag(this));
}

bool Notification::WaitForNotificationWithTimeout(Duration timeout) const {
  REDS_NEXT(bool (*)(const Notification*, Duration),
            "_ZNK4absl7debian312Notification30WaitForNotificationWithTimeoutENS0_8DurationE");
  const Outermost outer;
  if (!outer) return next(this, timeout);
  const bool notified = next(this, timeout);
  if (notified) __tsan_acquire(Flag(this));
  return notified;
}

bool Notification::WaitForNotificationWithDeadline(Time deadline) const {
  REDS_NEXT(bool (*)(const Notification*, Time),
            "_ZNK4absl7debian312Notification31WaitForNotificationWithDeadlineENS0_4TimeE");
  const Outermost outer;
  if (!outer) return next(this, deadline);
  const bool notified = next(this, deadline);
  if (notified) __tsan_acquire(Flag(this));
  return notified;
}

ABSL_NAMESPACE_END
}  // namespace absl
