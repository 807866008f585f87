// The gRPC connection of the project's C++ clients: channel options, the
// channel (insecure, TLS or mutual TLS; load balancing over replicas), the
// deadline and access token of every call, and status conversion. Shared by
// the public client library (reds/client.h), the lifecycle client
// (lifecycle_client.h) and the project's own tools. Installed with the
// proto-level lifecycle client (#include "client/channel.h").
//
// Thread safety: free functions without shared state; a channel is
// thread-safe.
#ifndef REDS_CLIENT_CHANNEL_H_
#define REDS_CLIENT_CHANNEL_H_

#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "grpcpp/grpcpp.h"
#include "reds/client.h"
#include "reds/v1/reward.pb.h"

namespace reds {

// The connection fields (TLS, access token, load balancing, message size:
// reds::client::ConnectionOptions, shared with the public library's
// Options) and the deadlines of the proto-level clients.
struct ClientOptions : client::ConnectionOptions {
  absl::Duration deadline = absl::Seconds(30);         // each unary call
  absl::Duration stream_deadline = absl::Hours(24);    // a whole Score stream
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

}  // namespace reds

#endif  // REDS_CLIENT_CHANNEL_H_
