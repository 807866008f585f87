// A team of helper threads for the packed forward's parallel loops.
//
// The packed forward splits each large linear layer across the calling
// thread's LibTorch threads with at::parallel_for. With sleeping OpenMP
// workers (reds-server's OMP_WAIT_POLICY=PASSIVE) every such loop wakes the
// workers again, a few tens of microseconds each on a VM, dozens of times per
// stream step (docs/BENCHMARKS.md, "Spinning OpenMP workers"); with spinning
// workers they burn their cores between steps too. A ForwardTeam's helpers
// are woken at the first split loop of a packed call (each FastForward call
// holds a ForwardTeam::Scope: the encoder, the temporal model, a head), spin
// while it runs and sleep when it returns, so they never spin beside
// LibTorch's own forwards: one parallel region per packed call.
//
// Work is claimed chunk by chunk from a shared counter, so a helper that the
// machine has not scheduled leaves its chunks to the caller instead of
// holding it up. Each output is computed by one chunk with the same kernel
// as the serial loop, so results do not depend on the split.
//
// On a machine with no idle core the helpers help little and cost much: a
// helper descheduled while it holds a chunk stalls the caller for a
// scheduler time slice, and a spinning helper takes CPU time from the caller
// and everything else. So a team backs off, sending its helpers to sleep and
// running its loops on the caller alone for a while (5 ms, doubling at each
// back-off that follows a try of the team, up to 0.5 s; halved back by every
// window of loops without cause), when the caller has waited more than kStallMicros for
// its helpers, or when over the last kShareWindow split loops the helpers ran
// less than kMinHelperShare of the chunks (an even split gives them
// (threads - 1) / threads). Quiet, neither happens and the team stays on.
#ifndef REDS_MODEL_INTERNAL_FORWARD_TEAM_H_
#define REDS_MODEL_INTERNAL_FORWARD_TEAM_H_

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <thread>
#include <vector>

#include "absl/functional/function_ref.h"

namespace reds {

class ForwardTeam {
 public:
  // `helpers` threads besides the caller (at least 1); `min_backoff_ns`: the
  // first back-off's length (tests shorten or lengthen it).
  explicit ForwardTeam(int helpers, int64_t min_backoff_ns = kMinBackoffNs);
  ~ForwardTeam();
  ForwardTeam(const ForwardTeam&) = delete;
  ForwardTeam& operator=(const ForwardTeam&) = delete;

  int threads() const { return static_cast<int>(helpers_.size()) + 1; }
  // Loops that ParallelFor split over the team so far (for tests).
  int64_t split_loops() const { return split_loops_; }
  // Loops where the caller waited on a helper past kStallMicros, and loops
  // run on the caller alone while the team backed off (for tests and logs).
  int64_t stalls() const { return stalls_; }
  int64_t backed_off_loops() const { return backed_off_loops_; }
  int64_t backoffs() const { return backoffs_; }

  // A wait past this many microseconds for the helpers counts as a stall;
  // back-offs last from kMinBackoffNs to kMaxBackoffNs.
  static constexpr int64_t kStallMicros = 200;
  static constexpr int64_t kMinBackoffNs = 5'000'000;    // 5 ms
  static constexpr int64_t kMaxBackoffNs = 500'000'000;  // 0.5 s
  static constexpr int kShareWindow = 32;
  static constexpr double kMinHelperShare = 0.2;

  // Runs fn(begin, end) over [0, n) in chunks of at least `grain`, the
  // calling thread taking part; returns when every chunk is done. Only from
  // the thread that holds the team's Scope; fn must not throw.
  void ParallelFor(int64_t n, int64_t grain, absl::FunctionRef<void(int64_t, int64_t)> fn);

  // While alive, the calling thread's packed forwards use its team of
  // `threads` threads (created on first use, one per calling thread, kept
  // for the thread's life); the helpers spin from the first split loop to
  // the scope's end. threads <= 1, teams off (SetForwardTeamsEnabled) or an
  // outer scope alive: no new team (an outer one stays current).
  class Scope {
   public:
    explicit Scope(int threads);
    ~Scope();
    Scope(const Scope&) = delete;
    Scope& operator=(const Scope&) = delete;

   private:
    ForwardTeam* team_ = nullptr;
    ForwardTeam* previous_ = nullptr;
  };

  // The calling thread's active team, or null.
  static ForwardTeam* Current();

 private:
  void Activate();
  void Deactivate();
  void HelperLoop();
  // Claims and runs chunks of job `epoch` until none is left; returns how
  // many this thread ran.
  int64_t RunChunks(uint32_t epoch);
  // Starts a back-off (the helpers sleep, loops run on the caller alone).
  void BackOff();

  std::vector<std::thread> helpers_;
  std::mutex mutex_;
  std::condition_variable wake_;
  bool stop_ = false;                 // guarded by mutex_
  std::atomic<bool> active_{false};   // a Scope is alive: helpers spin
  // The job: its epoch (high 32 bits), its chunk count (16 bits) and the
  // next unclaimed chunk (low 16 bits), so that a claim is valid or not from
  // this word alone.
  std::atomic<uint64_t> claim_{0};
  std::atomic<int64_t> done_{0};      // chunks finished of the current job
  // The current job's fields, written before claim_ publishes its epoch and
  // stable while any of its chunks is claimed and unfinished.
  const absl::FunctionRef<void(int64_t, int64_t)>* fn_ = nullptr;
  int64_t n_ = 0, chunk_ = 0;
  uint32_t epoch_ = 0;  // the caller's last job
  bool awake_ = false;  // the caller woke the helpers in this scope
  int64_t split_loops_ = 0;
  // Back-off (caller's thread only): loops run serially until serial_until_
  // (steady clock, nanoseconds); backoff_ns_ is the next back-off's length.
  const int64_t min_backoff_ns_;
  int64_t serial_until_ = 0;
  int64_t backoff_ns_ = 0;
  int64_t stalls_ = 0;
  int64_t backed_off_loops_ = 0;
  int64_t backoffs_ = 0;
  // Over the current window of split loops: loops, chunks, helpers' chunks.
  int window_loops_ = 0;
  int64_t window_chunks_ = 0, window_helper_chunks_ = 0;
};

// Process-wide switch for ForwardTeam::Scope (off unless set: reds-server's
// --forward_team).
void SetForwardTeamsEnabled(bool enabled);
bool ForwardTeamsEnabled();

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_FORWARD_TEAM_H_
