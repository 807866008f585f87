// The proto-level reward client (see reward_client.h).
#include "client/reward_client.h"

#include <memory>
#include <utility>

#include "absl/time/clock.h"

namespace reds {

ScoreStream::~ScoreStream() {
  if (!finished_ && context_ != nullptr) {
    context_->TryCancel();
    FinishNow().IgnoreError();
  }
}

absl::Status ScoreStream::FinishNow() {
  if (!finished_) {
    final_status_ = FromGrpcStatus(stream_->Finish());
    finished_ = true;
  }
  return final_status_;
}

absl::StatusOr<v1::ScoreResponse> ScoreStream::Exchange(const v1::ScoreRequest& request) {
  if (finished_) return final_status_.ok() ? absl::FailedPreconditionError("stream closed") : final_status_;
  v1::ScoreResponse response;
  if (!stream_->Write(request) || !stream_->Read(&response)) {
    absl::Status status = FinishNow();
    return status.ok() ? absl::AbortedError("the server ended the stream") : status;
  }
  return response;
}

absl::StatusOr<v1::StepResult> ScoreStream::Step(const v1::StepFrames& frames) {
  v1::ScoreRequest request;
  request.mutable_step()->set_step_index(next_step_);
  *request.mutable_step()->mutable_frames() = frames;
  absl::StatusOr<v1::ScoreResponse> response = Exchange(request);
  if (!response.ok()) return response.status();
  if (response->has_error()) return FromStreamError(response->error());
  if (!response->has_step()) return absl::InternalError("expected a step reply");
  ++next_step_;
  return response->step();
}

absl::Status ScoreStream::Reset() {
  v1::ScoreRequest request;
  request.mutable_reset();
  absl::StatusOr<v1::ScoreResponse> response = Exchange(request);
  if (!response.ok()) return response.status();
  if (!response->has_reset()) return absl::InternalError("expected a reset reply");
  next_step_ = 0;
  return absl::OkStatus();
}

absl::Status ScoreStream::Close() {
  if (finished_) return final_status_;
  stream_->WritesDone();
  v1::ScoreResponse extra;
  while (stream_->Read(&extra)) {
  }
  return FinishNow();
}

RewardClient::RewardClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options)
    : options_(options),
      channel_(std::move(channel)),
      reward_(v1::RewardService::NewStub(channel_)),
      models_(v1::ModelService::NewStub(channel_)) {}

std::unique_ptr<RewardClient> RewardClient::Connect(const std::string& address,
                                                    ClientOptions options) {
  return std::unique_ptr<RewardClient>(new RewardClient(MakeChannel(address, options), options));
}

absl::Status RewardClient::WaitForReady(absl::Duration timeout) {
  const auto deadline = absl::ToChronoTime(absl::Now() + timeout);
  if (!channel_->WaitForConnected(deadline)) {
    return absl::DeadlineExceededError("server not reachable");
  }
  return absl::OkStatus();
}

void RewardClient::SetDeadline(grpc::ClientContext* context, absl::Duration deadline) const {
  PrepareContext(context, options_, deadline);
}

absl::StatusOr<v1::ListModelsResponse> RewardClient::ListModels() {
  grpc::ClientContext context;
  SetDeadline(&context, options_.deadline);
  v1::ListModelsResponse response;
  absl::Status status = FromGrpcStatus(models_->ListModels(&context, {}, &response));
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::ModelStatus> RewardClient::GetModel(const std::string& name) {
  grpc::ClientContext context;
  SetDeadline(&context, options_.deadline);
  v1::GetModelRequest request;
  request.set_name(name);
  v1::ModelStatus response;
  absl::Status status = FromGrpcStatus(models_->GetModel(&context, request, &response));
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::ScoreEpisodeResponse> RewardClient::ScoreEpisode(
    const v1::ScoreEpisodeRequest& request) {
  grpc::ClientContext context;
  SetDeadline(&context, options_.deadline);
  v1::ScoreEpisodeResponse response;
  absl::Status status = FromGrpcStatus(reward_->ScoreEpisode(&context, request, &response));
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::InferSubtaskResponse> RewardClient::InferSubtask(
    const v1::InferSubtaskRequest& request) {
  grpc::ClientContext context;
  SetDeadline(&context, options_.deadline);
  v1::InferSubtaskResponse response;
  absl::Status status = FromGrpcStatus(reward_->InferSubtask(&context, request, &response));
  if (!status.ok()) return status;
  return response;
}

std::unique_ptr<ScoreStream> RewardClient::OpenRawScoreStream() {
  std::unique_ptr<ScoreStream> stream(new ScoreStream());
  stream->context_ = std::make_unique<grpc::ClientContext>();
  SetDeadline(stream->context_.get(), options_.stream_deadline);
  stream->stream_ = reward_->Score(stream->context_.get());
  return stream;
}

absl::StatusOr<std::unique_ptr<ScoreStream>> RewardClient::OpenScoreStream(
    const v1::SessionStart& start) {
  std::unique_ptr<ScoreStream> stream = OpenRawScoreStream();
  v1::ScoreRequest request;
  *request.mutable_start() = start;
  absl::StatusOr<v1::ScoreResponse> response = stream->Exchange(request);
  if (!response.ok()) return response.status();
  if (!response->has_started()) return absl::InternalError("expected SessionStarted");
  stream->started_ = response->started();
  return stream;
}

}  // namespace reds
