// What every gRPC handler of the server uses: ServiceCore (the gRPC-free
// core the handlers call into), the authorisation of a call, the drain rule
// and RunUnary, which runs a unary call's work on the worker pool and
// finishes it with its status, converted once (grpc_status.h).
//
// Thread safety: thread-safe; ServiceCore's members are constant after
// construction (what they point to is thread-safe).
#ifndef REDS_SERVER_RPC_CALL_H_
#define REDS_SERVER_RPC_CALL_H_

#include <atomic>
#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/clock.h"
#include "grpcpp/grpcpp.h"
#include "server/auth.h"
#include "server/episode_scoring.h"
#include "server/episode_upload.h"
#include "server/rpc/grpc_status.h"
#include "server/score_stream.h"
#include "server/server_metrics.h"
#include "server/session_manager.h"
#include "server/status_util.h"
#include "server/tenants.h"
#include "server/thread_pool.h"
#include "server/version_registry.h"

namespace reds {

struct ServiceCore {
  // Every tenant's models, datasets and jobs; a call reaches its caller's
  // tenant's space alone (AllowCall).
  TenantSpaces* tenants = nullptr;
  SessionManager* sessions = nullptr;
  ThreadPool* pool = nullptr;  // unary work and upload messages
  ServerMetrics* metrics = nullptr;
  // Access tokens; null = every call is allowed (loopback or --insecure),
  // as the default tenant.
  TokenAuthorizer* auth = nullptr;
  // The server's folders, which no answer names (status_util.h).
  ServerPaths paths;
  StreamContext stream;           // what every Score stream shares (registry: per tenant)
  EpisodeScoringOptions scoring;  // ScoreEpisode, InferSubtask
  EpisodeRules uploads;           // UploadEpisodes, a Relabel's inline episodes
};

// The caller of a call that needs `scope` (UNAUTHENTICATED / PERMISSION_DENIED
// with tokens; without tokens everyone is allowed and named by their peer
// address). The one place where calls are authorised.
absl::StatusOr<Caller> Authorize(const ServiceCore& core, const grpc::CallbackServerContext* context,
                                 Scope scope);

// What a call may work on: its caller and the caller's tenant's space.
struct CallScope {
  Caller caller;
  TenantSpace* space = nullptr;
};

// Authorize for `scope`, then UNAVAILABLE during a drain, then the space of
// the caller's tenant: the check every call but a running Score stream
// passes (docs/SERVER.md, "Graceful shutdown"). Counts the call in the
// tenant's metrics as `method`.
absl::StatusOr<CallScope> AllowCall(const ServiceCore& core,
                                    const grpc::CallbackServerContext* context, Scope scope,
                                    const char* method);

// Who makes a change, for the audit log: the token's caller name (or the
// peer address on a server without tokens).
std::string Who(const ServiceCore& core, const grpc::CallbackServerContext* context);

// FAILED_PRECONDITION on a server without --data_root.
absl::Status LifecycleEnabled(const TenantSpace& space);

// Whether the caller of `context` still waits (episode_scoring.h).
StillWanted StillWantedBy(const grpc::CallbackServerContext* context);

// Runs `work` (taking the caller's TenantSpace& and returning absl::Status)
// on the worker pool and finishes the unary reactor with its status,
// counted in the method's metrics. The call is allowed for `scope` first
// (AllowCall). During a drain every unary call gets UNAVAILABLE. Anything
// `work` throws becomes INTERNAL (GuardedCall).
template <typename Work>
grpc::ServerUnaryReactor* RunUnary(ServiceCore* core, grpc::CallbackServerContext* context,
                                   const char* method, Scope scope, Work work) {
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  core->metrics->requests->Get({method})->Increment();
  const int64_t start = absl::GetCurrentTimeNanos();
  auto finish = [core, reactor, method, start](const absl::Status& status) {
    if (!status.ok()) core->metrics->RecordError(method, status.code());
    core->metrics->latency->Get({method})->Observe(
        static_cast<double>(absl::GetCurrentTimeNanos() - start) * 1e-9);
    reactor->Finish(ToGrpcStatus(status));
  };
  absl::StatusOr<CallScope> call = AllowCall(*core, context, scope, method);
  if (!call.ok()) {
    finish(call.status());
    return reactor;
  }
  TenantSpace* space = call->space;
  absl::Status scheduled = core->pool->Schedule(
      [work, finish, space]() { finish(GuardedCall([&work, space]() { return work(*space); })); });
  if (!scheduled.ok()) finish(scheduled);
  return reactor;
}

}  // namespace reds

#endif  // REDS_SERVER_RPC_CALL_H_
