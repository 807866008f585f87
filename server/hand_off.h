#ifndef REDS_SERVER_HAND_OFF_H_
#define REDS_SERVER_HAND_OFF_H_

// Happens-before edges that run through gRPC's core. A reactor's state may be
// touched by several threads one after another, ordered by gRPC's rules (a
// pool task that calls StartRead() comes before the OnReadDone() it leads to;
// Finish() before OnDone()). gRPC core is not instrumented in TSan builds
// (scripts/test.sh --sanitize thread), so TSan cannot see that order: the
// reactor states it with HandOff() before the call that passes control to
// gRPC and TakeOver() in the callback that receives it back. Both compile to
// nothing in every other build.
#if defined(__SANITIZE_THREAD__)
#include <sanitizer/tsan_interface.h>
#endif

namespace reds {

inline void HandOff(const void* state) {
#if defined(__SANITIZE_THREAD__)
  __tsan_release(const_cast<void*>(state));
#else
  (void)state;
#endif
}

inline void TakeOver(const void* state) {
#if defined(__SANITIZE_THREAD__)
  __tsan_acquire(const_cast<void*>(state));
#else
  (void)state;
#endif
}

}  // namespace reds

#endif  // REDS_SERVER_HAND_OFF_H_
