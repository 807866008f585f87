// TSan builds only: checks that tsan_absl_annotations.cc makes Debian's
// Abseil visible to TSan without blinding it. Without an argument, counters
// shared by two threads through absl::Mutex (Lock, Await), absl::CondVar and
// absl::Notification must give no report; with "race", one unguarded
// increment must still be reported (CTest expects the report).
#include <cstdio>
#include <cstring>
#include <thread>

#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"

int main(int argc, char** argv) {
  const bool race = argc > 1 && std::strcmp(argv[1], "race") == 0;
  absl::Mutex mu;
  absl::CondVar cv;
  int guarded = 0;
  int signalled = 0;
  int published = 0;
  int unguarded = 0;
  absl::Notification done;
  std::thread other([&] {
    for (int i = 0; i < 1000; ++i) {
      absl::MutexLock lock(&mu);
      ++guarded;
    }
    {
      absl::MutexLock lock(&mu);
      signalled = 1;
      cv.Signal();
    }
    published = 1;
    done.Notify();
    if (race) ++unguarded;
  });
  for (int i = 0; i < 1000; ++i) {
    absl::MutexLock lock(&mu);
    ++guarded;
  }
  {
    absl::MutexLock lock(&mu);
    while (signalled == 0) cv.WaitWithTimeout(&mu, absl::Milliseconds(10));
    mu.Await(absl::Condition(+[](int* g) { return *g == 2000; }, &guarded));
  }
  done.WaitForNotification();
  const int seen = published;
  if (race) ++unguarded;
  other.join();
  std::printf("guarded %d, published %d\n", guarded, seen);
  return guarded == 2000 && seen == 1 ? 0 : 1;
}
