#include "server/score_stream.h"

#include <algorithm>
#include <string>
#include <utility>

#include "absl/time/clock.h"
#include "proto/retry_after.h"
#include "server/status_util.h"

namespace reds {
namespace {

int64_t NowNs() { return absl::GetCurrentTimeNanos(); }

}  // namespace

ScoreStreamCore::ScoreStreamCore(const StreamContext* context)
    : context_(context), protocol_(context->decoder), step_timeout_(context->step_timeout) {}

ScoreStreamCore::~ScoreStreamCore() {
  if (group_ != nullptr) context_->scorer->RemoveSession(group_);
}

void ScoreStreamCore::Handle(const v1::ScoreRequest& request, int64_t received_ns,
                         int64_t stream_deadline_ns, v1::ScoreResponse* response, Answer answer) {
  switch (request.kind_case()) {
    case v1::ScoreRequest::kStart: {
      // Resolving the model may run the text encoder (custom instructions):
      // never on the caller's (gRPC) thread.
      absl::Status scheduled =
          context_->start_pool->Schedule([this, &request, response, answer]() {
            UseScoreThreads(context_->score_threads);
            response->Clear();
            answer(GuardedCall([&] { return Start(request.start(), response->mutable_started()); }));
          });
      if (!scheduled.ok()) answer(scheduled);
      return;
    }
    case v1::ScoreRequest::kStep:
      Step(request.step(), received_ns, stream_deadline_ns, response, std::move(answer));
      return;
    case v1::ScoreRequest::kReset: {
      if (absl::Status reset = protocol_.Reset(); !reset.ok()) {
        answer(reset);
        return;
      }
      response->Clear();
      response->mutable_reset();
      answer(absl::OkStatus());
      return;
    }
    case v1::ScoreRequest::kCandidates:
      Candidates(request.candidates(), response, std::move(answer));
      return;
    default:
      answer(absl::InvalidArgumentError(
          "empty ScoreRequest: set one of start, step, reset or candidates"));
  }
}

absl::Status ScoreStreamCore::Start(const v1::SessionStart& start, v1::SessionStarted* started) {
  const uint64_t id = context_->next_session_id->fetch_add(1);
  absl::Status opened = protocol_.Start(*context_->registry, start, id, context_->max_frame_bytes,
                                        context_->idle_timeout, started, context_->limits);
  if (!opened.ok()) return opened;
  group_ = protocol_.model();
  const int32_t asked_ms = start.options().step_timeout_ms();
  step_timeout_ = asked_ms > 0 ? std::min(absl::Milliseconds(asked_ms), context_->step_timeout)
                               : context_->step_timeout;
  context_->scorer->AddSession(group_);
  context_->metrics->sessions_by_version
      ->Get({context_->tenant, protocol_.model_name(), std::to_string(protocol_.version())})
      ->Increment();
  return absl::OkStatus();
}

void ScoreStreamCore::Step(const v1::StepRequest& step, int64_t received_ns,
                       int64_t stream_deadline_ns, v1::ScoreResponse* response, Answer answer) {
  if (absl::Status allowed = protocol_.CheckStep(step); !allowed.ok()) {
    answer(allowed);
    return;
  }
  // The budget runs from the step's arrival; the stream's own deadline,
  // when earlier, bounds it too. A step that cannot start in time is
  // refused before its frames are decoded (overload is when that work
  // matters most); Submit checks again.
  int64_t deadline_ns = received_ns + absl::ToInt64Nanoseconds(step_timeout_);
  if (stream_deadline_ns > 0) deadline_ns = std::min(deadline_ns, stream_deadline_ns);
  if (absl::Status admitted = context_->scorer->Admit(deadline_ns); !admitted.ok()) {
    SetError(admitted, step.step_index(), response);
    answer(absl::OkStatus());
    return;
  }
  StreamScorer::Step queued;
  queued.session = protocol_.session();
  queued.index = step.step_index();
  queued.deadline_ns = deadline_ns;
  queued.step_timeout = step_timeout_;
  queued.decode = [this, &step](StepFrames* frames) { return protocol_.ConvertFrames(step, frames); };
  queued.done = [this, &step, received_ns, response, answer](absl::StatusOr<StepScore> score,
                                                             const StepTiming& timing) {
    if (!score.ok()) {
      SetError(score.status(), step.step_index(), response);
      answer(absl::OkStatus());
      return;
    }
    response->Clear();
    v1::StepResult* result = response->mutable_step();
    protocol_.Scored(*score, result);
    v1::ServerTiming* out = result->mutable_timing();
    out->set_queue_us(timing.queue_us);
    out->set_decode_us(timing.decode_us);
    out->set_compute_us(timing.compute_us);
    out->set_batch_size(timing.batch_size);
    out->set_frames_encoded(timing.frames_encoded);
    const int64_t total_us = (NowNs() - received_ns) / 1000;
    out->set_total_us(total_us);
    out->set_other_us(
        std::max<int64_t>(0, total_us - timing.queue_us - timing.decode_us - timing.compute_us));
    context_->metrics->steps->Increment();
    context_->metrics->step_latency->Observe(static_cast<double>(total_us) * 1e-6);
    context_->metrics->queue_delay->Observe(static_cast<double>(timing.queue_us) * 1e-6);
    answer(absl::OkStatus());
  };
  const int64_t index = step.step_index();
  if (absl::Status submitted = context_->scorer->Submit(std::move(queued)); !submitted.ok()) {
    SetError(submitted, index, response);
    answer(absl::OkStatus());
  }
}

void ScoreStreamCore::Candidates(const v1::CandidatesRequest& request,
                                 v1::ScoreResponse* response, Answer answer) {
  if (!protocol_.open()) {
    answer(absl::FailedPreconditionError(
        "candidates before the session was opened: the first message must be a SessionStart"));
    return;
  }
  absl::Status scheduled = context_->start_pool->Schedule([this, &request, response, answer]() {
    UseScoreThreads(context_->score_threads);
    v1::CandidatesResult result;
    int64_t steps = 0;
    absl::Status scored = GuardedCall(
        [&] { return protocol_.ScoreCandidates(request, context_->limits, &result, &steps); });
    if (!scored.ok()) {
      SetError(scored, protocol_.expected_step(), response);
    } else {
      response->Clear();
      *response->mutable_candidates() = std::move(result);
      context_->metrics->candidate_steps->Increment(static_cast<double>(steps));
    }
    answer(absl::OkStatus());
  });
  if (!scheduled.ok()) answer(scheduled);
}

void ScoreStreamCore::SetError(const absl::Status& status, int64_t step_index,
                           v1::ScoreResponse* response) {
  context_->metrics->RecordError("Score", status.code());
  response->Clear();
  v1::StreamError* error = response->mutable_error();
  error->set_code(static_cast<int>(status.code()));
  error->set_message(ClientMessage(status));
  error->set_step_index(step_index);
  error->set_retry_after_ms(absl::ToInt64Milliseconds(RetryAfter(status)));
}

}  // namespace reds
