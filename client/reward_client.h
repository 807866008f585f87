// Internal to the project: the proto-level reward client its tools, tests
// and benchmarks use (not installed; programs use the public library,
// reds/client.h): the unary RPCs with v1 messages, and ScoreStream, a
// blocking wrapper of one Score stream (start, step, reset, close) that can
// also send malformed requests, for tests of the protocol. The channel,
// options and status conversion are channel.h.
//
// Thread safety: RewardClient is thread-safe (one channel shared by all
// calls). A ScoreStream is used by one thread at a time.
#ifndef REDS_CLIENT_REWARD_CLIENT_H_
#define REDS_CLIENT_REWARD_CLIENT_H_

#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "client/channel.h"
#include "grpcpp/grpcpp.h"
#include "reds/v1/reward.grpc.pb.h"

namespace reds {

class ScoreStream {
 public:
  ~ScoreStream();  // cancels the stream if it is still open

  const v1::SessionStarted& started() const { return started_; }
  // Sends the next step (index = steps sent since the start or the last
  // reset) and waits for its reply. An in-stream error (bad frame) comes
  // back as its status and the stream stays open (the step is not counted);
  // if the server finished the stream, its final status comes back and
  // finished() is true.
  absl::StatusOr<v1::StepResult> Step(const v1::StepFrames& frames);
  // Starts a new episode on the same stream.
  absl::Status Reset();
  // Sends any request and returns the server's reply (for tests and tools).
  absl::StatusOr<v1::ScoreResponse> Exchange(const v1::ScoreRequest& request);
  // Half-closes and returns the stream's final status (OK after a normal end).
  absl::Status Close();

  bool finished() const { return finished_; }
  int64_t next_step() const { return next_step_; }

 private:
  friend class RewardClient;
  ScoreStream() = default;
  absl::Status FinishNow();

  std::unique_ptr<grpc::ClientContext> context_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::ScoreRequest, v1::ScoreResponse>> stream_;
  v1::SessionStarted started_;
  absl::Status final_status_;
  bool finished_ = false;
  int64_t next_step_ = 0;
};

class RewardClient {
 public:
  // Creates the channel (MakeChannel; connects lazily).
  static std::unique_ptr<RewardClient> Connect(const std::string& address,
                                               ClientOptions options = {});
  // Waits until the channel is connected; DEADLINE_EXCEEDED otherwise.
  absl::Status WaitForReady(absl::Duration timeout);

  absl::StatusOr<v1::ListModelsResponse> ListModels();
  absl::StatusOr<v1::ModelStatus> GetModel(const std::string& name);
  absl::StatusOr<v1::ScoreEpisodeResponse> ScoreEpisode(const v1::ScoreEpisodeRequest& request);
  absl::StatusOr<v1::InferSubtaskResponse> InferSubtask(const v1::InferSubtaskRequest& request);

  // Opens a Score stream and sends `start`; returns once SessionStarted came
  // back, or the stream's final status (e.g. NOT_FOUND for an unknown model).
  absl::StatusOr<std::unique_ptr<ScoreStream>> OpenScoreStream(const v1::SessionStart& start);
  // Opens a stream without sending anything (tests of protocol errors).
  std::unique_ptr<ScoreStream> OpenRawScoreStream();

  const std::shared_ptr<grpc::Channel>& channel() const { return channel_; }

 private:
  RewardClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options);
  void SetDeadline(grpc::ClientContext* context, absl::Duration deadline) const;

  const ClientOptions options_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::RewardService::Stub> reward_;
  std::unique_ptr<v1::ModelService::Stub> models_;
};

}  // namespace reds

#endif  // REDS_CLIENT_REWARD_CLIENT_H_
