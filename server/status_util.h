// Status helpers of the server: the one place where absl::Status becomes
// grpc::Status (ToGrpcStatus), and the scrubbing of file paths from messages
// sent to clients. Thread-safe (pure functions).
#ifndef REDS_SERVER_STATUS_UTIL_H_
#define REDS_SERVER_STATUS_UTIL_H_

#include <string>

#include "absl/status/status.h"
#include "grpcpp/support/status.h"

namespace reds {

// Replaces every absolute path in `message` ("/a/b/c.json") by its last
// component ("c.json"), so no server-side path reaches a client.
std::string ScrubPaths(const std::string& message);

// The same code (absl and gRPC share the numbering) and the scrubbed message.
grpc::Status ToGrpcStatus(const absl::Status& status);

// The absl code of a gRPC status code (for the client library and tests).
absl::StatusCode FromGrpcCode(grpc::StatusCode code);

}  // namespace reds

#endif  // REDS_SERVER_STATUS_UTIL_H_
