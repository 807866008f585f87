#include "server/batcher.h"

#include <algorithm>
#include <set>

#include "absl/strings/str_cat.h"
#include "server/thread_pool.h"

namespace reds {

StepBatcher::StepBatcher(BatcherOptions options, Runner runner, Expired expired)
    : options_(options), runner_(std::move(runner)), expired_(std::move(expired)) {
  worker_ = std::thread([this] {
    SetCurrentThreadName("reds-batcher");
    Loop();
  });
}

StepBatcher::~StepBatcher() { Stop(); }

absl::Status StepBatcher::Submit(std::unique_ptr<BatchItem>& item, const char** refused) {
  const char* unused = nullptr;
  if (refused == nullptr) refused = &unused;
  absl::MutexLock lock(&mu_);
  if (stop_) {
    *refused = "stopped";
    return absl::UnavailableError("server is shutting down");
  }
  const int64_t now_ns = absl::GetCurrentTimeNanos();
  if (static_cast<int>(queue_.size()) >= options_.max_queued) {
    *refused = "queue_full";
    // Places free when the worker takes the next batch: about one batch
    // time from now (none before a batch was measured).
    return WithRetryAfter(absl::ResourceExhaustedError(absl::StrCat(
                              "scoring queue full (", options_.max_queued, " steps waiting)")),
                          absl::Nanoseconds(batch_ns_));
  }
  if (absl::Status admitted = AdmitLocked(item->deadline_ns, now_ns); !admitted.ok()) {
    *refused = "overload";
    return admitted;
  }
  item->enqueued_ns = now_ns;
  queue_.push_back(std::move(item));
  cv_.Signal();
  return absl::OkStatus();
}

void StepBatcher::AddSession(const void* group) {
  absl::MutexLock lock(&mu_);
  ++active_[group];
}

void StepBatcher::RemoveSession(const void* group) {
  absl::MutexLock lock(&mu_);
  auto it = active_.find(group);
  if (it != active_.end() && --it->second <= 0) active_.erase(it);
  cv_.Signal();  // a waiting batch may now be complete
}

int StepBatcher::queued() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(queue_.size());
}

absl::Status StepBatcher::Admit(int64_t deadline_ns) const {
  absl::MutexLock lock(&mu_);
  return AdmitLocked(deadline_ns, absl::GetCurrentTimeNanos());
}

absl::Status StepBatcher::AdmitLocked(int64_t deadline_ns, int64_t now_ns) const {
  if (expired_ == nullptr || deadline_ns == 0) return absl::OkStatus();
  // Its batch starts after the batch running now and the full batches of
  // the items queued ahead of it (at the measured time per batch).
  const int64_t ahead = static_cast<int64_t>(queue_.size());
  const int64_t predicted_start_ns =
      now_ns + RunningLeftLocked(now_ns) + (ahead / options_.max_batch_size) * batch_ns_;
  if (deadline_ns > now_ns && predicted_start_ns <= deadline_ns) return absl::OkStatus();
  // The same step, sent again with the same budget, fits once the work
  // ahead has shrunk by the excess (if nothing else arrives meanwhile).
  const int64_t budget_ns = std::max<int64_t>(0, deadline_ns - now_ns);
  return WithRetryAfter(
      absl::ResourceExhaustedError(absl::StrCat(
          "server overloaded: ", ahead, " steps are queued ahead (about ",
          (predicted_start_ns - now_ns) / 1000000, " ms of model time) and this step's budget is ",
          budget_ns / 1000000, " ms; it was not queued (retry later or lower the load)")),
      absl::Nanoseconds(predicted_start_ns - now_ns - budget_ns));
}

int64_t StepBatcher::RunningLeftLocked(int64_t now_ns) const {
  if (running_since_ns_ == 0) return 0;
  return std::max<int64_t>(0, batch_ns_ - (now_ns - running_since_ns_));
}

int64_t StepBatcher::batch_ns() const {
  absl::MutexLock lock(&mu_);
  return batch_ns_;
}

void StepBatcher::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stop_ = true;
    cv_.SignalAll();
  }
  if (worker_.joinable()) worker_.join();
}

void StepBatcher::Loop() {
  std::vector<std::unique_ptr<BatchItem>> batch;
  absl::MutexLock lock(&mu_);
  while (true) {
    while (queue_.empty() && !stop_) cv_.Wait(&mu_);
    if (queue_.empty() && stop_) return;
    // Items whose deadline passed leave the queue before any model call.
    if (expired_ != nullptr) {
      const int64_t now_ns = absl::GetCurrentTimeNanos();
      std::vector<std::unique_ptr<BatchItem>> expired;
      for (auto it = queue_.begin(); it != queue_.end();) {
        if ((*it)->deadline_ns != 0 && (*it)->deadline_ns < now_ns) {
          expired.push_back(std::move(*it));
          it = queue_.erase(it);
        } else {
          ++it;
        }
      }
      if (!expired.empty()) {
        mu_.Unlock();
        for (auto& item : expired) expired_(std::move(item), now_ns);
        mu_.Lock();
        continue;
      }
    }
    // The oldest item's group; candidates: that group, distinct sessions.
    const void* group = queue_.front()->group;
    std::vector<size_t> picked;
    std::set<const void*> sessions;
    for (size_t i = 0; i < queue_.size() && static_cast<int>(picked.size()) < options_.max_batch_size;
         ++i) {
      if (queue_[i]->group != group || sessions.count(queue_[i]->session)) continue;
      sessions.insert(queue_[i]->session);
      picked.push_back(i);
    }
    auto active_it = active_.find(group);
    const int active = active_it == active_.end() ? 1 : std::max(1, active_it->second);
    const int target = std::min(options_.max_batch_size, active);
    const int64_t deadline_ns =
        queue_.front()->enqueued_ns + absl::ToInt64Nanoseconds(options_.max_queue_delay);
    const int64_t now_ns = absl::GetCurrentTimeNanos();
    if (!stop_ && static_cast<int>(picked.size()) < target && now_ns < deadline_ns) {
      cv_.WaitWithTimeout(&mu_, absl::Nanoseconds(deadline_ns - now_ns));
      continue;  // re-evaluate with whatever arrived
    }
    batch.clear();
    for (auto it = picked.rbegin(); it != picked.rend(); ++it) {
      batch.push_back(std::move(queue_[*it]));
      queue_.erase(queue_.begin() + static_cast<std::ptrdiff_t>(*it));
    }
    std::reverse(batch.begin(), batch.end());
    const int64_t start_ns = absl::GetCurrentTimeNanos();
    running_since_ns_ = start_ns;
    mu_.Unlock();
    runner_(batch);
    const int64_t took_ns = std::max<int64_t>(1, absl::GetCurrentTimeNanos() - start_ns);
    batch.clear();
    mu_.Lock();
    running_since_ns_ = 0;
    // Moving average of a batch's model time, for admission.
    batch_ns_ = batch_ns_ == 0 ? took_ns : (7 * batch_ns_ + took_ns) / 8;
  }
}

}  // namespace reds
