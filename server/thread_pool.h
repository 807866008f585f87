// A fixed pool of worker threads with a bounded queue, for the unary RPCs'
// work (ScoreEpisode, InferSubtask) so it never runs on gRPC threads.
// Thread-safe.
#ifndef REDS_SERVER_THREAD_POOL_H_
#define REDS_SERVER_THREAD_POOL_H_

#include <deque>
#include <functional>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"

namespace reds {

class ThreadPool {
 public:
  ThreadPool(int threads, int max_queued);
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
