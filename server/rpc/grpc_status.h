// The one place where absl::Status becomes grpc::Status: the same code (absl
// and gRPC share the numbering) and the message a client may see
// (ClientMessage, server/status_util.h: no server path, bounded size).
// Thread-safe (pure functions).
#ifndef REDS_SERVER_RPC_GRPC_STATUS_H_
#define REDS_SERVER_RPC_GRPC_STATUS_H_

#include "absl/status/status.h"
#include "grpcpp/support/status.h"

namespace reds {

grpc::Status ToGrpcStatus(const absl::Status& status);

// The absl code of a gRPC status code (for tests).
absl::StatusCode FromGrpcCode(grpc::StatusCode code);

}  // namespace reds

#endif  // REDS_SERVER_RPC_GRPC_STATUS_H_
