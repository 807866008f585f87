// One Score stream's work, without gRPC: each request message (start, step,
// reset) becomes exactly one answer, either a response to write back or the
// status that ends the stream. ScoreStreamCore runs the protocol (scoring.h)
// where the work belongs: a start (resolving the model, and encoding
// custom instructions with the text encoder) and a CandidatesRequest's
// forks on the start pool, a step's
// frame decoding and model call on the batcher's thread (stream_scorer.h),
// only cheap checks on the caller's thread. The gRPC reactor
// (rpc/reward_service.cc) reads, hands each message here and writes.
//
// Thread safety: one message at a time per stream (the next one is handed
// in after the answer to the previous one came back); the answer may come
// on another thread. StreamContext's members are constant after
// construction.
#ifndef REDS_SERVER_SCORE_STREAM_H_
#define REDS_SERVER_SCORE_STREAM_H_

#include <atomic>
#include <cstdint>
#include <functional>

#include "absl/status/status.h"
#include "absl/time/time.h"
#include "reds/v1/reward.pb.h"
#include "server/frames.h"
#include "server/limits.h"
#include "server/scoring.h"
#include "server/server_metrics.h"
#include "server/stream_scorer.h"
#include "server/thread_pool.h"
#include "server/version_registry.h"

namespace reds {

// What every stream of a server shares.
struct StreamContext {
  // The caller's tenant and its registry (server/tenants.h), set per stream.
  std::string tenant = "default";
  const VersionRegistry* registry = nullptr;
  StreamScorer* scorer = nullptr;
  ThreadPool* start_pool = nullptr;  // runs starts and candidates
  ServerMetrics* metrics = nullptr;
  std::atomic<uint64_t>* next_session_id = nullptr;
  int64_t max_frame_bytes = 4 << 20;
  RequestLimits limits;
  // The longest budget of a step from arrival to the start of its model
  // batch (a session may ask for less: ScoreOptions.step_timeout_ms).
  absl::Duration step_timeout = absl::Seconds(5);
  absl::Duration idle_timeout = absl::Seconds(60);  // told to the client
  int score_threads = 0;  // LibTorch threads of a start's text encoder; 0 = every core
  FrameDecoder decoder;   // empty: DecodeFrame
};

class ScoreStreamCore {
 public:
  // `end` is OK when the response holds the answer to write (SessionStarted,
  // a StepResult, a reset, or an in-stream StreamError: the stream goes on),
  // otherwise the status that ends the stream.
  using Answer = std::function<void(const absl::Status& end)>;

  explicit ScoreStreamCore(const StreamContext* context);
  ~ScoreStreamCore();  // the session leaves the batcher's fill target

  // Handles `request`, which arrived at `received_ns`; `stream_deadline_ns`
  // is the stream's own deadline (0: none), which bounds a step's budget.
  // `answer` is called exactly once, on this thread or on a worker thread;
  // `request` and `response` must stay as they are until then. Errors that
  // end the stream: ScoreProtocol's (a start's, a step out of order, a
  // reset or candidates before the start), an empty request
  // (INVALID_ARGUMENT), a start or candidates the start pool cannot take (its
  // status). In-stream errors: ScoreProtocol::ScoreCandidates's, a step
  // refused for load (RESOURCE_EXHAUSTED with retry_after_ms) or expired in
  // the queue (DEADLINE_EXCEEDED), bad frames, a failed model call.
  void Handle(const v1::ScoreRequest& request, int64_t received_ns, int64_t stream_deadline_ns,
              v1::ScoreResponse* response, Answer answer);

 private:
  absl::Status Start(const v1::SessionStart& start, v1::SessionStarted* started);
  void Step(const v1::StepRequest& step, int64_t received_ns, int64_t stream_deadline_ns,
            v1::ScoreResponse* response, Answer answer);
  // Scores candidates as forks of the session on the start pool (the model
  // call must not run on a gRPC thread).
  void Candidates(const v1::CandidatesRequest& request, v1::ScoreResponse* response, Answer answer);
  // `response` = the StreamError of `status` for the step being handled.
  void SetError(const absl::Status& status, int64_t step_index, v1::ScoreResponse* response);

  const StreamContext* const context_;
  ScoreProtocol protocol_;   // the session and its rules
  const RewardModel* group_ = nullptr;  // the scorer's fill target, once started
  absl::Duration step_timeout_;         // set at the start
};

}  // namespace reds

#endif  // REDS_SERVER_SCORE_STREAM_H_
