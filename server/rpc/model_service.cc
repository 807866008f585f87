#include "server/rpc/model_service.h"

#include <string>

#include "model/status_macros.h"
#include "server/rpc/conversions.h"

namespace reds {
namespace {

// A read of the caller's tenant's registry, answered at once: `read` fills
// the response.
template <typename Read>
grpc::ServerUnaryReactor* ReadCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                   const char* method, Read read) {
  core->metrics->requests->Get({method})->Increment();
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  absl::StatusOr<CallScope> call = AllowCall(*core, context, Scope::kScore, method);
  absl::Status status = call.ok() ? read(*call->space->registry) : call.status();
  if (!status.ok()) core->metrics->RecordError(method, status.code());
  reactor->Finish(ToGrpcStatus(status));
  return reactor;
}

// One label or rollout change through the registry on the worker pool.
template <typename Change>
grpc::ServerUnaryReactor* ChangeCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                     const char* method, v1::ModelStatus* response,
                                     Change change) {
  const std::string who = Who(*core, context);
  return RunUnary(core, context, method, Scope::kAdmin,
                  [core, response, who, change](TenantSpace& space) -> absl::Status {
    ASSIGN_OR_RETURN(ModelInfo info, change(*space.registry, who));
    FillModelStatus(info, core->paths, response);
    return absl::OkStatus();
  });
}

}  // namespace

grpc::ServerUnaryReactor* ModelServiceImpl::ListModels(grpc::CallbackServerContext* context,
                                                       const v1::ListModelsRequest*,
                                                       v1::ListModelsResponse* response) {
  ServiceCore* core = core_;
  return ReadCall(core, context, "ListModels", [core, response](const VersionRegistry& registry) {
    for (const ModelInfo& info : registry.ListModels()) {
      FillModelStatus(info, core->paths, response->add_models());
    }
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* ModelServiceImpl::GetModel(grpc::CallbackServerContext* context,
                                                     const v1::GetModelRequest* request,
                                                     v1::ModelStatus* response) {
  ServiceCore* core = core_;
  return ReadCall(core, context, "GetModel",
                  [core, request, response](const VersionRegistry& registry) -> absl::Status {
    ASSIGN_OR_RETURN(ModelInfo info, registry.GetModel(request->name()));
    FillModelStatus(info, core->paths, response);
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* ModelAdminServiceImpl::SetLabel(grpc::CallbackServerContext* context,
                                                          const v1::SetLabelRequest* request,
                                                          v1::ModelStatus* response) {
  return ChangeCall(core_, context, "SetLabel", response,
                    [request](VersionRegistry& registry, const std::string& who) {
                      return registry.SetLabel(request->model(), request->label(),
                                               request->version(), who);
                    });
}

grpc::ServerUnaryReactor* ModelAdminServiceImpl::DeleteLabel(grpc::CallbackServerContext* context,
                                                             const v1::DeleteLabelRequest* request,
                                                             v1::ModelStatus* response) {
  return ChangeCall(core_, context, "DeleteLabel", response,
                    [request](VersionRegistry& registry, const std::string& who) {
                      return registry.DeleteLabel(request->model(), request->label(), who);
                    });
}

grpc::ServerUnaryReactor* ModelAdminServiceImpl::StartCanary(grpc::CallbackServerContext* context,
                                                             const v1::StartCanaryRequest* request,
                                                             v1::ModelStatus* response) {
  return ChangeCall(core_, context, "StartCanary", response,
                    [request](VersionRegistry& registry, const std::string& who) {
                      return registry.StartCanary(request->model(), request->version(),
                                                  request->share(), who);
                    });
}

grpc::ServerUnaryReactor* ModelAdminServiceImpl::Promote(grpc::CallbackServerContext* context,
                                                         const v1::PromoteRequest* request,
                                                         v1::ModelStatus* response) {
  return ChangeCall(core_, context, "Promote", response,
                    [request](VersionRegistry& registry, const std::string& who) {
                      return registry.Promote(request->model(), who);
                    });
}

grpc::ServerUnaryReactor* ModelAdminServiceImpl::Rollback(grpc::CallbackServerContext* context,
                                                          const v1::RollbackRequest* request,
                                                          v1::ModelStatus* response) {
  return ChangeCall(core_, context, "Rollback", response,
                    [request](VersionRegistry& registry, const std::string& who) {
                      return registry.Rollback(request->model(), request->label(), who);
                    });
}

}  // namespace reds
