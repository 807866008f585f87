#include "server/scoring.h"

#include <cmath>
#include <functional>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "model/names.h"
#include "model/status_macros.h"

namespace reds {
namespace {

absl::StatusOr<ResolvedModel> ResolveModel(const VersionRegistry& registry,
                                           const v1::ModelSpec& spec, uint64_t routing_key) {
  if (spec.name().empty()) return absl::InvalidArgumentError("model.name is empty");
  RETURN_IF_ERROR(ValidateName("model", spec.name()));
  const int64_t version =
      spec.version_choice_case() == v1::ModelSpec::kVersion ? spec.version() : 0;
  if (spec.version_choice_case() == v1::ModelSpec::kVersion && version <= 0) {
    return absl::InvalidArgumentError("model.version must be > 0");
  }
  const std::string label =
      spec.version_choice_case() == v1::ModelSpec::kLabel ? spec.label() : std::string();
  if (spec.version_choice_case() == v1::ModelSpec::kLabel) {
    if (label.empty()) return absl::InvalidArgumentError("model.label is empty");
    RETURN_IF_ERROR(ValidateName("label", label));
  }
  ResolvedModel out;
  ASSIGN_OR_RETURN(out.handle, registry.Resolve(spec.name(), version, label, routing_key));
  out.servable = dynamic_cast<const RewardServable*>(out.handle.servable.get());
  if (out.servable == nullptr) return absl::InternalError("servable is not a reward model");
  out.model = out.servable->model();
  return out;
}

}  // namespace

absl::StatusOr<ResolvedRequest> ResolveRequest(
    const VersionRegistry& registry, const v1::ModelSpec& spec,
    const google::protobuf::RepeatedPtrField<std::string>& cameras, const v1::TaskSpec& task,
    int64_t max_frame_bytes, uint64_t routing_key, const RequestLimits& limits) {
  // The request's own bounds first (nothing unbounded reaches a message).
  RETURN_IF_ERROR(CheckTaskName(task.task()));
  RETURN_IF_ERROR(CheckInstructions(task.instructions(), limits));
  ResolvedRequest out;
  ASSIGN_OR_RETURN(out.resolved, ResolveModel(registry, spec, routing_key));
  const RewardModel& model = *out.resolved.model;
  ASSIGN_OR_RETURN(out.layout, MakeCameraLayout(cameras, model.architecture().cameras,
                                                model.architecture().frame_size, max_frame_bytes));
  std::vector<std::string> instructions(task.instructions().begin(), task.instructions().end());
  ASSIGN_OR_RETURN(out.subtasks, out.resolved.servable->GetSubtasks(task.task(), instructions));
  return out;
}

void FillStepResult(const StepScore& score, const Subtasks& subtasks, v1::RewardKind kind,
                    int64_t step_index, int64_t version, v1::StepResult* out) {
  out->set_step_index(step_index);
  out->set_raw_reward(score.reward);
  out->set_normalized_reward(score.normalized_reward);
  out->set_reward(kind == v1::REWARD_KIND_RAW ? score.reward : score.normalized_reward);
  out->set_subtask(score.subtask);
  if (score.subtask >= 0 && score.subtask < subtasks.size()) {
    out->set_subtask_instruction(subtasks.instructions()[static_cast<size_t>(score.subtask)]);
  }
  out->mutable_similarity()->Assign(score.similarity.begin(), score.similarity.end());
  out->mutable_score()->Assign(score.score.begin(), score.score.end());
  out->set_failed(score.failed);
  out->set_model_version(version);
  if (!std::isnan(score.confidence)) out->set_confidence(score.confidence);
  if (!std::isnan(score.novelty)) out->set_novelty(score.novelty);
}

absl::Status ScoreProtocol::Start(const VersionRegistry& registry, const v1::SessionStart& start,
                                  uint64_t session_id, int64_t max_frame_bytes,
                                  absl::Duration idle_timeout, v1::SessionStarted* started,
                                  const RequestLimits& limits) {
  if (session_ != nullptr) {
    return absl::FailedPreconditionError(
        "the session is already open: send a reset to start a new episode");
  }
  RETURN_IF_ERROR(CheckRoutingKey(start.routing_key()));
  // Canary routing: the client's key (sticky across reconnects) or the session id.
  const uint64_t routing_key = start.routing_key().empty()
                                   ? session_id
                                   : std::hash<std::string>()(start.routing_key()) | 1;
  ASSIGN_OR_RETURN(ResolvedRequest request,
                   ResolveRequest(registry, start.model(), start.cameras(), start.task(),
                                  max_frame_bytes, routing_key, limits));
  if (start.options().reward_kind() != v1::REWARD_KIND_NORMALIZED &&
      start.options().reward_kind() != v1::REWARD_KIND_RAW) {
    return absl::InvalidArgumentError("options.reward_kind is not a known RewardKind");
  }
  if (start.options().step_timeout_ms() < 0) {
    return absl::InvalidArgumentError("options.step_timeout_ms must be >= 0 (0: the server's default)");
  }
  layout_ = std::move(request.layout);
  layout_.decoder = decoder_;
  subtasks_ = request.subtasks;
  model_ = request.resolved.model;
  model_name_ = request.resolved.handle.model;
  version_ = request.resolved.handle.version;
  reward_kind_ = start.options().reward_kind();
  SessionOptions options;
  options.monotonic = start.options().monotonic();
  session_ = StreamSession::Create(model_, subtasks_, options);
  expected_step_ = 0;

  started->set_model_name(model_name_);
  started->set_model_version(version_);
  for (const std::string& c : layout_.names) started->add_cameras(c);
  for (const std::string& s : subtasks_->instructions()) started->add_instructions(s);
  started->set_frame_size(model_->architecture().frame_size);
  started->set_window(model_->window());
  started->set_session_id(absl::StrCat("s", session_id));
  started->set_idle_timeout_ms(absl::ToInt64Milliseconds(idle_timeout));
  return absl::OkStatus();
}

absl::Status ScoreProtocol::CheckStep(const v1::StepRequest& step) const {
  if (session_ == nullptr) {
    return absl::FailedPreconditionError(
        "step before the session was opened: the first message must be a SessionStart");
  }
  if (step.step_index() != expected_step_) {
    return absl::InvalidArgumentError(absl::StrCat("step_index ", step.step_index(),
                                                   " out of order: expected ", expected_step_));
  }
  return absl::OkStatus();
}

absl::Status ScoreProtocol::ConvertFrames(const v1::StepRequest& step, StepFrames* out) const {
  return ConvertStep(step.frames(), layout_, absl::StrCat("step ", step.step_index()), out);
}

void ScoreProtocol::Scored(const StepScore& score, v1::StepResult* out) {
  FillStepResult(score, *subtasks_, reward_kind_, expected_step_, version_, out);
  ++expected_step_;
}

absl::Status ScoreProtocol::ScoreCandidates(const v1::CandidatesRequest& request,
                                            const RequestLimits& limits, v1::CandidatesResult* out,
                                            int64_t* steps_scored) const {
  if (request.candidates().empty()) return absl::InvalidArgumentError("no candidates");
  RETURN_IF_ERROR(CheckCount("candidates", request.candidates_size(), limits.max_candidates,
                             "--max_candidates"));
  int64_t total_steps = 0;
  for (const v1::Episode& candidate : request.candidates()) total_steps += candidate.steps_size();
  RETURN_IF_ERROR(CheckCount("candidate steps", total_steps, limits.max_unary_steps,
                             "--max_unary_steps"));
  std::vector<std::vector<StepFrames>> candidates(static_cast<size_t>(request.candidates_size()));
  for (int k = 0; k < request.candidates_size(); ++k) {
    const v1::Episode& candidate = request.candidates(k);
    if (candidate.steps().empty()) {
      return absl::InvalidArgumentError(absl::StrCat("candidate ", k, " has no step"));
    }
    for (int j = 0; j < candidate.steps_size(); ++j) {
      RETURN_IF_ERROR(ConvertStep(candidate.steps(j), layout_,
                                  absl::StrCat("candidate ", k, " step ", j),
                                  &candidates[static_cast<size_t>(k)].emplace_back()));
    }
  }
  const auto start = absl::Now();
  ASSIGN_OR_RETURN(std::vector<std::vector<StepScore>> scored,
                   ScoreContinuations(*session_, candidates));
  out->Clear();
  out->set_after_step(expected_step_);
  out->set_model_version(version_);
  out->set_compute_us(absl::ToInt64Microseconds(absl::Now() - start));
  for (const std::vector<StepScore>& steps : scored) {
    v1::EpisodeScores* scores = out->add_candidates();
    for (size_t j = 0; j < steps.size(); ++j) {
      FillStepResult(steps[j], *subtasks_, reward_kind_, expected_step_ + static_cast<int64_t>(j),
                     version_, scores->add_steps());
    }
  }
  *steps_scored = total_steps;
  return absl::OkStatus();
}

absl::Status ScoreProtocol::Reset() {
  if (session_ == nullptr) {
    return absl::FailedPreconditionError(
        "reset before the session was opened: the first message must be a SessionStart");
  }
  session_->Reset();
  expected_step_ = 0;
  return absl::OkStatus();
}

}  // namespace reds
