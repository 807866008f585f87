// A thin C++ client of the REDS reward server: a channel with deadlines on
// every call, the unary RPCs, and ScoreStream, a blocking wrapper of one
// Score stream (one episode session: start, step, reset, close).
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
#include "grpcpp/grpcpp.h"
#include "reds/v1/reward.grpc.pb.h"

namespace reds {

struct ClientOptions {
  absl::Duration deadline = absl::Seconds(30);         // each unary call
  absl::Duration stream_deadline = absl::Hours(24);    // a whole Score stream
  int max_message_bytes = 16 << 20;                    // send and receive
  // TLS: on when use_tls or root certificates are given (PEM text; empty
  // roots = the system's). A client certificate and key for mutual TLS.
  bool use_tls = false;
  std::string tls_root_certs;
  std::string tls_client_cert, tls_client_key;
  std::string tls_server_name;  // expected name in the server's certificate (override)
  // Sent as "authorization: Bearer <token>" on every call; empty = none.
  std::string access_token;
  // gRPC load-balancing policy over the addresses the target resolves to:
  // "" (pick_first) or "round_robin" (e.g. "ipv4:HOST:P1,HOST:P2" or a
  // dns:/// name with several addresses: sessions spread over replicas).
  std::string load_balancing;
  // LifecycleClient::WatchJob across a server restart: how long to wait for
  // the server to come back when the stream breaks (UNAVAILABLE, CANCELLED)
  // or the job ends interrupted by a shutdown (Job.interrupted), before
  // returning that; zero = return at once.
  absl::Duration job_reconnect = absl::Minutes(10);
};

// The channel the options describe (insecure, TLS or mutual TLS).
std::shared_ptr<grpc::Channel> MakeChannel(const std::string& address, const ClientOptions& options);
// The access token of a command-line tool: the contents of `token_file`, or
// $REDS_TOKEN when no file is given, trailing whitespace removed; "" for
// none. NOT_FOUND / PERMISSION_DENIED when the file cannot be read.
absl::StatusOr<std::string> LoadAccessToken(const std::string& token_file);

// Deadline and access token of one call.
void PrepareContext(grpc::ClientContext* context, const ClientOptions& options,
                    absl::Duration deadline);

// The absl status of a finished gRPC call.
absl::Status FromGrpcStatus(const grpc::Status& status);

// The status of an in-stream error: its code and message, and its
// retry_after_ms (when set) as the payload of proto/retry_after.h.
absl::Status FromStreamError(const v1::StreamError& error);

// grpc.health.v1 Check: OK when `service` ("" = the server) is SERVING,
// UNAVAILABLE("NOT_SERVING") when it is not, the call's status otherwise.
absl::Status CheckHealth(const std::shared_ptr<grpc::Channel>& channel, const ClientOptions& options,
                         const std::string& service = "");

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
