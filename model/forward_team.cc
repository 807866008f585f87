#include "model/internal/forward_team.h"

#include <algorithm>
#include <chrono>
#include <memory>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

namespace reds {
namespace {

std::atomic<bool> g_teams_enabled{false};
thread_local ForwardTeam* t_current = nullptr;
thread_local std::unique_ptr<ForwardTeam> t_team;

constexpr int kChunksPerThread = 4;  // claims per thread and loop: room to steal
constexpr uint64_t kCountBits = 16, kCountMask = (uint64_t{1} << kCountBits) - 1;

int64_t NowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

uint64_t Pack(uint32_t epoch, uint64_t chunks, uint64_t next) {
  return (uint64_t{epoch} << 32) | (chunks << kCountBits) | next;
}
uint32_t EpochOf(uint64_t word) { return static_cast<uint32_t>(word >> 32); }
uint64_t ChunksOf(uint64_t word) { return (word >> kCountBits) & kCountMask; }
uint64_t NextOf(uint64_t word) { return word & kCountMask; }

void Relax() {
#if defined(__x86_64__) || defined(__i386__)
  _mm_pause();
#else
  std::this_thread::yield();
#endif
}

}  // namespace

void SetForwardTeamsEnabled(bool enabled) { g_teams_enabled.store(enabled, std::memory_order_relaxed); }
bool ForwardTeamsEnabled() { return g_teams_enabled.load(std::memory_order_relaxed); }

ForwardTeam::ForwardTeam(int helpers, int64_t min_backoff_ns) : min_backoff_ns_(min_backoff_ns) {
  for (int i = 0; i < std::max(1, helpers); ++i) helpers_.emplace_back([this] { HelperLoop(); });
}

ForwardTeam::~ForwardTeam() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  active_.store(false, std::memory_order_release);
  wake_.notify_all();
  for (std::thread& t : helpers_) t.join();
}

ForwardTeam* ForwardTeam::Current() { return t_current; }

void ForwardTeam::Activate() {
  if (awake_) return;
  awake_ = true;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    active_.store(true, std::memory_order_release);
  }
  wake_.notify_all();
}

void ForwardTeam::Deactivate() {
  if (!awake_) return;
  awake_ = false;
  active_.store(false, std::memory_order_release);
}

void ForwardTeam::HelperLoop() {
  uint32_t seen = 0;
  for (;;) {
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [this] { return stop_ || active_.load(std::memory_order_acquire); });
      if (stop_) return;
    }
    while (active_.load(std::memory_order_acquire)) {
      const uint32_t epoch = EpochOf(claim_.load(std::memory_order_acquire));
      if (epoch != seen) {
        seen = epoch;
        RunChunks(epoch);
      } else {
        Relax();
      }
    }
  }
}

int64_t ForwardTeam::RunChunks(uint32_t epoch) {
  uint64_t word = claim_.load(std::memory_order_acquire);
  int64_t ran = 0;
  for (;;) {
    if (EpochOf(word) != epoch || NextOf(word) >= ChunksOf(word)) return ran;
    if (!claim_.compare_exchange_weak(word, word + 1, std::memory_order_acq_rel,
                                      std::memory_order_acquire)) {
      continue;  // word was reloaded
    }
    // A valid claim: the job's fields stay as they are until it is done.
    const int64_t begin = static_cast<int64_t>(NextOf(word)) * chunk_;
    const int64_t end = std::min(n_, begin + chunk_);
    (*fn_)(begin, end);
    ++ran;
    done_.fetch_add(1, std::memory_order_acq_rel);
    word = claim_.load(std::memory_order_acquire);
  }
}

void ForwardTeam::ParallelFor(int64_t n, int64_t grain, absl::FunctionRef<void(int64_t, int64_t)> fn) {
  if (n <= 0) return;
  const int64_t max_chunks = std::min<int64_t>(kChunksPerThread * threads(), kCountMask);
  const int64_t chunks = std::clamp<int64_t>((n + std::max<int64_t>(grain, 1) - 1) / std::max<int64_t>(grain, 1),
                                             1, max_chunks);
  if (chunks == 1) {
    fn(0, n);
    return;
  }
  if (serial_until_ != 0) {
    if (NowNs() < serial_until_) {
      ++backed_off_loops_;
      fn(0, n);
      return;
    }
    serial_until_ = 0;  // try the team again
  }
  ++split_loops_;
  Activate();  // the helpers wake at the scope's first split loop
  fn_ = &fn;
  n_ = n;
  chunk_ = (n + chunks - 1) / chunks;
  const int64_t used = (n + chunk_ - 1) / chunk_;  // chunks that hold work
  done_.store(0, std::memory_order_relaxed);
  ++epoch_;
  if (epoch_ == 0) ++epoch_;  // 0 is the helpers' "seen nothing"
  claim_.store(Pack(epoch_, static_cast<uint64_t>(used), 0), std::memory_order_release);
  const int64_t mine = RunChunks(epoch_);
  int spins = 0;
  int64_t wait_start = 0;
  bool stalled = false;
  while (done_.load(std::memory_order_acquire) < used) {
    if (++spins < 256) {
      Relax();
      continue;
    }
    // Waiting longer than a chunk takes: time it.
    const int64_t now = NowNs();
    if (wait_start == 0) wait_start = now;
    if (!stalled && now - wait_start > kStallMicros * 1000) stalled = true;
    if (spins < 4096) {
      Relax();
    } else {
      std::this_thread::yield();  // a helper was descheduled mid-chunk
    }
  }
  window_chunks_ += used;
  window_helper_chunks_ += used - mine;
  if (stalled) {
    ++stalls_;
    BackOff();
  } else if (++window_loops_ == kShareWindow) {
    if (window_helper_chunks_ < kMinHelperShare * window_chunks_) {
      BackOff();
    } else {
      backoff_ns_ /= 2;  // a good window: the next back-off starts shorter
      window_loops_ = 0;
      window_chunks_ = window_helper_chunks_ = 0;
    }
  }
}

void ForwardTeam::BackOff() {
  ++backoffs_;
  backoff_ns_ = std::clamp(2 * backoff_ns_, min_backoff_ns_, std::max(min_backoff_ns_, kMaxBackoffNs));
  serial_until_ = NowNs() + backoff_ns_;
  window_loops_ = 0;
  window_chunks_ = window_helper_chunks_ = 0;
  Deactivate();
}

ForwardTeam::Scope::Scope(int threads) {
  previous_ = t_current;
  if (threads <= 1 || !ForwardTeamsEnabled() || previous_ != nullptr) return;
  if (t_team == nullptr || t_team->threads() != threads) {
    t_team = std::make_unique<ForwardTeam>(threads - 1);
  }
  team_ = t_team.get();
  t_current = team_;
}

ForwardTeam::Scope::~Scope() {
  if (team_ == nullptr) return;
  team_->Deactivate();
  t_current = previous_;
}

}  // namespace reds
