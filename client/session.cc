// reds::client (client/include/reds/client.h) on gRPC's callback API: one
// ClientBidiReactor per Score stream, replies queued for the session's thread,
// reopening after a broken stream.
#include <algorithm>
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <optional>
#include <random>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "client/channel.h"
#include "grpcpp/generic/generic_stub.h"
#include "proto/retry_after.h"
#include "reds/client.h"
#include "reds/v1/reward.grpc.pb.h"

namespace reds::client {
namespace {

// The proto-level options of the same connection: the connection fields as
// given, the call deadline for every unary call.
ClientOptions ToClientOptions(const Options& options) {
  ClientOptions out;
  static_cast<ConnectionOptions&>(out) = options;
  out.deadline = options.call_deadline;
  return out;
}

// Frames -> the wire: raw RGB bytes, rows packed.
absl::Status ToStepFrames(absl::Span<const ImageView> views, v1::StepFrames* out) {
  if (views.empty()) return absl::InvalidArgumentError("a step needs at least one frame");
  for (size_t i = 0; i < views.size(); ++i) {
    const ImageView& view = views[i];
    if (view.data == nullptr || view.height <= 0 || view.width <= 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("frame ", i, ": no pixels (data, height and width must be set)"));
    }
    const size_t row = static_cast<size_t>(view.width) * 3;
    const size_t stride = view.stride == 0 ? row : view.stride;
    if (stride < row) {
      return absl::InvalidArgumentError(
          absl::StrCat("frame ", i, ": stride ", stride, " < width * 3 = ", row));
    }
    v1::Frame* frame = out->add_frames();
    frame->set_camera(view.camera);
    v1::RawImage* raw = frame->mutable_raw();
    raw->set_height(view.height);
    raw->set_width(view.width);
    raw->set_channels(3);
    std::string* data = raw->mutable_data();
    data->resize(row * static_cast<size_t>(view.height));
    for (int y = 0; y < view.height; ++y) {
      const uint8_t* src = view.data + stride * static_cast<size_t>(y);
      char* dst = data->data() + row * static_cast<size_t>(y);
      if (view.format == PixelFormat::kRGB) {
        std::copy(src, src + row, dst);
      } else {
        for (size_t x = 0; x < row; x += 3) {
          dst[x] = static_cast<char>(src[x + 2]);
          dst[x + 1] = static_cast<char>(src[x + 1]);
          dst[x + 2] = static_cast<char>(src[x]);
        }
      }
    }
  }
  return absl::OkStatus();
}

void FillModelSpec(const SessionConfig& config, v1::ModelSpec* spec) {
  spec->set_name(config.model);
  if (config.version > 0) {
    spec->set_version(config.version);
  } else if (!config.label.empty()) {
    spec->set_label(config.label);
  }
}

void FillTask(const SessionConfig& config, v1::TaskSpec* task) {
  task->set_task(config.task);
  for (const std::string& x : config.instructions) task->add_instructions(x);
}

void FillOptions(const SessionConfig& config, v1::ScoreOptions* options) {
  options->set_monotonic(config.monotonic);
  options->set_reward_kind(config.raw_reward ? v1::REWARD_KIND_RAW : v1::REWARD_KIND_NORMALIZED);
  options->set_step_timeout_ms(config.step_timeout_ms);
}

StepReply ToReply(const v1::StepResult& result) {
  StepReply reply;
  reply.step = result.step_index();
  reply.reward = result.reward();
  reply.raw_reward = result.raw_reward();
  reply.normalized_reward = result.normalized_reward();
  reply.subtask = result.subtask();
  reply.subtask_instruction = result.subtask_instruction();
  reply.similarity.assign(result.similarity().begin(), result.similarity().end());
  reply.score.assign(result.score().begin(), result.score().end());
  if (result.has_confidence()) reply.confidence = result.confidence();
  if (result.has_novelty()) reply.novelty = result.novelty();
  reply.failed = result.failed();
  reply.model_version = result.model_version();
  reply.server_us = result.timing().total_us();
  return reply;
}

// The scores of one part's episodes, appended in order. INTERNAL when the
// server answered for another number of episodes than it was sent.
absl::Status AppendScores(const google::protobuf::RepeatedPtrField<v1::EpisodeScores>& scored,
                          int sent, const char* what, std::vector<std::vector<StepReply>>* out) {
  if (scored.size() != sent) {
    return absl::InternalError(
        absl::StrCat("the server scored ", scored.size(), " of ", sent, " ", what));
  }
  for (const v1::EpisodeScores& scores : scored) {
    std::vector<StepReply>& steps = out->emplace_back();
    for (const v1::StepResult& r : scores.steps()) steps.push_back(ToReply(r));
  }
  return absl::OkStatus();
}

// Converts `episodes` (episodes[e][t] = the frames of step t) to messages and
// hands them to `send` in order, in parts whose encoded size stays within
// max_message_bytes less a sixteenth (gRPC's framing and the request's other
// fields). A part holds at least one episode: one larger than the limit on its
// own goes alone and the transport refuses it (RESOURCE_EXHAUSTED).
// `what` names an episode in errors ("episode", "candidate").
absl::Status SendInParts(const std::vector<std::vector<std::vector<ImageView>>>& episodes,
                         int max_message_bytes, const char* what,
                         const std::function<absl::Status(std::vector<v1::Episode>*)>& send) {
  const size_t limit =
      static_cast<size_t>(max_message_bytes) - static_cast<size_t>(max_message_bytes) / 16;
  std::vector<v1::Episode> part;
  size_t bytes = 0;
  for (size_t e = 0; e < episodes.size(); ++e) {
    v1::Episode episode;
    for (size_t t = 0; t < episodes[e].size(); ++t) {
      absl::Status built = ToStepFrames(episodes[e][t], episode.add_steps());
      if (!built.ok()) {
        return absl::InvalidArgumentError(
            absl::StrCat(what, " ", e, " step ", t, ": ", built.message()));
      }
    }
    const size_t size = episode.ByteSizeLong() + 11;  // with its field tag and length
    if (!part.empty() && bytes + size > limit) {
      absl::Status sent = send(&part);
      if (!sent.ok()) return sent;
      part.clear();
      bytes = 0;
    }
    part.push_back(std::move(episode));
    bytes += size;
  }
  return part.empty() ? absl::OkStatus() : send(&part);
}

// One Score stream. Writes are queued (one in flight at a time, as gRPC
// requires); replies and the final status are handed to the waiting thread.
class StreamReactor : public grpc::ClientBidiReactor<v1::ScoreRequest, v1::ScoreResponse> {
 public:
  StreamReactor(v1::RewardService::Stub* stub, const ClientOptions& options, bool wait_for_ready,
                absl::Duration open_deadline) {
    // The stream lives as long as the session; only opening is bounded
    // (wait_for_ready rides out a restarting server within that time).
    PrepareContext(&context_, options, absl::Hours(24 * 365));
    context_.set_wait_for_ready(wait_for_ready);
    open_deadline_ = absl::Now() + open_deadline;
    stub->async()->Score(&context_, this);
    StartRead(&incoming_);
    StartCall();
  }
  ~StreamReactor() override {
    context_.TryCancel();
    std::unique_lock<std::mutex> lock(mu_);
    done_cv_.wait(lock, [&] { return done_; });
  }

  // The request is shared, not copied: a session keeps its unanswered steps
  // (frames included) for a replay after a reconnect.
  void Write(std::shared_ptr<const v1::ScoreRequest> request) {
    const v1::ScoreRequest* next = nullptr;
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (done_) return;
      outgoing_.push_back(std::move(request));
      if (writing_) return;
      writing_ = true;
      next = outgoing_.front().get();
    }
    StartWrite(next);
  }
  void WritesDone() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (done_ || half_closed_) return;
      half_closed_ = true;
      if (writing_) return;  // sent after the queue drains
      writing_ = true;
    }
    StartWritesDone();
  }

  // The next reply, or nullopt when the stream ended (final_status()) or
  // `deadline` passed (timed_out = true).
  std::optional<v1::ScoreResponse> Next(absl::Time deadline, bool* timed_out) {
    std::unique_lock<std::mutex> lock(mu_);
    *timed_out = false;
    const bool ready = cv_.wait_until(lock, absl::ToChronoTime(deadline),
                                      [&] { return !incoming_queue_.empty() || done_; });
    if (!incoming_queue_.empty()) {
      v1::ScoreResponse response = std::move(incoming_queue_.front());
      incoming_queue_.pop_front();
      return response;
    }
    if (!ready) *timed_out = true;
    return std::nullopt;
  }
  bool done() {
    std::lock_guard<std::mutex> lock(mu_);
    return done_;
  }
  absl::Status final_status() {
    std::unique_lock<std::mutex> lock(mu_);
    done_cv_.wait(lock, [&] { return done_; });
    return final_;
  }
  void Cancel() { context_.TryCancel(); }
  absl::Time open_deadline() const { return open_deadline_; }

  void OnWriteDone(bool ok) override {
    bool writes_done = false;
    const v1::ScoreRequest* next = nullptr;
    {
      std::lock_guard<std::mutex> lock(mu_);
      outgoing_.pop_front();
      if (!ok) {
        writing_ = false;
        return;  // the stream broke; OnDone follows
      }
      if (!outgoing_.empty()) {
        next = outgoing_.front().get();
      } else if (half_closed_) {
        writes_done = true;
      } else {
        writing_ = false;
      }
    }
    if (next != nullptr) {
      StartWrite(next);
    } else if (writes_done) {
      StartWritesDone();
    }
  }
  void OnWritesDoneDone(bool ok) override {}
  void OnReadDone(bool ok) override {
    if (!ok) return;  // the stream ended; OnDone follows
    {
      std::lock_guard<std::mutex> lock(mu_);
      incoming_queue_.push_back(incoming_);
    }
    cv_.notify_all();
    StartRead(&incoming_);
  }
  void OnDone(const grpc::Status& status) override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      done_ = true;
      final_ = FromGrpcStatus(status);
      if (final_.ok()) final_ = absl::AbortedError("the server ended the stream");
    }
    cv_.notify_all();
    done_cv_.notify_all();
  }

 private:
  grpc::ClientContext context_;
  absl::Time open_deadline_;
  v1::ScoreResponse incoming_;
  std::mutex mu_;
  std::condition_variable cv_, done_cv_;
  std::deque<std::shared_ptr<const v1::ScoreRequest>> outgoing_;  // front = being written
  std::deque<v1::ScoreResponse> incoming_queue_;
  bool writing_ = false;
  bool half_closed_ = false;
  bool done_ = false;
  absl::Status final_;
};

// Codes after which a stream is worth reopening: the server went away or is
// draining, the connection dropped, the stream's lifetime ran out.
bool Reconnectable(const absl::Status& status) {
  return status.code() == absl::StatusCode::kUnavailable ||
         status.code() == absl::StatusCode::kDeadlineExceeded;
}

class SessionImpl : public Session {
 public:
  SessionImpl(std::shared_ptr<v1::RewardService::Stub> stub, ClientOptions options,
              Options public_options, SessionConfig config)
      : stub_(std::move(stub)),
        options_(std::move(options)),
        public_options_(std::move(public_options)),
        config_(std::move(config)) {
    auto request = std::make_shared<v1::ScoreRequest>();
    v1::SessionStart* start = request->mutable_start();
    FillModelSpec(config_, start->mutable_model());
    for (const std::string& c : config_.cameras) start->add_cameras(c);
    FillTask(config_, start->mutable_task());
    FillOptions(config_, start->mutable_options());
    start->set_routing_key(config_.routing_key);
    start_ = std::move(request);
  }

  absl::Status Open(bool wait_for_ready, absl::Time deadline) {
    stream_.reset();  // cancels and waits for the old stream
    stream_ = std::make_unique<StreamReactor>(stub_.get(), options_, wait_for_ready,
                                              deadline - absl::Now());
    stream_->Write(start_);
    absl::StatusOr<v1::ScoreResponse> response =
        NextReply(deadline, "the server did not answer the session start in time");
    if (!response.ok()) {
      stream_.reset();
      return response.status();
    }
    if (!response->has_started()) {
      stream_.reset();
      return absl::InternalError("expected SessionStarted as the first reply");
    }
    const v1::SessionStarted& s = response->started();
    info_.model = s.model_name();
    info_.version = s.model_version();
    info_.cameras.assign(s.cameras().begin(), s.cameras().end());
    info_.instructions.assign(s.instructions().begin(), s.instructions().end());
    info_.frame_size = s.frame_size();
    info_.window = s.window();
    info_.session_id = s.session_id();
    idle_timeout_ = absl::Milliseconds(s.idle_timeout_ms());
    next_step_ = 0;
    last_sent_ = absl::Now();
    return absl::OkStatus();
  }

  ~SessionImpl() override { stream_.reset(); }

  absl::StatusOr<StepReply> Step(absl::Span<const ImageView> frames) override {
    const absl::Time deadline = absl::Now() + public_options_.step_deadline;
    // Replies of earlier Step() calls that gave up waiting are dropped here
    // (their steps counted on the server), within this step's deadline.
    while (!pending_.empty() && pending_.front().abandoned) {
      absl::StatusOr<StepReply> late = ReceiveUntil(deadline);
      if (!late.ok() && late.status().code() == absl::StatusCode::kDeadlineExceeded) {
        return absl::DeadlineExceededError(
            "the previous step is still unanswered after this step's deadline");
      }
    }
    absl::Status sent = Send(frames, deadline);
    if (!sent.ok()) return sent;
    absl::StatusOr<StepReply> reply = ReceiveUntil(deadline);
    if (!reply.ok() && reply.status().code() == absl::StatusCode::kDeadlineExceeded &&
        !pending_.empty()) {
      pending_.front().abandoned = true;
    }
    return reply;
  }

  absl::Status Send(absl::Span<const ImageView> frames) override {
    return Send(frames, absl::Now() + public_options_.step_deadline);
  }

  absl::StatusOr<StepReply> Receive() override {
    return ReceiveUntil(absl::Now() + public_options_.step_deadline);
  }

  absl::Status Send(absl::Span<const ImageView> frames, absl::Time deadline) {
    if (static_cast<int>(pending_.size()) >= std::max(1, config_.max_in_flight)) {
      return absl::FailedPreconditionError(
          absl::StrCat("max_in_flight = ", config_.max_in_flight, " steps are outstanding"));
    }
    if (const absl::Duration left = back_off_until_ - absl::Now(); left > absl::ZeroDuration()) {
      return reds::WithRetryAfter(
          absl::ResourceExhaustedError(absl::StrCat(
              "backing off after the server refused ", refusals_in_a_row_,
              " step(s) in a row for load: ", absl::ToInt64Milliseconds(left),
              " ms left; nothing sent")),
          left);
    }
    // Shape checks on the views, before any pixel is copied.
    for (const ImageView& view : frames) {
      if (info_.frame_size > 0 && (view.height != info_.frame_size || view.width != info_.frame_size)) {
        return absl::InvalidArgumentError(absl::StrCat(
            "frame is ", view.height, "x", view.width, " but the model takes ",
            info_.frame_size, "x", info_.frame_size));
      }
    }
    if (frames.size() != info_.cameras.size() && !info_.cameras.empty()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "a step needs one frame per camera (", info_.cameras.size(), "), got ", frames.size()));
    }
    Pending step;
    step.request = std::make_shared<v1::ScoreRequest>();
    // The one copy of the pixels: caller memory -> the request.
    absl::Status built = ToStepFrames(frames, step.request->mutable_step()->mutable_frames());
    if (!built.ok()) return built;
    if (stream_ == nullptr || stream_->done()) {
      if (!config_.reconnect) {
        return stream_ == nullptr ? absl::FailedPreconditionError("the session is closed")
                                  : stream_->final_status();
      }
      absl::Status reopened = Reopen(deadline);
      if (!reopened.ok()) return reopened;
    }
    step.index = next_step_++;
    WriteStep(&step);
    pending_.push_back(std::move(step));
    return absl::OkStatus();
  }

  absl::StatusOr<StepReply> ReceiveUntil(absl::Time deadline) {
    if (pending_.empty()) return absl::FailedPreconditionError("no step in flight");
    while (true) {
      if (stream_ == nullptr) {
        absl::Status reopened = Reopen(deadline);
        if (!reopened.ok()) return reopened;
      }
      bool timed_out = false;
      std::optional<v1::ScoreResponse> response = stream_->Next(deadline, &timed_out);
      if (response.has_value()) {
        if (response->has_step()) {
          if (response->step().step_index() != pending_.front().index) continue;  // stale
          pending_.pop_front();
          refusals_in_a_row_ = 0;
          StepReply reply = ToReply(response->step());
          reply.episode_restarted = restarted_;
          restarted_ = false;
          return reply;
        }
        if (response->has_error()) {
          // The server refused the frames of the oldest step; it was not
          // counted, so its index is free again.
          absl::Status refused = FromStreamError(response->error());
          BackOffAfter(refused);
          pending_.pop_front();
          if (pending_.empty()) {
            next_step_ = response->error().step_index();
          } else {
            // Later steps were sent with indices the server will refuse:
            // start over on a fresh stream with them.
            stream_->Cancel();
            stream_.reset();
          }
          return refused;
        }
        continue;  // a late ResetDone
      }
      if (timed_out) {
        return absl::DeadlineExceededError(absl::StrCat(
            "no reply to step ", pending_.front().index, " within ",
            absl::FormatDuration(public_options_.step_deadline), "; it stays in flight"));
      }
      // The stream ended.
      absl::Status ended = stream_->final_status();
      const bool idle_expired = ended.code() == absl::StatusCode::kFailedPrecondition &&
                                idle_timeout_ > absl::ZeroDuration() &&
                                absl::Now() - last_sent_ >= idle_timeout_;
      if (!config_.reconnect || !(Reconnectable(ended) || idle_expired)) {
        stream_.reset();
        pending_.clear();
        return ended;
      }
      absl::Status reopened = Reopen(deadline);
      if (!reopened.ok()) return reopened;
    }
  }

  int in_flight() const override { return static_cast<int>(pending_.size()); }

  absl::StatusOr<std::vector<std::vector<StepReply>>> ScoreCandidates(
      const std::vector<std::vector<std::vector<ImageView>>>& candidates) override {
    if (!pending_.empty()) {
      return absl::FailedPreconditionError(absl::StrCat(
          pending_.size(), " step(s) in flight: receive them before scoring candidates"));
    }
    if (stream_ == nullptr) return absl::FailedPreconditionError("the session is closed");
    if (stream_->done()) return stream_->final_status();
    if (candidates.empty()) return absl::InvalidArgumentError("no candidates");
    const absl::Time deadline = absl::Now() + public_options_.call_deadline;
    std::vector<std::vector<StepReply>> out;
    out.reserve(candidates.size());
    // Every part is a fork of the same state.
    absl::Status scored = SendInParts(
        candidates, public_options_.max_message_bytes, "candidate",
        [&](std::vector<v1::Episode>* part) -> absl::Status {
          auto request = std::make_shared<v1::ScoreRequest>();
          for (v1::Episode& c : *part) *request->mutable_candidates()->add_candidates() = std::move(c);
          const int sent = static_cast<int>(part->size());
          stream_->Write(std::move(request));
          last_sent_ = absl::Now();
          while (true) {
            absl::StatusOr<v1::ScoreResponse> response =
                NextReply(deadline, absl::StrCat("no answer to the candidates within ",
                                                 absl::FormatDuration(public_options_.call_deadline)));
            if (!response.ok()) return response.status();
            if (response->has_error()) return FromStreamError(response->error());
            if (!response->has_candidates()) continue;  // a late ResetDone
            return AppendScores(response->candidates().candidates(), sent, "candidates", &out);
          }
        });
    if (!scored.ok()) return scored;
    return out;
  }

  absl::Status Reset() override {
    const absl::Time deadline = absl::Now() + public_options_.step_deadline;
    pending_.clear();
    if (stream_ == nullptr || stream_->done()) {
      restarted_ = false;
      return Reopen(deadline, /*restart=*/false);
    }
    auto reset = std::make_shared<v1::ScoreRequest>();
    reset->mutable_reset();
    stream_->Write(std::move(reset));
    last_sent_ = absl::Now();
    while (true) {
      bool timed_out = false;
      std::optional<v1::ScoreResponse> response = stream_->Next(deadline, &timed_out);
      if (response.has_value()) {
        if (response->has_reset()) break;
        continue;  // replies of the dropped steps
      }
      if (timed_out) return absl::DeadlineExceededError("no reply to the reset in time");
      return Reopen(deadline, /*restart=*/false);
    }
    next_step_ = 0;
    restarted_ = false;
    return absl::OkStatus();
  }

  absl::Status Close() override {
    if (stream_ == nullptr) return absl::OkStatus();
    pending_.clear();
    stream_->WritesDone();
    absl::Status status = stream_->final_status();
    stream_.reset();
    // A stream the client half-closed ends with OK on the server side; the
    // reactor reports "ended by the server" only for other ends.
    return status.code() == absl::StatusCode::kAborted ? absl::OkStatus() : status;
  }

  const SessionInfo& info() const override { return info_; }
  int64_t reconnects() const override { return reconnects_; }

 private:
  // The stream's next reply before `deadline`. A timeout cancels and drops
  // the stream (the answer would arrive among later replies) and is
  // DEADLINE_EXCEEDED with `timeout_message`; an ended stream gives its
  // final status (UNAVAILABLE if the server ended it with OK).
  absl::StatusOr<v1::ScoreResponse> NextReply(absl::Time deadline, absl::string_view timeout_message) {
    bool timed_out = false;
    std::optional<v1::ScoreResponse> response = stream_->Next(deadline, &timed_out);
    if (response.has_value()) return *std::move(response);
    if (timed_out) {
      stream_->Cancel();
      stream_.reset();
      return absl::DeadlineExceededError(timeout_message);
    }
    absl::Status ended = stream_->final_status();
    if (ended.ok()) return absl::UnavailableError("the server ended the stream without a reply");
    return ended;
  }

  struct Pending {
    int64_t index = 0;
    // The step as sent (shared with the stream's write queue; rewritten
    // only for a replay, when no stream holds it any more).
    std::shared_ptr<v1::ScoreRequest> request;
    bool abandoned = false;  // its Step() call returned DEADLINE_EXCEEDED
  };

  void WriteStep(Pending* step) {
    step->request->mutable_step()->set_step_index(step->index);
    stream_->Write(step->request);
    last_sent_ = absl::Now();
  }

  // A new stream (same start), then the outstanding steps again from index 0.
  absl::Status Reopen(absl::Time deadline, bool restart = true) {
    absl::Status opened = Open(/*wait_for_ready=*/true, deadline);
    if (!opened.ok()) {
      pending_.clear();  // the episode is lost; the next Send tries again
      stream_.reset();
      restarted_ = restart;
      return opened;
    }
    ++reconnects_;
    restarted_ = restart;
    for (Pending& step : pending_) {
      step.index = next_step_++;
      WriteStep(&step);
    }
    return absl::OkStatus();
  }

  // With config_.back_off, a refusal for load that carries a retry estimate
  // starts (or doubles) the back-off.
  void BackOffAfter(const absl::Status& refused) {
    const absl::Duration estimate = reds::RetryAfter(refused);
    if (!config_.back_off || refused.code() != absl::StatusCode::kResourceExhausted ||
        estimate <= absl::ZeroDuration()) {
      return;
    }
    const int k = std::min(++refusals_in_a_row_, 16);
    absl::Duration wait = std::min(estimate * (int64_t{1} << (k - 1)), config_.max_back_off);
    wait *= std::uniform_real_distribution<double>(0.75, 1.25)(jitter_);
    back_off_until_ = absl::Now() + wait;
  }

  std::shared_ptr<v1::RewardService::Stub> stub_;
  const ClientOptions options_;
  const Options public_options_;
  const SessionConfig config_;
  std::shared_ptr<const v1::ScoreRequest> start_;
  std::unique_ptr<StreamReactor> stream_;
  SessionInfo info_;
  std::deque<Pending> pending_;
  int64_t next_step_ = 0;
  int64_t reconnects_ = 0;
  bool restarted_ = false;
  absl::Duration idle_timeout_ = absl::ZeroDuration();
  absl::Time last_sent_ = absl::InfinitePast();
  // Back-off after refusals for load (config_.back_off).
  int refusals_in_a_row_ = 0;
  absl::Time back_off_until_ = absl::InfinitePast();
  std::minstd_rand jitter_{std::random_device{}()};
};

class ClientImpl : public Client {
 public:
  ClientImpl(const std::string& target, Options options)
      : public_options_(std::move(options)),
        options_(ToClientOptions(public_options_)),
        channel_(MakeChannel(target, options_)),
        stub_(v1::RewardService::NewStub(channel_)),
        models_(v1::ModelService::NewStub(channel_)) {}

  absl::StatusOr<std::unique_ptr<Session>> OpenSession(const SessionConfig& config) override {
    if (config.model.empty()) return absl::InvalidArgumentError("SessionConfig.model is empty");
    if (config.max_in_flight < 1) return absl::InvalidArgumentError("max_in_flight must be >= 1");
    if (config.back_off && config.max_back_off <= absl::ZeroDuration()) {
      return absl::InvalidArgumentError("max_back_off must be > 0 with back_off");
    }
    auto session = std::make_unique<SessionImpl>(stub_, options_, public_options_, config);
    absl::Status opened =
        session->Open(/*wait_for_ready=*/false, absl::Now() + public_options_.open_deadline);
    if (!opened.ok()) return opened;
    return std::unique_ptr<Session>(std::move(session));
  }

  absl::StatusOr<std::vector<std::vector<StepReply>>> ScoreEpisodes(
      const SessionConfig& config,
      const std::vector<std::vector<std::vector<ImageView>>>& episodes) override {
    if (episodes.empty()) return absl::InvalidArgumentError("no episodes");
    v1::ScoreEpisodeRequest header;
    FillModelSpec(config, header.mutable_model());
    for (const std::string& c : config.cameras) header.add_cameras(c);
    FillTask(config, header.mutable_task());
    FillOptions(config, header.mutable_options());
    std::vector<std::vector<StepReply>> out;
    out.reserve(episodes.size());
    absl::Status scored = SendInParts(
        episodes, options_.max_message_bytes, "episode",
        [&](std::vector<v1::Episode>* part) -> absl::Status {
          v1::ScoreEpisodeRequest request = header;
          for (v1::Episode& e : *part) *request.add_episodes() = std::move(e);
          grpc::ClientContext context;
          PrepareContext(&context, options_, options_.deadline);
          v1::ScoreEpisodeResponse response;
          absl::Status status = FromGrpcStatus(stub_->ScoreEpisode(&context, request, &response));
          if (!status.ok()) return status;
          // Later parts are scored by the version that scored the first,
          // even if a label moves or a newer version turns ready in between.
          header.mutable_model()->set_version(response.model_version());
          return AppendScores(response.episodes(), static_cast<int>(part->size()), "episodes",
                              &out);
        });
    if (!scored.ok()) return scored;
    return out;
  }

  absl::StatusOr<StepReply> InferSubtask(const SessionConfig& config,
                                         const std::vector<std::vector<ImageView>>& steps) override {
    v1::InferSubtaskRequest request;
    FillModelSpec(config, request.mutable_model());
    for (const std::string& c : config.cameras) request.add_cameras(c);
    FillTask(config, request.mutable_task());
    for (size_t t = 0; t < steps.size(); ++t) {
      absl::Status built = ToStepFrames(steps[t], request.add_frames());
      if (!built.ok()) {
        return absl::InvalidArgumentError(absl::StrCat("step ", t, ": ", built.message()));
      }
    }
    grpc::ClientContext context;
    PrepareContext(&context, options_, options_.deadline);
    v1::InferSubtaskResponse response;
    absl::Status status = FromGrpcStatus(stub_->InferSubtask(&context, request, &response));
    if (!status.ok()) return status;
    StepReply reply;
    reply.step = static_cast<int64_t>(steps.size()) - 1;
    reply.subtask = response.subtask();
    reply.subtask_instruction = response.subtask_instruction();
    reply.similarity.assign(response.similarity().begin(), response.similarity().end());
    reply.score.assign(response.score().begin(), response.score().end());
    reply.raw_reward = response.raw_reward();
    reply.normalized_reward = response.normalized_reward();
    if (response.has_confidence()) reply.confidence = response.confidence();
    if (response.has_novelty()) reply.novelty = response.novelty();
    reply.reward = config.raw_reward ? reply.raw_reward : reply.normalized_reward;
    reply.model_version = response.model_version();
    return reply;
  }

  absl::StatusOr<std::vector<ModelSummary>> ListModels() override {
    grpc::ClientContext context;
    PrepareContext(&context, options_, options_.deadline);
    v1::ListModelsResponse response;
    absl::Status status = FromGrpcStatus(models_->ListModels(&context, {}, &response));
    if (!status.ok()) return status;
    std::vector<ModelSummary> out;
    for (const v1::ModelStatus& m : response.models()) {
      ModelSummary& summary = out.emplace_back();
      summary.name = m.name();
      summary.default_version = m.default_version();
      for (const v1::VersionStatus& v : m.versions()) {
        if (v.state() == v1::VERSION_STATE_READY) summary.ready_versions.push_back(v.version());
      }
      for (const auto& [label, version] : m.labels()) summary.labels.emplace_back(label, version);
      std::sort(summary.labels.begin(), summary.labels.end());
    }
    return out;
  }

  absl::Status CheckHealth(const std::string& service) override {
    return reds::CheckHealth(channel_, options_, service);
  }

 private:
  const Options public_options_;
  const ClientOptions options_;
  std::shared_ptr<grpc::Channel> channel_;
  std::shared_ptr<v1::RewardService::Stub> stub_;
  std::unique_ptr<v1::ModelService::Stub> models_;
};

}  // namespace

absl::Duration RetryAfter(const absl::Status& status) { return reds::RetryAfter(status); }

absl::StatusOr<std::unique_ptr<Client>> Client::Connect(const std::string& target,
                                                        const Options& options) {
  if (target.empty()) return absl::InvalidArgumentError("empty server address");
  if (!options.load_balancing.empty() && options.load_balancing != "round_robin" &&
      options.load_balancing != "pick_first") {
    return absl::InvalidArgumentError(absl::StrCat(
        "load_balancing must be empty, pick_first or round_robin, not ", options.load_balancing));
  }
  if (options.step_deadline <= absl::ZeroDuration() ||
      options.call_deadline <= absl::ZeroDuration() ||
      options.open_deadline <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("deadlines must be > 0");
  }
  return std::unique_ptr<Client>(new ClientImpl(target, options));
}

}  // namespace reds::client
