#include "server/services.h"

#include <cmath>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "glog/logging.h"
#include "model/status_macros.h"
#include "server/frames.h"
#include "server/scoring.h"
#include "server/model_servable.h"
#include "server/status_util.h"

namespace reds {
namespace {

int64_t NowNs() { return absl::GetCurrentTimeNanos(); }

const char* CodeName(int code) {
  static const char* kNames[] = {"OK",        "CANCELLED",          "UNKNOWN",
                                 "INVALID_ARGUMENT", "DEADLINE_EXCEEDED", "NOT_FOUND",
                                 "ALREADY_EXISTS", "PERMISSION_DENIED", "RESOURCE_EXHAUSTED",
                                 "FAILED_PRECONDITION", "ABORTED",     "OUT_OF_RANGE",
                                 "UNIMPLEMENTED", "INTERNAL",         "UNAVAILABLE",
                                 "DATA_LOSS",  "UNAUTHENTICATED"};
  return code >= 0 && code <= 16 ? kNames[code] : "UNKNOWN";
}

// The request's preamble with the server's limits.
absl::StatusOr<ResolvedRequest> ResolveRequest(
    const ServiceCore& core, const v1::ModelSpec& spec,
    const google::protobuf::RepeatedPtrField<std::string>& cameras, const v1::TaskSpec& task) {
  return ResolveRequest(*core.registry, spec, cameras, task, core.options.max_frame_bytes,
                        /*routing_key=*/0, core.options.limits);
}

absl::Status CheckDeadline(const grpc::CallbackServerContext* context) {
  if (context->IsCancelled()) return absl::CancelledError("the call was cancelled");
  if (context->deadline() < std::chrono::system_clock::now()) {
    return absl::DeadlineExceededError("deadline exceeded before the work started");
  }
  return absl::OkStatus();
}

// Timing of the model batch a step ran in.
struct BatchStats {
  int64_t start_ns = 0;
  int64_t end_ns = 0;
  int size = 0;
  int frames_encoded = 0;
};

class ScoreReactor;

struct StepItem : public BatchItem {
  ScoreReactor* reactor = nullptr;
  StreamSession* stream = nullptr;
  StepFrames frames;  // (cameras) aliases the reactor's request
};

// ---------------------------------------------------------------------------
// Score: one stream = one session. States: reading (a read is outstanding),
// handling (a message is being handled on this thread), scoring (a step is
// in the batcher), writing (a reply is outstanding). Exactly one at a time;
// End() from other threads finishes at the next safe point.
class ScoreReactor final : public grpc::ServerBidiReactor<v1::ScoreRequest, v1::ScoreResponse>,
                           public ManagedSession {
 public:
  ScoreReactor(ServiceCore* core, grpc::CallbackServerContext* context)
      : core_(core), context_(context) {
    core_->metrics->requests->Get({"Score"})->Increment();
    last_active_ns_.store(NowNs());
    absl::Status added = Authorize(*core_, context, Scope::kScore).status();
    if (added.ok()) added = core_->sessions->Add(this);
    if (!added.ok()) {
      core_->metrics->RecordError("Score", static_cast<int>(added.code()));
      state_ = State::kFinished;
      Finish(ToGrpcStatus(added));
      return;
    }
    registered_ = true;
    core_->metrics->sessions_total->Increment();
    core_->metrics->active_sessions->Add(1);
    state_ = State::kReading;
    StartRead(&request_);
  }

  // --- gRPC reactions ---
  void OnReadDone(bool ok) override {
    const int64_t received = NowNs();
    {
      absl::MutexLock lock(&mu_);
      if (state_ == State::kFinished) return;  // End() already finished
      if (!ok) {
        // Half-close or cancellation: the episode is over.
        state_ = State::kFinished;
      } else {
        state_ = State::kHandling;
      }
    }
    last_active_ns_.store(received);
    if (!ok) {
      Finish(grpc::Status::OK);
      return;
    }
    received_ns_ = received;
    switch (request_.kind_case()) {
      case v1::ScoreRequest::kStart:
        HandleStart();
        break;
      case v1::ScoreRequest::kStep:
        HandleStep();
        break;
      case v1::ScoreRequest::kReset:
        HandleReset();
        break;
      default:
        FinishWith(absl::InvalidArgumentError(
            "empty ScoreRequest: set one of start, step or reset"));
    }
  }

  void OnWriteDone(bool ok) override {
    last_active_ns_.store(NowNs());
    std::optional<absl::Status> end;
    {
      absl::MutexLock lock(&mu_);
      if (state_ == State::kFinished) return;
      if (!ok) {
        end = absl::CancelledError("the client went away");
      } else if (pending_end_.has_value()) {
        end = pending_end_;
      }
      if (end.has_value()) {
        state_ = State::kFinished;
      } else {
        state_ = State::kReading;
      }
    }
    if (end.has_value()) {
      RecordEnd(*end);
      Finish(ToGrpcStatus(*end));
    } else {
      StartRead(&request_);
    }
  }

  void OnDone() override {
    if (registered_) {
      core_->sessions->Remove(this);
      core_->metrics->active_sessions->Add(-1);
    }
    if (group_ != nullptr) core_->batcher->RemoveSession(group_);
    Unref();
  }

  // --- ManagedSession ---
  void End(const absl::Status& why) override {
    bool finish_now = false;
    {
      absl::MutexLock lock(&mu_);
      if (state_ == State::kFinished || pending_end_.has_value()) return;
      if (why.code() == absl::StatusCode::kFailedPrecondition) {
        core_->metrics->sessions_expired->Increment();
      }
      if (state_ == State::kReading) {
        state_ = State::kFinished;
        finish_now = true;
      } else {
        pending_end_ = why;  // finished at the next safe point
      }
    }
    if (finish_now) {
      RecordEnd(why);
      Finish(ToGrpcStatus(why));
    }
  }
  void Ref() override { refs_.fetch_add(1); }
  void Unref() override {
    if (refs_.fetch_sub(1) == 1) delete this;
  }
  int64_t last_active_ns() const override { return last_active_ns_.load(); }
  bool busy() const override {
    absl::MutexLock lock(&mu_);
    return state_ != State::kReading || pending_end_.has_value();
  }

  // Called on the batcher's thread for a step whose budget ran out while it
  // waited: it is answered without a model call and not consumed.
  void OnExpired(int64_t waited_ns) {
    response_.Clear();
    SetError(absl::DeadlineExceededError(absl::StrCat(
        "step ", request_.step().step_index(), " waited ", waited_ns / 1000000,
        " ms for the model, over its budget (step_timeout ", absl::ToInt64Milliseconds(step_timeout_),
        " ms); it was not scored: send it again or skip it")));
    Write();
    Unref();  // the batcher's reference
  }

  // Called on the batcher's thread with the step's score.
  void OnScored(absl::StatusOr<StepScore> score, const BatchStats& batch, int64_t enqueued_ns) {
    response_.Clear();
    if (score.ok()) {
      v1::StepResult* step = response_.mutable_step();
      protocol_.Scored(*score, step);
      v1::ServerTiming* timing = step->mutable_timing();
      const int64_t queue_us = (batch.start_ns - enqueued_ns) / 1000;
      const int64_t compute_us = (batch.end_ns - batch.start_ns) / 1000;
      timing->set_queue_us(queue_us);
      timing->set_decode_us(decode_us_);
      timing->set_compute_us(compute_us);
      timing->set_batch_size(batch.size);
      timing->set_frames_encoded(batch.frames_encoded);
      const int64_t total_us = (NowNs() - received_ns_) / 1000;
      timing->set_total_us(total_us);
      timing->set_other_us(std::max<int64_t>(0, total_us - queue_us - decode_us_ - compute_us));
      core_->metrics->steps->Increment();
      core_->metrics->step_latency->Observe(static_cast<double>(total_us) * 1e-6);
      core_->metrics->queue_delay->Observe(static_cast<double>(queue_us) * 1e-6);
    } else {
      SetError(score.status());
    }
    Write();
    Unref();  // the batcher's reference
  }

 private:
  enum class State { kReading, kHandling, kScoring, kWriting, kFinished };

  void HandleStart() {
    const uint64_t id = core_->next_session_id.fetch_add(1);
    response_.Clear();
    absl::Status started = GuardedCall([&] {
      return protocol_.Start(*core_->registry, request_.start(), id,
                             core_->options.max_frame_bytes,
                             core_->sessions->options().idle_timeout,
                             response_.mutable_started(), core_->options.limits);
    });
    if (!started.ok()) {
      FinishWith(started);
      return;
    }
    group_ = protocol_.model();
    const int32_t asked_ms = request_.start().options().step_timeout_ms();
    step_timeout_ = asked_ms > 0 ? std::min(absl::Milliseconds(asked_ms), core_->options.step_timeout)
                                 : core_->options.step_timeout;
    core_->batcher->AddSession(group_);
    core_->metrics->sessions_by_version
        ->Get({protocol_.model_name(), std::to_string(protocol_.version())})
        ->Increment();
    Write();
  }

  void HandleStep() {
    const v1::StepRequest& step = request_.step();
    if (absl::Status allowed = protocol_.CheckStep(step); !allowed.ok()) {
      FinishWith(allowed);
      return;
    }
    // The budget runs from the step's arrival; the stream's own gRPC
    // deadline, when earlier, bounds it too. A step that cannot start in
    // time is refused before its frames are decoded (overload is when that
    // work matters most); Submit checks again.
    int64_t deadline_ns = received_ns_ + absl::ToInt64Nanoseconds(step_timeout_);
    const auto stream_deadline = context_->deadline();
    if (stream_deadline != std::chrono::system_clock::time_point::max()) {
      deadline_ns = std::min<int64_t>(
          deadline_ns,
          std::chrono::duration_cast<std::chrono::nanoseconds>(stream_deadline.time_since_epoch())
              .count());
    }
    if (absl::Status admitted = core_->batcher->Admit(deadline_ns); !admitted.ok()) {
      core_->metrics->steps_refused->Get({"overload"})->Increment();
      response_.Clear();
      SetError(admitted);
      Write();
      return;
    }
    auto item = std::make_unique<StepItem>();
    const int64_t decode_start = NowNs();
    absl::Status converted =
        GuardedCall([&] { return protocol_.ConvertFrames(step, &item->frames); });
    decode_us_ = (NowNs() - decode_start) / 1000;
    if (!converted.ok()) {
      response_.Clear();
      SetError(converted);
      Write();
      return;
    }
    item->group = group_;
    item->deadline_ns = deadline_ns;
    item->session = protocol_.session();
    item->reactor = this;
    item->stream = protocol_.session();
    {
      absl::MutexLock lock(&mu_);
      state_ = State::kScoring;
    }
    Ref();  // released in OnScored
    std::unique_ptr<BatchItem> base = std::move(item);
    const char* refused = nullptr;
    absl::Status submitted = core_->batcher->Submit(base, &refused);
    if (!submitted.ok()) {
      Unref();
      {
        absl::MutexLock lock(&mu_);
        state_ = State::kHandling;
      }
      // Refusals for load only (a draining server's UNAVAILABLE is not one).
      if (refused != nullptr && std::string_view(refused) != "stopped") {
        core_->metrics->steps_refused->Get({refused})->Increment();
      }
      response_.Clear();
      SetError(submitted);
      Write();
    }
  }

  void HandleReset() {
    if (absl::Status reset = protocol_.Reset(); !reset.ok()) {
      FinishWith(reset);
      return;
    }
    response_.Clear();
    response_.mutable_reset();
    Write();
  }

  void SetError(const absl::Status& status) {
    core_->metrics->RecordError("Score", static_cast<int>(status.code()));
    v1::StreamError* error = response_.mutable_error();
    error->set_code(static_cast<int>(status.code()));
    error->set_message(ClientMessage(status));
    error->set_step_index(request_.has_step() ? request_.step().step_index() : 0);
    error->set_retry_after_ms(absl::ToInt64Milliseconds(RetryAfter(status)));
  }

  // Starts the write of response_ unless the session is being ended.
  void Write() {
    std::optional<absl::Status> end;
    {
      absl::MutexLock lock(&mu_);
      if (state_ == State::kFinished) return;
      if (pending_end_.has_value()) {
        end = pending_end_;
        state_ = State::kFinished;
      } else {
        state_ = State::kWriting;
      }
    }
    if (end.has_value()) {
      RecordEnd(*end);
      Finish(ToGrpcStatus(*end));
      return;
    }
    StartWrite(&response_);
  }

  // Finishes the stream from the handling state.
  void FinishWith(const absl::Status& status) {
    {
      absl::MutexLock lock(&mu_);
      if (state_ == State::kFinished) return;
      state_ = State::kFinished;
    }
    RecordEnd(status);
    Finish(ToGrpcStatus(status));
  }

  void RecordEnd(const absl::Status& status) {
    if (!status.ok()) core_->metrics->RecordError("Score", static_cast<int>(status.code()));
  }

  ServiceCore* const core_;
  grpc::CallbackServerContext* const context_;
  std::atomic<int> refs_{1};  // gRPC's, released in OnDone
  std::atomic<int64_t> last_active_ns_{0};
  bool registered_ = false;

  mutable absl::Mutex mu_;
  State state_ ABSL_GUARDED_BY(mu_) = State::kReading;
  std::optional<absl::Status> pending_end_ ABSL_GUARDED_BY(mu_);

  // Touched only by the thread in the handling / scoring state.
  v1::ScoreRequest request_;
  v1::ScoreResponse response_;
  ScoreProtocol protocol_;   // the session and its rules (scoring.h)
  const void* group_ = nullptr;
  int64_t received_ns_ = 0;
  int64_t decode_us_ = 0;
  absl::Duration step_timeout_ = absl::Seconds(5);  // set at the start
};

// ---------------------------------------------------------------------------
// Unary work (runs on the worker pool).

absl::Status DoScoreEpisode(const ServiceCore& core, const grpc::CallbackServerContext* context,
                            const v1::ScoreEpisodeRequest& request,
                            v1::ScoreEpisodeResponse* response) {
  RETURN_IF_ERROR(CheckDeadline(context));
  UseScoreThreads(core.options);
  if (request.episodes().empty()) return absl::InvalidArgumentError("no episodes");
  if (request.batch_size() < 0 || request.batch_size() > kMaxEpisodeBatch) {
    return absl::InvalidArgumentError(
        absl::StrCat("batch_size must be 0 (the server's default) to ", kMaxEpisodeBatch));
  }
  const RequestLimits& limits = core.options.limits;
  RETURN_IF_ERROR(CheckCount("episodes", request.episodes_size(), limits.max_episodes,
                             "--max_episodes"));
  int64_t total_steps = 0;
  for (const v1::Episode& episode : request.episodes()) total_steps += episode.steps_size();
  RETURN_IF_ERROR(CheckCount("steps", total_steps, limits.max_unary_steps, "--max_unary_steps"));
  ASSIGN_OR_RETURN(ResolvedRequest r,
                   ResolveRequest(core, request.model(), request.cameras(), request.task()));
  const ResolvedModel& resolved = r.resolved;
  const RewardModel& model = *resolved.model;
  const CameraLayout& layout = r.layout;
  const std::shared_ptr<const Subtasks>& subtasks = r.subtasks;
  const int batch = request.batch_size() > 0 ? request.batch_size() : core.options.default_episode_batch;
  response->set_model_name(resolved.handle.model);
  response->set_model_version(resolved.handle.version);
  for (const std::string& s : subtasks->instructions()) response->add_instructions(s);
  int64_t compute_ns = 0;
  for (int e = 0; e < request.episodes_size(); ++e) {
    RETURN_IF_ERROR(CheckDeadline(context));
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
      SessionOptions options;
      options.monotonic = true;
      std::unique_ptr<StreamSession> session =
          StreamSession::Create(resolved.model, subtasks, options);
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

absl::Status DoInferSubtask(const ServiceCore& core, const grpc::CallbackServerContext* context,
                            const v1::InferSubtaskRequest& request,
                            v1::InferSubtaskResponse* response) {
  RETURN_IF_ERROR(CheckDeadline(context));
  UseScoreThreads(core.options);
  ASSIGN_OR_RETURN(ResolvedRequest r,
                   ResolveRequest(core, request.model(), request.cameras(), request.task()));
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

}  // namespace

absl::Status AllowCall(const ServiceCore& core, const grpc::CallbackServerContext* context,
                       Scope scope) {
  if (absl::StatusOr<Caller> caller = Authorize(core, context, scope); !caller.ok()) {
    return caller.status();
  }
  if (core.sessions->draining()) return absl::UnavailableError("server is shutting down");
  return absl::OkStatus();
}

absl::Status GuardedCall(const std::function<absl::Status()>& work) {
  try {
    return work();
  } catch (const std::exception& e) {
    LOG(ERROR) << "unexpected exception at the service boundary: " << e.what();
    return absl::InternalError(absl::StrCat("internal error: ", e.what()));
  } catch (...) {
    LOG(ERROR) << "unexpected exception at the service boundary";
    return absl::InternalError("internal error");
  }
}

absl::StatusOr<Caller> Authorize(const ServiceCore& core, const grpc::CallbackServerContext* context,
                                 Scope scope) {
  if (core.auth == nullptr) return Caller{context->peer(), Scope::kAdmin};
  const auto& metadata = context->client_metadata();
  auto it = metadata.find("authorization");
  const absl::string_view value =
      it == metadata.end() ? absl::string_view() : absl::string_view(it->second.data(), it->second.size());
  return core.auth->Authorize(value, scope);
}

void FillModelStatus(const ModelInfo& info, const ServerPaths& paths, v1::ModelStatus* out) {
  out->set_name(info.name);
  out->set_default_version(info.default_version);
  for (const auto& [label, version] : info.labels) (*out->mutable_labels())[label] = version;
  out->set_canary_share(info.rollout.canary_share);
  for (const auto& [label, version] : info.rollout.previous) {
    (*out->mutable_previous_labels())[label] = version;
  }
  for (const VersionInfo& v : info.versions) {
    v1::VersionStatus* vs = out->add_versions();
    vs->set_version(v.version);
    switch (v.state) {
      case VersionState::kLoading:
        vs->set_state(v1::VERSION_STATE_LOADING);
        break;
      case VersionState::kReady:
        vs->set_state(v1::VERSION_STATE_READY);
        break;
      case VersionState::kFailed:
        vs->set_state(v1::VERSION_STATE_FAILED);
        break;
      case VersionState::kUnloaded:
        vs->set_state(v1::VERSION_STATE_UNLOADED);
        break;
    }
    vs->set_error(ScrubPaths(v.error));
    vs->set_load_attempts(v.load_attempts);
    if (!v.description.empty()) vs->set_manifest_json(paths.ClientJson(v.description));
  }
}


ServerMetrics::ServerMetrics(MetricsRegistry* r) : registry(r) {
  const std::vector<double> latency_bounds =
      MetricsRegistry::ExponentialBounds(25e-6, 2.0, 18);  // 25 us .. 3.3 s
  requests = r->AddCounter("reds_requests_total",
                           "RPCs started (Score: streams opened), by method.", {"method"});
  errors = r->AddCounter("reds_request_errors_total",
                         "Errors answered (statuses and in-stream errors), by method and code.",
                         {"method", "code"});
  latency = r->AddHistogram("reds_request_latency_seconds",
                            "Server-side latency of unary RPCs, by method.", {"method"},
                            latency_bounds);
  step_latency = r->AddHistogram("reds_step_latency_seconds",
                                 "Server-side latency of Score stream steps (read to reply).", {},
                                 latency_bounds)
                     ->Get({});
  queue_delay = r->AddHistogram("reds_queue_delay_seconds",
                                "Time Score steps waited in the batcher queue.", {},
                                latency_bounds)
                    ->Get({});
  batch_size = r->AddHistogram("reds_batch_size", "Steps per model batch.", {},
                               {1, 2, 4, 8, 16, 32, 64, 128, 256})
                   ->Get({});
  steps = r->AddCounter("reds_stream_steps_total", "Score stream steps scored.")->Get({});
  steps_refused = r->AddCounter(
      "reds_stream_steps_refused_total",
      "Score stream steps answered without a model call, by reason: overload (refused on arrival: "
      "the queue ahead exceeds the step's budget), deadline (the budget ran out while queued), "
      "queue_full (--max_queue steps waiting).",
      {"reason"});
  frames_encoded = r->AddCounter("reds_frames_encoded_total",
                                 "Frames the frame encoder ran on (stream steps).")
                       ->Get({});
  active_sessions = r->AddGauge("reds_active_sessions", "Open Score streams.")->Get({});
  sessions_total = r->AddCounter("reds_sessions_total", "Score streams accepted.")->Get({});
  sessions_by_version = r->AddCounter(
      "reds_sessions_by_version_total",
      "Score sessions opened, by the model version they were pinned to (canary splits).",
      {"model", "version"});
  sessions_expired = r->AddCounter("reds_sessions_expired_total",
                                   "Score sessions ended by the idle timeout.")
                         ->Get({});
  versions = r->AddGauge("reds_model_versions", "Model versions by state.", {"model", "state"});
  active_sessions->Set(0);
}

void ServerMetrics::RecordError(const char* method, int code) {
  errors->Get({method, CodeName(code)})->Increment();
}

void UseScoreThreads(const ServiceOptions& options) {
  thread_local bool done = false;
  if (done) return;
  done = true;
  SetComputeThreadsForThisThread(options.score_threads);
}

void ServiceCore::ExpireStep(std::unique_ptr<BatchItem> base, int64_t now_ns) {
  auto* item = static_cast<StepItem*>(base.get());
  metrics->steps_refused->Get({"deadline"})->Increment();
  item->reactor->OnExpired(now_ns - item->enqueued_ns);
}

void ServiceCore::RunBatch(std::vector<std::unique_ptr<BatchItem>>& batch) {
  UseScoreThreads(options);
  std::vector<RewardModel::StreamStep> steps;
  steps.reserve(batch.size());
  for (auto& base : batch) {
    auto* item = static_cast<StepItem*>(base.get());
    steps.push_back({item->stream, &item->frames});
  }
  const RewardModel& model = static_cast<StepItem*>(batch.front().get())->stream->model();
  std::vector<absl::StatusOr<StepScore>> results;
  ScoreTiming timing;
  BatchStats stats;
  stats.start_ns = NowNs();
  // The model reports errors as statuses; anything it throws all the same
  // fails this batch only (every step of it gets INTERNAL in its stream).
  absl::Status status =
      GuardedCall([&]() { return model.ScoreStreamSteps(steps, &results, &timing); });
  stats.end_ns = NowNs();
  stats.size = static_cast<int>(batch.size());
  stats.frames_encoded = timing.frames_encoded;
  metrics->batch_size->Observe(static_cast<double>(batch.size()));
  metrics->frames_encoded->Increment(timing.frames_encoded);
  if (status.ok() && results.size() != batch.size()) {
    status = absl::InternalError("the model returned a wrong number of results");
  }
  if (!status.ok()) {
    LOG(WARNING) << "a model batch of " << batch.size() << " steps failed: " << status;
  }
  for (size_t i = 0; i < batch.size(); ++i) {
    auto* item = static_cast<StepItem*>(batch[i].get());
    item->reactor->OnScored(status.ok() ? std::move(results[i]) : absl::StatusOr<StepScore>(status),
                            stats, item->enqueued_ns);
  }
}

grpc::ServerBidiReactor<v1::ScoreRequest, v1::ScoreResponse>* RewardServiceImpl::Score(
    grpc::CallbackServerContext* context) {
  return new ScoreReactor(core_, context);
}

grpc::ServerUnaryReactor* RewardServiceImpl::ScoreEpisode(grpc::CallbackServerContext* context,
                                                          const v1::ScoreEpisodeRequest* request,
                                                          v1::ScoreEpisodeResponse* response) {
  ServiceCore* core = core_;
  return RunUnary(core_, context, "ScoreEpisode", Scope::kScore, [core, context, request, response]() {
    return DoScoreEpisode(*core, context, *request, response);
  });
}

grpc::ServerUnaryReactor* RewardServiceImpl::InferSubtask(grpc::CallbackServerContext* context,
                                                          const v1::InferSubtaskRequest* request,
                                                          v1::InferSubtaskResponse* response) {
  ServiceCore* core = core_;
  return RunUnary(core_, context, "InferSubtask", Scope::kScore, [core, context, request, response]() {
    return DoInferSubtask(*core, context, *request, response);
  });
}

grpc::ServerUnaryReactor* ModelServiceImpl::ListModels(grpc::CallbackServerContext* context,
                                                       const v1::ListModelsRequest* request,
                                                       v1::ListModelsResponse* response) {
  core_->metrics->requests->Get({"ListModels"})->Increment();
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  if (absl::Status allowed = AllowCall(*core_, context, Scope::kScore); !allowed.ok()) {
    core_->metrics->RecordError("ListModels", static_cast<int>(allowed.code()));
    reactor->Finish(ToGrpcStatus(allowed));
    return reactor;
  }
  for (const ModelInfo& info : core_->registry->ListModels()) {
    FillModelStatus(info, core_->paths, response->add_models());
  }
  reactor->Finish(grpc::Status::OK);
  return reactor;
}

grpc::ServerUnaryReactor* ModelServiceImpl::GetModel(grpc::CallbackServerContext* context,
                                                     const v1::GetModelRequest* request,
                                                     v1::ModelStatus* response) {
  core_->metrics->requests->Get({"GetModel"})->Increment();
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  if (absl::Status allowed = AllowCall(*core_, context, Scope::kScore); !allowed.ok()) {
    core_->metrics->RecordError("GetModel", static_cast<int>(allowed.code()));
    reactor->Finish(ToGrpcStatus(allowed));
    return reactor;
  }
  absl::StatusOr<ModelInfo> info = core_->registry->GetModel(request->name());
  if (!info.ok()) {
    core_->metrics->RecordError("GetModel", static_cast<int>(info.status().code()));
    reactor->Finish(ToGrpcStatus(info.status()));
    return reactor;
  }
  FillModelStatus(*info, core_->paths, response);
  reactor->Finish(grpc::Status::OK);
  return reactor;
}

}  // namespace reds
