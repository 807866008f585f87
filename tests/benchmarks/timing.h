// Timing helpers shared by the benchmark executables.
#ifndef REDS_TESTS_BENCHMARKS_TIMING_H_
#define REDS_TESTS_BENCHMARKS_TIMING_H_

#include <chrono>

namespace reds::bench {

using Clock = std::chrono::steady_clock;

inline double Seconds(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

// Runs `fn` once to warm up, then repeatedly for at least `seconds` and
// `min_calls` calls; returns calls per second.
template <typename Fn>
double Rate(double seconds, Fn fn, int min_calls = 1) {
  fn();
  int calls = 0;
  const auto start = Clock::now();
  do {
    fn();
    ++calls;
  } while (Seconds(start) < seconds || calls < min_calls);
  return calls / Seconds(start);
}

}  // namespace reds::bench

#endif  // REDS_TESTS_BENCHMARKS_TIMING_H_
