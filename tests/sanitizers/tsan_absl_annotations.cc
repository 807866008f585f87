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
// caller (exported with -rdynamic; the libraries' calls go through the PLT).
// Pinned to Debian 12's Abseil (20220623, inline namespace debian3): the
// Notification layout check fails the build on another version, and an
// entry point missing from the library aborts at its first call.
#include <dlfcn.h>
#include <link.h>
#include <sanitizer/tsan_interface.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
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

// The project's own (instrumented) code gets full mutex annotations, as
// Abseil issues them under TSan (lock sets, lock order, the mutex's memory
// checked). The libraries call these entry points too, gRPC above all, on
// mutexes inside objects that they hand between threads by means TSan cannot
// see: for those calls only the happens-before edge is annotated (release
// before an unlock, acquire after a lock), which keeps what gRPC's locks
// order without checking memory TSan never saw written. Calls between the
// entry points themselves (Notify locks its mutex, AwaitWithTimeout
// tail-calls AwaitWithDeadline) only forward.
struct Range {
  uintptr_t begin = 0, end = 0;
};

int AddExecutable(dl_phdr_info* info, size_t, void* data) {
  auto* range = static_cast<Range*>(data);
  for (int i = 0; i < info->dlpi_phnum; ++i) {  // the first object: the executable
    const ElfW(Phdr)& segment = info->dlpi_phdr[i];
    if (segment.p_type != PT_LOAD || (segment.p_flags & PF_X) == 0) continue;
    const uintptr_t begin = info->dlpi_addr + segment.p_vaddr;
    if (range->begin == 0 || begin < range->begin) range->begin = begin;
    range->end = std::max<uintptr_t>(range->end, begin + segment.p_memsz);
  }
  return 1;  // stop after the executable
}

bool FromProject(const void* caller) {
  static const Range range = [] {
    Range r;
    dl_iterate_phdr(AddExecutable, &r);
    return r;
  }();
  const auto at = reinterpret_cast<uintptr_t>(caller);
  return at >= range.begin && at < range.end;
}

enum class Mode { kFull, kHandOff, kNone };

thread_local int depth = 0;
class Annotating {
 public:
  explicit Annotating(const void* caller)
      : mode_(depth++ > 0 ? Mode::kNone : FromProject(caller) ? Mode::kFull : Mode::kHandOff) {}
  ~Annotating() { --depth; }
  Annotating(const Annotating&) = delete;
  Annotating& operator=(const Annotating&) = delete;
  Mode mode() const { return mode_; }

 private:
  const Mode mode_;
};

#define REDS_ANNOTATE const Annotating annotate(__builtin_return_address(0))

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

// A lock (Lock, LockWhen, ReaderLock, a successful TryLock): `lock()`
// returns whether the mutex is held afterwards.
template <typename Fn>
auto Locking(Mode mode, absl::Mutex* mu, unsigned flags, Fn lock) {
  if (mode == Mode::kNone) return lock();
  if (mode == Mode::kHandOff) {
    const auto result = lock();
    if (static_cast<bool>(result)) __tsan_acquire(mu);
    return result;
  }
  __tsan_mutex_pre_lock(mu, flags);
  const auto result = lock();
  const bool failed = (flags & __tsan_mutex_try_lock) != 0 && !static_cast<bool>(result);
  __tsan_mutex_post_lock(mu, failed ? flags | __tsan_mutex_try_lock_failed : flags, 0);
  return result;
}

template <typename Fn>
void Unlocking(Mode mode, absl::Mutex* mu, unsigned flags, Fn unlock) {
  if (mode == Mode::kNone) return unlock();
  if (mode == Mode::kHandOff) {
    __tsan_release(mu);
    return unlock();
  }
  __tsan_mutex_pre_unlock(mu, flags);
  unlock();
  __tsan_mutex_post_unlock(mu, flags);
}

// A wait that releases the mutex and holds it again when it returns
// (Await, CondVar::Wait): an unlock before and a lock after, what the
// library does in between (conditions it evaluates included) ignored, as
// Abseil's own annotations do.
template <typename Fn>
auto Waiting(Mode mode, absl::Mutex* mu, Fn wait) {
  if (mode == Mode::kNone) return wait();
  if (mode == Mode::kHandOff) {
    __tsan_release(mu);
    const auto result = wait();
    __tsan_acquire(mu);
    return result;
  }
  __tsan_mutex_pre_unlock(mu, 0);
  const auto result = wait();
  __tsan_mutex_post_unlock(mu, 0);
  __tsan_mutex_pre_lock(mu, 0);
  __tsan_mutex_post_lock(mu, 0, 0);
  return result;
}

constexpr unsigned kRead = __tsan_mutex_read_lock;

}  // namespace

namespace absl {
ABSL_NAMESPACE_BEGIN

Mutex::~Mutex() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35MutexD2Ev");
  REDS_ANNOTATE;
  if (annotate.mode() == Mode::kFull) __tsan_mutex_destroy(this, __tsan_mutex_not_static);
  next(this);
}

void Mutex::Lock() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35Mutex4LockEv");
  REDS_ANNOTATE;
  Locking(annotate.mode(), this, 0, [&] { return next(this), true; });
}

void Mutex::Unlock() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35Mutex6UnlockEv");
  REDS_ANNOTATE;
  Unlocking(annotate.mode(), this, 0, [&] { next(this); });
}

bool Mutex::TryLock() {
  REDS_NEXT(bool (*)(Mutex*), "_ZN4absl7debian35Mutex7TryLockEv");
  REDS_ANNOTATE;
  return Locking(annotate.mode(), this, __tsan_mutex_try_lock, [&] { return next(this); });
}

void Mutex::ReaderLock() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35Mutex10ReaderLockEv");
  REDS_ANNOTATE;
  Locking(annotate.mode(), this, kRead, [&] { return next(this), true; });
}

void Mutex::ReaderUnlock() {
  REDS_NEXT(void (*)(Mutex*), "_ZN4absl7debian35Mutex12ReaderUnlockEv");
  REDS_ANNOTATE;
  Unlocking(annotate.mode(), this, kRead, [&] { next(this); });
}

bool Mutex::ReaderTryLock() {
  REDS_NEXT(bool (*)(Mutex*), "_ZN4absl7debian35Mutex13ReaderTryLockEv");
  REDS_ANNOTATE;
  return Locking(annotate.mode(), this, __tsan_mutex_try_read_lock, [&] { return next(this); });
}

void Mutex::LockWhen(const Condition& cond) {
  REDS_NEXT(void (*)(Mutex*, const Condition&), "_ZN4absl7debian35Mutex8LockWhenERKNS0_9ConditionE");
  REDS_ANNOTATE;
  Locking(annotate.mode(), this, 0, [&] { return next(this, cond), true; });
}

// The timed locks hold the mutex whatever they return.
bool Mutex::LockWhenWithTimeout(const Condition& cond, Duration timeout) {
  REDS_NEXT(bool (*)(Mutex*, const Condition&, Duration),
            "_ZN4absl7debian35Mutex19LockWhenWithTimeoutERKNS0_9ConditionENS0_8DurationE");
  REDS_ANNOTATE;
  bool met = false;
  Locking(annotate.mode(), this, 0, [&] { return met = next(this, cond, timeout), true; });
  return met;
}

bool Mutex::LockWhenWithDeadline(const Condition& cond, Time deadline) {
  REDS_NEXT(bool (*)(Mutex*, const Condition&, Time),
            "_ZN4absl7debian35Mutex20LockWhenWithDeadlineERKNS0_9ConditionENS0_4TimeE");
  REDS_ANNOTATE;
  bool met = false;
  Locking(annotate.mode(), this, 0, [&] { return met = next(this, cond, deadline), true; });
  return met;
}

void Mutex::Await(const Condition& cond) {
  REDS_NEXT(void (*)(Mutex*, const Condition&), "_ZN4absl7debian35Mutex5AwaitERKNS0_9ConditionE");
  REDS_ANNOTATE;
  Waiting(annotate.mode(), this, [&] { return next(this, cond), true; });
}

bool Mutex::AwaitWithTimeout(const Condition& cond, Duration timeout) {
  REDS_NEXT(bool (*)(Mutex*, const Condition&, Duration),
            "_ZN4absl7debian35Mutex16AwaitWithTimeoutERKNS0_9ConditionENS0_8DurationE");
  REDS_ANNOTATE;
  return Waiting(annotate.mode(), this, [&] { return next(this, cond, timeout); });
}

bool Mutex::AwaitWithDeadline(const Condition& cond, Time deadline) {
  REDS_NEXT(bool (*)(Mutex*, const Condition&, Time),
            "_ZN4absl7debian35Mutex17AwaitWithDeadlineERKNS0_9ConditionENS0_4TimeE");
  REDS_ANNOTATE;
  return Waiting(annotate.mode(), this, [&] { return next(this, cond, deadline); });
}

void CondVar::Wait(Mutex* mu) {
  REDS_NEXT(void (*)(CondVar*, Mutex*), "_ZN4absl7debian37CondVar4WaitEPNS0_5MutexE");
  REDS_ANNOTATE;
  Waiting(annotate.mode(), mu, [&] { return next(this, mu), true; });
}

bool CondVar::WaitWithTimeout(Mutex* mu, Duration timeout) {
  REDS_NEXT(bool (*)(CondVar*, Mutex*, Duration),
            "_ZN4absl7debian37CondVar15WaitWithTimeoutEPNS0_5MutexENS0_8DurationE");
  REDS_ANNOTATE;
  return Waiting(annotate.mode(), mu, [&] { return next(this, mu, timeout); });
}

bool CondVar::WaitWithDeadline(Mutex* mu, Time deadline) {
  REDS_NEXT(bool (*)(CondVar*, Mutex*, Time),
            "_ZN4absl7debian37CondVar16WaitWithDeadlineEPNS0_5MutexENS0_4TimeE");
  REDS_ANNOTATE;
  return Waiting(annotate.mode(), mu, [&] { return next(this, mu, deadline); });
}

void Notification::Notify() {
  REDS_NEXT(void (*)(Notification*), "_ZN4absl7debian312Notification6NotifyEv");
  REDS_ANNOTATE;
  if (annotate.mode() != Mode::kNone) __tsan_release(Flag(this));
  next(this);
}

void Notification::WaitForNotification() const {
  REDS_NEXT(void (*)(const Notification*), "_ZNK4absl7debian312Notification19WaitForNotificationEv");
  REDS_ANNOTATE;
  next(this);
  if (annotate.mode() != Mode::kNone) __tsan_acquire(Flag(this));
}

bool Notification::WaitForNotificationWithTimeout(Duration timeout) const {
  REDS_NEXT(bool (*)(const Notification*, Duration),
            "_ZNK4absl7debian312Notification30WaitForNotificationWithTimeoutENS0_8DurationE");
  REDS_ANNOTATE;
  const bool notified = next(this, timeout);
  if (notified && annotate.mode() != Mode::kNone) __tsan_acquire(Flag(this));
  return notified;
}

bool Notification::WaitForNotificationWithDeadline(Time deadline) const {
  REDS_NEXT(bool (*)(const Notification*, Time),
            "_ZNK4absl7debian312Notification31WaitForNotificationWithDeadlineENS0_4TimeE");
  REDS_ANNOTATE;
  const bool notified = next(this, deadline);
  if (notified && annotate.mode() != Mode::kNone) __tsan_acquire(Flag(this));
  return notified;
}

ABSL_NAMESPACE_END
}  // namespace absl
