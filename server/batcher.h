// Dynamic batching of stream steps. Items are queued by many sessions and run
// by one worker thread in batches: items of one group (one model version)
// only, never two items of one session in a batch, up to max_batch_size. The
// worker runs a batch at once when it holds an item of every active session
// of the group (so a single stream never waits), otherwise it waits at most
// max_queue_delay after the oldest item for more. A full queue refuses items
// with RESOURCE_EXHAUSTED instead of slowing everyone down.
//
// Framework-free: the runner callback does the work. Thread-safe.
#ifndef REDS_SERVER_BATCHER_H_
#define REDS_SERVER_BATCHER_H_

#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace reds {

// One queued unit of work; the server derives its step item from it.
class BatchItem {
 public:
  virtual ~BatchItem() = default;
  const void* group = nullptr;    // items batch only with items of their group
  const void* session = nullptr;  // never two items of one session in a batch
  int64_t enqueued_ns = 0;        // set by Submit (absl::GetCurrentTimeNanos)
};

struct BatcherOptions {
  int max_batch_size = 32;
  absl::Duration max_queue_delay = absl::Microseconds(500);
  int max_queued = 1024;  // items waiting (all groups)
};

class StepBatcher {
 public:
  // Called on the worker thread with a non-empty batch of one group.
  using Runner = std::function<void(std::vector<std::unique_ptr<BatchItem>>& batch)>;

  StepBatcher(BatcherOptions options, Runner runner);
  ~StepBatcher();  // Stop()

  // Queues an item. RESOURCE_EXHAUSTED if max_queued items wait;
  // UNAVAILABLE after Stop. On error the item is not taken (returned back).
  absl::Status Submit(std::unique_ptr<BatchItem>& item);

  // Sessions of a group that may submit (the batch-fill target).
  void AddSession(const void* group);
  void RemoveSession(const void* group);

  // Runs what is queued, then stops the worker. Idempotent.
  void Stop();

  int queued() const;

 private:
  void Loop();

  const BatcherOptions options_;
  const Runner runner_;
  mutable absl::Mutex mu_;
  absl::CondVar cv_;
  std::deque<std::unique_ptr<BatchItem>> queue_ ABSL_GUARDED_BY(mu_);
  std::map<const void*, int> active_ ABSL_GUARDED_BY(mu_);
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  std::thread worker_;
};

}  // namespace reds

#endif  // REDS_SERVER_BATCHER_H_
