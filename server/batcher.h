// Dynamic batching of stream steps. Items are queued by many sessions and run
// by one worker thread in batches: items of one group (one model version)
// only, never two items of one session in a batch, up to max_batch_size. The
// worker runs a batch at once when it holds an item of every active session
// of the group (so a single stream never waits), otherwise it waits at most
// max_queue_delay after the oldest item for more. A full queue refuses items
// with RESOURCE_EXHAUSTED instead of slowing everyone down.
//
// Overload: an item may carry a deadline (the latest time its batch may
// start). Submit refuses it at once with RESOURCE_EXHAUSTED when the rest of
// the running batch plus the full batches of the items queued ahead of it,
// at the measured time per batch, would not let it start before that
// deadline; an item whose deadline passes while it waits is taken out
// of the queue before any model call and handed to the expiry callback. So
// admitted items wait at most their budget, and the excess is refused early.
//
// A refusal on arrival carries an estimate of when the same item would be
// admitted (RetryAfter, proto/retry_after.h; none before a batch was
// measured): the time until the queue ahead has drained
// to what its budget allows. The stream handler passes it on to the client
// (StreamError.retry_after_ms), so a loop can wait instead of resending into
// the overload.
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
#include "proto/retry_after.h"

namespace reds {

// One queued unit of work: the keys the batcher reads. A caller's items
// derive from it and carry their payload (TypedBatcher hands them back).
class BatchItem {
 public:
  virtual ~BatchItem() = default;
  const void* group = nullptr;    // items batch only with items of their group
  const void* session = nullptr;  // never two items of one session in a batch
  int64_t enqueued_ns = 0;        // set by Submit (absl::GetCurrentTimeNanos)
  int64_t deadline_ns = 0;        // latest batch start; 0 = none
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
  // Called on the worker thread, outside the lock, with an item whose
  // deadline passed before its batch started (it never reaches the runner).
  using Expired = std::function<void(std::unique_ptr<BatchItem> item, int64_t now_ns)>;

  // Without an expiry callback, deadlines are ignored.
  StepBatcher(BatcherOptions options, Runner runner, Expired expired = nullptr);
  ~StepBatcher();  // Stop()

  // Queues an item. RESOURCE_EXHAUSTED if max_queued items wait or if the
  // item's deadline cannot be met behind what is queued (both with a
  // RetryAfter estimate once a batch was measured); UNAVAILABLE after
  // Stop. On error the item is not taken (returned back), and `refused` (if
  // given) names why: "queue_full", "overload" or "stopped".
  absl::Status Submit(std::unique_ptr<BatchItem>& item, const char** refused = nullptr);

  // Sessions of a group that may submit (the batch-fill target).
  void AddSession(const void* group);
  void RemoveSession(const void* group);

  // Runs what is queued, then stops the worker. Idempotent.
  void Stop();

  int queued() const;
  // The admission rule of Submit for an item with this deadline, now: OK or
  // the RESOURCE_EXHAUSTED Submit would answer. Lets a caller refuse before
  // it does per-step work (decoding frames); Submit checks again.
  absl::Status Admit(int64_t deadline_ns) const;
  // The measured model time of a batch (moving average), ns; 0 before the
  // first batch.
  int64_t batch_ns() const;

 private:
  void Loop();
  absl::Status AdmitLocked(int64_t deadline_ns, int64_t now_ns) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // What is left of the running batch at its measured time; 0 when idle.
  int64_t RunningLeftLocked(int64_t now_ns) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const BatcherOptions options_;
  const Runner runner_;
  const Expired expired_;
  mutable absl::Mutex mu_;
  absl::CondVar cv_;
  std::deque<std::unique_ptr<BatchItem>> queue_ ABSL_GUARDED_BY(mu_);
  std::map<const void*, int> active_ ABSL_GUARDED_BY(mu_);
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  int64_t batch_ns_ ABSL_GUARDED_BY(mu_) = 0;          // 0 until the first batch
  int64_t running_since_ns_ ABSL_GUARDED_BY(mu_) = 0;  // start of the running batch; 0 = idle
  std::thread worker_;
};

// A StepBatcher whose items all have type `Item` (derived from BatchItem):
// the runner and the expiry callback get them back as `Item`, so no caller
// casts a queue item. Same contract and thread safety as StepBatcher.
template <typename Item>
class TypedBatcher {
 public:
  using Runner = std::function<void(std::vector<std::unique_ptr<Item>>& batch)>;
  using Expired = std::function<void(std::unique_ptr<Item> item, int64_t now_ns)>;

  TypedBatcher(BatcherOptions options, Runner runner, Expired expired = nullptr)
      : batcher_(
            options,
            [runner = std::move(runner)](std::vector<std::unique_ptr<BatchItem>>& batch) {
              std::vector<std::unique_ptr<Item>> items;
              items.reserve(batch.size());
              for (auto& item : batch) items.push_back(Typed(std::move(item)));
              runner(items);
            },
            expired == nullptr ? StepBatcher::Expired()
                               : [expired = std::move(expired)](std::unique_ptr<BatchItem> item,
                                                                int64_t now_ns) {
                                   expired(Typed(std::move(item)), now_ns);
                                 }) {}

  // StepBatcher::Submit; on error the item is handed back in `item`.
  absl::Status Submit(std::unique_ptr<Item>& item, const char** refused = nullptr) {
    std::unique_ptr<BatchItem> base = std::move(item);
    absl::Status submitted = batcher_.Submit(base, refused);
    if (!submitted.ok()) item = Typed(std::move(base));
    return submitted;
  }
  void AddSession(const void* group) { batcher_.AddSession(group); }
  void RemoveSession(const void* group) { batcher_.RemoveSession(group); }
  void Stop() { batcher_.Stop(); }
  int queued() const { return batcher_.queued(); }
  absl::Status Admit(int64_t deadline_ns) const { return batcher_.Admit(deadline_ns); }
  int64_t batch_ns() const { return batcher_.batch_ns(); }

 private:
  // Every item the batcher holds came through Submit as an Item.
  static std::unique_ptr<Item> Typed(std::unique_ptr<BatchItem> item) {
    return std::unique_ptr<Item>(static_cast<Item*>(item.release()));
  }

  StepBatcher batcher_;
};

}  // namespace reds

#endif  // REDS_SERVER_BATCHER_H_
