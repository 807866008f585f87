// A fixed pool of worker threads with a bounded queue, for the work of the
// RPCs (ScoreEpisode, InferSubtask, the lifecycle calls, Score stream
// starts) so it never runs on gRPC threads. The threads carry the pool's
// name (SetCurrentThreadName), so a debugger, `top -H` or a test sees where
// work runs. Thread-safe.
#ifndef REDS_SERVER_THREAD_POOL_H_
#define REDS_SERVER_THREAD_POOL_H_

#include <deque>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"

namespace reds {

// Names the calling thread (Linux: at most 15 characters are kept).
void SetCurrentThreadName(const std::string& name);
// The calling thread's name ("" where it cannot be read).
std::string CurrentThreadName();

class ThreadPool {
 public:
  // `threads` (at least 1) threads named `name`.
  ThreadPool(int threads, int max_queued, std::string name = "reds-pool");
  ~ThreadPool();  // runs what is queued, then joins

  // RESOURCE_EXHAUSTED when max_queued tasks wait; UNAVAILABLE after Stop.
  absl::Status Schedule(std::function<void()> task);
  void Stop();

 private:
  void Loop();
  const int max_queued_;
  absl::Mutex mu_;
  std::deque<std::function<void()>> queue_ ABSL_GUARDED_BY(mu_);
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<std::thread> threads_;
};

}  // namespace reds

#endif  // REDS_SERVER_THREAD_POOL_H_
