// Status helpers of the server: the one place where absl::Status becomes
// grpc::Status (ToGrpcStatus), the scrubbing of the server's file paths from
// messages sent to clients, and the bound on a message's size. A client's
// own string quoted in a message (model/names.h QuotingError) is left as it
// was sent. Thread-safe (pure functions).
#ifndef REDS_SERVER_STATUS_UTIL_H_
#define REDS_SERVER_STATUS_UTIL_H_

#include <cstddef>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "grpcpp/support/status.h"

namespace reds {

// The longest message a client gets (status or in-stream error), in bytes:
// far below gRPC's default 8 KiB metadata limit even once percent-encoded, so
// every client can read it and keeps its connection.
inline constexpr size_t kMaxClientMessageBytes = 2048;

// Replaces every absolute path in `message` ("/a/b/c.json") by its last
// component ("c.json"), so no server-side path reaches a client. Text inside
// `keep` (byte ranges [begin, end), ascending: quoted client values) is
// copied unchanged.
std::string ScrubPaths(const std::string& message,
                       const std::vector<std::pair<size_t, size_t>>& keep = {});

// What a client is told of `status`: its message with the server's paths
// scrubbed (its quoted client values kept), cut to kMaxClientMessageBytes.
std::string ClientMessage(const absl::Status& status);

// The same code (absl and gRPC share the numbering) and ClientMessage.
grpc::Status ToGrpcStatus(const absl::Status& status);

// The absl code of a gRPC status code (for the client library and tests).
absl::StatusCode FromGrpcCode(grpc::StatusCode code);

}  // namespace reds

#endif  // REDS_SERVER_STATUS_UTIL_H_
