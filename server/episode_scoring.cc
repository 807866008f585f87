#include "server/episode_scoring.h"

#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "model/status_macros.h"
#include "server/scoring.h"
#include "server/stream_scorer.h"

namespace reds {
namespace {

int64_t NowNs() { return absl::GetCurrentTimeNanos(); }

// The request's preamble with the server's limits and decoder.
absl::StatusOr<ResolvedRequest> Resolve(
    const VersionRegistry& registry, const EpisodeScoringOptions& options,
    const v1::ModelSpec& spec, const google::protobuf::RepeatedPtrField<std::string>& cameras,
    const v1::TaskSpec& task) {
  ASSIGN_OR_RETURN(ResolvedRequest r, ResolveRequest(registry, spec, cameras, task,
                                                     options.max_frame_bytes,
                                                     /*routing_key=*/0, options.limits));
  r.layout.decoder = options.decoder;
  return r;
}

}  // namespace

absl::Status ScoreEpisodes(const VersionRegistry& registry, const EpisodeScoringOptions& options,
                           const v1::ScoreEpisodeRequest& request, const StillWanted& still_wanted,
                           v1::ScoreEpisodeResponse* response) {
  RETURN_IF_ERROR(still_wanted());
  UseScoreThreads(options.score_threads);
  if (request.episodes().empty()) return absl::InvalidArgumentError("no episodes");
  if (request.batch_size() < 0 || request.batch_size() > kMaxEpisodeBatch) {
    return absl::InvalidArgumentError(
        absl::StrCat("batch_size must be 0 (the server's default) to ", kMaxEpisodeBatch));
  }
  const RequestLimits& limits = options.limits;
  RETURN_IF_ERROR(CheckCount("episodes", request.episodes_size(), limits.max_episodes,
                             "--max_episodes"));
  int64_t total_steps = 0;
  for (const v1::Episode& episode : request.episodes()) total_steps += episode.steps_size();
  RETURN_IF_ERROR(CheckCount("steps", total_steps, limits.max_unary_steps, "--max_unary_steps"));
  ASSIGN_OR_RETURN(ResolvedRequest r,
                   Resolve(registry, options, request.model(), request.cameras(), request.task()));
  const ResolvedModel& resolved = r.resolved;
  const RewardModel& model = *resolved.model;
  const CameraLayout& layout = r.layout;
  const std::shared_ptr<const Subtasks>& subtasks = r.subtasks;
  const int batch = request.batch_size() > 0 ? request.batch_size() : options.default_episode_batch;
  response->set_model_name(resolved.handle.model);
  response->set_model_version(resolved.handle.version);
  for (const std::string& s : subtasks->instructions()) response->add_instructions(s);
  int64_t compute_ns = 0;
  for (int e = 0; e < request.episodes_size(); ++e) {
    RETURN_IF_ERROR(still_wanted());
    const v1::Episode& episode = request.episodes(e);
    if (episode.steps().empty()) {
      return absl::InvalidArgumentError(absl::StrCat("episode ", e, " has no steps"));
    }
    std::vector<StepFrames> frames(static_cast<size_t>(episode.steps_size()));
    for (int t = 0; t < episode.steps_size(); ++t) {
      RETURN_IF_ERROR(ConvertStep(episode.steps(t), layout,
                                  absl::StrCat("episode ", e, " step ", t),
                                  &frames[static_cast<size_t>(t)]));
    }
    const int64_t start = NowNs();
    std::vector<StepScore> scores;
    if (request.options().monotonic()) {
      SessionOptions session_options;
      session_options.monotonic = true;
      std::unique_ptr<StreamSession> session =
          StreamSession::Create(resolved.model, subtasks, session_options);
      for (size_t t = 0; t < frames.size(); ++t) {
        ASSIGN_OR_RETURN(StepScore s, session->Step(frames[t]));
        scores.push_back(std::move(s));
      }
    } else {
      ASSIGN_OR_RETURN(scores, model.ScoreEpisode(frames, *subtasks, batch));
    }
    compute_ns += NowNs() - start;
    v1::EpisodeScores* out = response->add_episodes();
    for (size_t t = 0; t < scores.size(); ++t) {
      FillStepResult(scores[t], *subtasks, request.options().reward_kind(),
                     static_cast<int64_t>(t), resolved.handle.version, out->add_steps());
    }
  }
  response->set_compute_us(compute_ns / 1000);
  return absl::OkStatus();
}

absl::Status InferSubtask(const VersionRegistry& registry, const EpisodeScoringOptions& options,
                          const v1::InferSubtaskRequest& request, const StillWanted& still_wanted,
                          v1::InferSubtaskResponse* response) {
  RETURN_IF_ERROR(still_wanted());
  UseScoreThreads(options.score_threads);
  ASSIGN_OR_RETURN(ResolvedRequest r,
                   Resolve(registry, options, request.model(), request.cameras(), request.task()));
  const ResolvedModel& resolved = r.resolved;
  const RewardModel& model = *resolved.model;
  const CameraLayout& layout = r.layout;
  const std::shared_ptr<const Subtasks>& subtasks = r.subtasks;
  if (request.frames().empty() || request.frames_size() > model.window()) {
    return absl::InvalidArgumentError(absl::StrCat("frames: give 1 to ", model.window(),
                                                   " steps (the model's window), got ",
                                                   request.frames_size()));
  }
  std::vector<StepFrames> frames(static_cast<size_t>(request.frames_size()));
  for (int t = 0; t < request.frames_size(); ++t) {
    RETURN_IF_ERROR(ConvertStep(request.frames(t), layout, absl::StrCat("frames[", t, "]"),
                                &frames[static_cast<size_t>(t)]));
  }
  ASSIGN_OR_RETURN(std::vector<StepScore> scores, model.ScoreEpisode(frames, *subtasks));
  if (scores.empty()) return absl::InternalError("the model returned no scores");
  const StepScore& last = scores.back();
  response->set_model_name(resolved.handle.model);
  response->set_model_version(resolved.handle.version);
  response->set_subtask(last.subtask);
  if (last.subtask >= 0 && last.subtask < subtasks->size()) {
    response->set_subtask_instruction(subtasks->instructions()[static_cast<size_t>(last.subtask)]);
  }
  for (const std::string& s : subtasks->instructions()) response->add_instructions(s);
  response->mutable_similarity()->Assign(last.similarity.begin(), last.similarity.end());
  response->mutable_score()->Assign(last.score.begin(), last.score.end());
  response->set_raw_reward(last.reward);
  response->set_normalized_reward(last.normalized_reward);
  if (!std::isnan(last.confidence)) response->set_confidence(last.confidence);
  if (!std::isnan(last.novelty)) response->set_novelty(last.novelty);
  return absl::OkStatus();
}

}  // namespace reds
