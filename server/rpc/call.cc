#include "server/rpc/call.h"

#include <chrono>

#include "model/status_macros.h"

namespace reds {

absl::StatusOr<Caller> Authorize(const ServiceCore& core, const grpc::CallbackServerContext* context,
                                 Scope scope) {
  if (core.auth == nullptr) return Caller{context->peer(), Scope::kAdmin, kDefaultTenant};
  const auto& metadata = context->client_metadata();
  auto it = metadata.find("authorization");
  const absl::string_view value =
      it == metadata.end() ? absl::string_view() : absl::string_view(it->second.data(), it->second.size());
  return core.auth->Authorize(value, scope);
}

absl::StatusOr<CallScope> AllowCall(const ServiceCore& core,
                                    const grpc::CallbackServerContext* context, Scope scope,
                                    const char* method) {
  ASSIGN_OR_RETURN(Caller caller, Authorize(core, context, scope));
  if (core.sessions->draining()) return absl::UnavailableError("server is shutting down");
  core.metrics->tenant_requests->Get({caller.tenant, method})->Increment();
  ASSIGN_OR_RETURN(TenantSpace * space, core.tenants->Get(caller.tenant));
  return CallScope{std::move(caller), space};
}

std::string Who(const ServiceCore& core, const grpc::CallbackServerContext* context) {
  absl::StatusOr<Caller> caller = Authorize(core, context, Scope::kAdmin);
  return caller.ok() ? caller->name : context->peer();
}

absl::Status LifecycleEnabled(const TenantSpace& space) {
  if (space.lifecycle == nullptr) {
    return absl::FailedPreconditionError("this server runs without --data_root: no datasets or jobs");
  }
  return absl::OkStatus();
}

StillWanted StillWantedBy(const grpc::CallbackServerContext* context) {
  return [context]() -> absl::Status {
    if (context->IsCancelled()) return absl::CancelledError("the call was cancelled");
    if (context->deadline() < std::chrono::system_clock::now()) {
      return absl::DeadlineExceededError("deadline exceeded before the work started");
    }
    return absl::OkStatus();
  };
}

}  // namespace reds
