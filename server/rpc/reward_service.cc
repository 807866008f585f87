#include "server/rpc/reward_service.h"

#include <atomic>
#include <chrono>
#include <optional>

#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "server/score_stream.h"

namespace reds {
namespace {

int64_t NowNs() { return absl::GetCurrentTimeNanos(); }

// The stream's own deadline in ns since the epoch; 0 for none.
int64_t DeadlineNs(const grpc::CallbackServerContext* context) {
  const auto deadline = context->deadline();
  if (deadline == std::chrono::system_clock::time_point::max()) return 0;
  return std::chrono::duration_cast<std::chrono::nanoseconds>(deadline.time_since_epoch()).count();
}

// ---------------------------------------------------------------------------
// Score: one stream = one session. States: reading (a read is outstanding),
// handling (the core has the message: on this thread, the start pool or in
// the batcher), writing (the answer is being written). Exactly one at a
// time, so a stream's steps are handled in order; End() from other threads
// finishes at the next safe point.
class ScoreReactor final : public grpc::ServerBidiReactor<v1::ScoreRequest, v1::ScoreResponse>,
                           public ManagedSession {
 public:
  ScoreReactor(ServiceCore* core, grpc::CallbackServerContext* context)
      : core_(core), context_(context), stream_context_(core->stream), stream_(&stream_context_) {
    core_->metrics->requests->Get({"Score"})->Increment();
    last_active_ns_.store(NowNs());
    // Allowed even during a drain here: SessionManager::Add refuses then,
    // with the session's own message.
    absl::StatusOr<Caller> caller = Authorize(*core_, context, Scope::kScore);
    absl::StatusOr<TenantSpace*> space =
        caller.ok() ? core_->tenants->Get(caller->tenant) : caller.status();
    absl::Status added = space.status();
    if (added.ok()) {
      // The stream finds models in its tenant's registry alone.
      stream_context_.registry = (*space)->registry.get();
      stream_context_.tenant = caller->tenant;
      stream_context_.next_session_id = &(*space)->next_session_id;
      added = core_->sessions->Add(this, caller->tenant, core_->tenants->quotas().max_sessions,
                                   "--tenant_max_sessions");
    }
    if (caller.ok()) core_->metrics->tenant_requests->Get({caller->tenant, "Score"})->Increment();
    if (!added.ok()) {
      core_->metrics->RecordError("Score", added.code());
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
      // Half-close or cancellation: the episode is over.
      state_ = ok ? State::kHandling : State::kFinished;
    }
    last_active_ns_.store(received);
    if (!ok) {
      Finish(grpc::Status::OK);
      return;
    }
    Ref();  // released when the answer came
    stream_.Handle(request_, received, DeadlineNs(context_), &response_,
                   [this](const absl::Status& end) {
                     if (end.ok()) {
                       Write();
                     } else {
                       FinishWith(end);
                     }
                     Unref();
                   });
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
      state_ = end.has_value() ? State::kFinished : State::kReading;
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

 private:
  enum class State { kReading, kHandling, kWriting, kFinished };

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
    if (!status.ok()) core_->metrics->RecordError("Score", status.code());
  }

  ServiceCore* const core_;
  grpc::CallbackServerContext* const context_;
  std::atomic<int> refs_{1};  // gRPC's, released in OnDone
  std::atomic<int64_t> last_active_ns_{0};
  bool registered_ = false;

  mutable absl::Mutex mu_;
  State state_ ABSL_GUARDED_BY(mu_) = State::kReading;
  std::optional<absl::Status> pending_end_ ABSL_GUARDED_BY(mu_);

  // Touched only by whoever holds the message (the handling state).
  v1::ScoreRequest request_;
  v1::ScoreResponse response_;
  StreamContext stream_context_;  // the server's, with the tenant's registry
  ScoreStreamCore stream_;        // the session and its work (score_stream.h)
};

}  // namespace

grpc::ServerBidiReactor<v1::ScoreRequest, v1::ScoreResponse>* RewardServiceImpl::Score(
    grpc::CallbackServerContext* context) {
  return new ScoreReactor(core_, context);
}

grpc::ServerUnaryReactor* RewardServiceImpl::ScoreEpisode(grpc::CallbackServerContext* context,
                                                          const v1::ScoreEpisodeRequest* request,
                                                          v1::ScoreEpisodeResponse* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "ScoreEpisode", Scope::kScore,
                  [core, context, request, response](TenantSpace& space) {
    return ScoreEpisodes(*space.registry, core->scoring, *request, StillWantedBy(context), response);
  });
}

grpc::ServerUnaryReactor* RewardServiceImpl::InferSubtask(grpc::CallbackServerContext* context,
                                                          const v1::InferSubtaskRequest* request,
                                                          v1::InferSubtaskResponse* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "InferSubtask", Scope::kScore,
                  [core, context, request, response](TenantSpace& space) {
    return reds::InferSubtask(*space.registry, core->scoring, *request, StillWantedBy(context),
                              response);
  });
}

}  // namespace reds
