#include "server/batcher.h"

#include <algorithm>
#include <set>

#include "absl/strings/str_cat.h"

namespace reds {

StepBatcher::StepBatcher(BatcherOptions options, Runner runner)
    : options_(options), runner_(std::move(runner)) {
  worker_ = std::thread([this] { Loop(); });
}

StepBatcher::~StepBatcher() { Stop(); }

absl::Status StepBatcher::Submit(std::unique_ptr<BatchItem>& item) {
  absl::MutexLock lock(&mu_);
  if (stop_) return absl::UnavailableError("server is shutting down");
  if (static_cast<int>(queue_.size()) >= options_.max_queued) {
    return absl::ResourceExhaustedError(
        absl::StrCat("scoring queue full (", options_.max_queued, " steps waiting)"));
  }
  item->enqueued_ns = absl::GetCurrentTimeNanos();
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
    mu_.Unlock();
    runner_(batch);
    batch.clear();
    mu_.Lock();
  }
}

}  // namespace reds
