// The model side of Score streams, without gRPC: steps of many streams are
// queued in the batcher (batcher.h) and scored together, one
// RewardModel::ScoreStreamSteps call per batch. Each step comes with its
// session, a decoder for its frames and a completion callback: the
// batcher's thread decodes the frames of a batch just before its model call
// (so PNG / JPEG decoding never runs on an RPC thread, and a step refused or
// expired for load is never decoded), scores them and calls each step's
// callback exactly once.
//
// Thread safety: thread-safe. Callbacks run on the batcher's thread.
#ifndef REDS_SERVER_STREAM_SCORER_H_
#define REDS_SERVER_STREAM_SCORER_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "model/reward_model.h"
#include "server/batcher.h"
#include "server/server_metrics.h"

namespace reds {

// Where one step's time went (docs/SERVER.md, ServerTiming).
struct StepTiming {
  int64_t queue_us = 0;    // submitted -> its batch started (decoding the batch)
  int64_t decode_us = 0;   // its own frames
  int64_t compute_us = 0;  // the model call of its batch
  int batch_size = 0;      // steps in that call
  int frames_encoded = 0;  // frames the encoder ran on in that call
};

class StreamScorer {
 public:
  // Fills `frames` (model camera order) from the step's request; an error is
  // the step's answer (it is not scored).
  using Decode = std::function<absl::Status(StepFrames* frames)>;
  // The step's score, or why it has none: the decoder's error, INTERNAL for
  // a failed model call, DEADLINE_EXCEEDED for a step whose budget ran out
  // in the queue (`timing` then holds the wait in queue_us).
  using Done = std::function<void(absl::StatusOr<StepScore> score, const StepTiming& timing)>;

  struct Step {
    StreamSession* session = nullptr;  // scored with session->model()
    int64_t index = 0;                 // the step's index (messages)
    int64_t deadline_ns = 0;           // latest start of its batch; 0 = none
    absl::Duration step_timeout;       // the budget it was given (messages)
    Decode decode;
    Done done;
  };

  // `score_threads`: LibTorch threads of the batcher's thread (0 = every
  // core). `metrics` must outlive the scorer.
  StreamScorer(BatcherOptions options, int score_threads, ServerMetrics* metrics);
  ~StreamScorer();  // Stop()

  // The batcher's admission rule for a step with this deadline, now
  // (StepBatcher::Admit): lets a caller refuse before any per-step work.
  // A refusal is counted (steps_refused{overload}).
  absl::Status Admit(int64_t deadline_ns) const;
  // Queues `step`; its `done` is then called exactly once. On error (queue
  // full, overload, stopped: StepBatcher::Submit's statuses, the first two
  // counted in steps_refused) `done` is never called.
  absl::Status Submit(Step step);

  // A stream of `model` opens or closes (the batch-fill target).
  void AddSession(const RewardModel* model);
  void RemoveSession(const RewardModel* model);

  // Scores what is queued, then stops. Idempotent.
  void Stop();

 private:
  struct Item : BatchItem {
    Step step;
  };
  void RunBatch(std::vector<std::unique_ptr<Item>>& batch);
  void Expire(std::unique_ptr<Item> item, int64_t now_ns);

  const int score_threads_;
  ServerMetrics* const metrics_;
  TypedBatcher<Item> batcher_;  // last: its thread uses the members above
};

// Pins the calling scoring thread's LibTorch threads to `threads` (once per
// thread; 0 = every core).
void UseScoreThreads(int threads);

}  // namespace reds

#endif  // REDS_SERVER_STREAM_SCORER_H_
