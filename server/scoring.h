// The scoring requests without gRPC: resolving what a request names (model
// version, camera layout, subtasks: one ResolveRequest for Score,
// ScoreEpisode and InferSubtask), the Score stream's protocol as a plain
// state machine (ScoreProtocol: start, step order, reset, in-stream frame
// errors vs errors that end the stream), and the conversion of a StepScore
// into the API's StepResult. score_stream.h runs the protocol with the
// batcher; the gRPC reactor (rpc/reward_service.cc) only moves messages.
//
// Thread safety: ResolveRequest and FillStepResult are thread-safe; a
// ScoreProtocol is used by one thread at a time.
#ifndef REDS_SERVER_SCORING_H_
#define REDS_SERVER_SCORING_H_

#include <cstdint>
#include <memory>
#include <string>
#include <utility>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/reward_model.h"
#include "reds/v1/reward.pb.h"
#include "server/frames.h"
#include "server/limits.h"
#include "server/model_servable.h"
#include "server/version_registry.h"

namespace reds {

struct ResolvedModel {
  ServableHandle handle;                      // pins the version
  const RewardServable* servable = nullptr;
  std::shared_ptr<const RewardModel> model;
};

struct ResolvedRequest {
  ResolvedModel resolved;
  CameraLayout layout;
  std::shared_ptr<const Subtasks> subtasks;
};

// The request is checked before the registry is asked: INVALID_ARGUMENT for
// an empty or invalid model name (model/names.h), a version <= 0, an empty or
// invalid label, a task name or an instruction over its limit (limits.h),
// RESOURCE_EXHAUSTED for more instructions than limits.max_instructions;
// then VersionRegistry::Resolve's errors (routing_key: canary split), the
// camera errors of MakeCameraLayout and the task errors of GetSubtasks.
absl::StatusOr<ResolvedRequest> ResolveRequest(
    const VersionRegistry& registry, const v1::ModelSpec& spec,
    const google::protobuf::RepeatedPtrField<std::string>& cameras, const v1::TaskSpec& task,
    int64_t max_frame_bytes, uint64_t routing_key = 0,
    const RequestLimits& limits = RequestLimits());

void FillStepResult(const StepScore& score, const Subtasks& subtasks, v1::RewardKind kind,
                    int64_t step_index, int64_t version, v1::StepResult* out);

// One Score stream's session state and rules.
class ScoreProtocol {
 public:
  // `decoder` decodes the frames of the session's steps (empty: DecodeFrame).
  explicit ScoreProtocol(FrameDecoder decoder = nullptr) : decoder_(std::move(decoder)) {}

  // Opens the session (resolves the model through `registry`) and fills
  // `started`. Errors end the stream: FAILED_PRECONDITION if already open,
  // INVALID_ARGUMENT for an unknown reward kind or a routing key over
  // kMaxRoutingKeyBytes, and ResolveRequest's (so `started` never echoes
  // more instructions, or longer ones, than `limits` allow).
  absl::Status Start(const VersionRegistry& registry, const v1::SessionStart& start,
                     uint64_t session_id, int64_t max_frame_bytes,
                     absl::Duration idle_timeout, v1::SessionStarted* started,
                     const RequestLimits& limits = RequestLimits());
  // Whether `step` may be scored now; errors end the stream
  // (FAILED_PRECONDITION before the start, INVALID_ARGUMENT out of order).
  absl::Status CheckStep(const v1::StepRequest& step) const;
  // The step's frames in the model's camera order; errors are answered in
  // the stream (the step is not consumed). Runs on the batcher's thread
  // (score_stream.h), ordered with the other calls by the hand-over.
  absl::Status ConvertFrames(const v1::StepRequest& step, StepFrames* out) const;
  // The reply to the scored step (and the step counts as consumed).
  void Scored(const StepScore& score, v1::StepResult* out);
  // A new episode: FAILED_PRECONDITION before the start.
  absl::Status Reset();
  // Scores the request's candidates as forks of the session (the session is
  // unchanged). Call only once open(). Answered in the stream: RESOURCE_EXHAUSTED
  // for more than limits.max_candidates candidates or limits.max_unary_steps
  // steps in all, INVALID_ARGUMENT for none, an empty candidate or bad frames
  // (naming the candidate and step), INTERNAL for a failed forward pass.
  // Runs the model: call it off the gRPC threads.
  absl::Status ScoreCandidates(const v1::CandidatesRequest& request, const RequestLimits& limits,
                               v1::CandidatesResult* out, int64_t* steps_scored) const;

  bool open() const { return session_ != nullptr; }
  StreamSession* session() const { return session_.get(); }
  const RewardModel* model() const { return model_.get(); }
  const std::string& model_name() const { return model_name_; }
  int64_t version() const { return version_; }
  int64_t expected_step() const { return expected_step_; }

 private:
  const FrameDecoder decoder_;
  CameraLayout layout_;
  std::shared_ptr<const RewardModel> model_;  // pins the version
  std::shared_ptr<const Subtasks> subtasks_;
  std::unique_ptr<StreamSession> session_;
  std::string model_name_;
  int64_t version_ = 0;
  v1::RewardKind reward_kind_ = v1::REWARD_KIND_NORMALIZED;
  int64_t expected_step_ = 0;
};

}  // namespace reds

#endif  // REDS_SERVER_SCORING_H_
