// reds.v1.ModelService (ListModels, GetModel) and reds.v1.ModelAdminService
// (labels, canary rollouts) over gRPC, on the version registry
// (version_registry.h). Reads answer on the gRPC thread (they only copy the
// registry's state); changes run on the worker pool.
//
// Thread safety: thread-safe.
#ifndef REDS_SERVER_RPC_MODEL_SERVICE_H_
#define REDS_SERVER_RPC_MODEL_SERVICE_H_

#include "reds/v1/reward.grpc.pb.h"
#include "server/rpc/call.h"

namespace reds {

class ModelServiceImpl final : public v1::ModelService::CallbackService {
 public:
  explicit ModelServiceImpl(ServiceCore* core) : core_(core) {}
  grpc::ServerUnaryReactor* ListModels(grpc::CallbackServerContext* context,
                                       const v1::ListModelsRequest* request,
                                       v1::ListModelsResponse* response) override;
  grpc::ServerUnaryReactor* GetModel(grpc::CallbackServerContext* context,
                                     const v1::GetModelRequest* request,
                                     v1::ModelStatus* response) override;

 private:
  ServiceCore* const core_;
};

class ModelAdminServiceImpl final : public v1::ModelAdminService::CallbackService {
 public:
  explicit ModelAdminServiceImpl(ServiceCore* core) : core_(core) {}
  grpc::ServerUnaryReactor* SetLabel(grpc::CallbackServerContext* context,
                                     const v1::SetLabelRequest* request,
                                     v1::ModelStatus* response) override;
  grpc::ServerUnaryReactor* DeleteLabel(grpc::CallbackServerContext* context,
                                        const v1::DeleteLabelRequest* request,
                                        v1::ModelStatus* response) override;
  grpc::ServerUnaryReactor* StartCanary(grpc::CallbackServerContext* context,
                                        const v1::StartCanaryRequest* request,
                                        v1::ModelStatus* response) override;
  grpc::ServerUnaryReactor* Promote(grpc::CallbackServerContext* context,
                                    const v1::PromoteRequest* request,
                                    v1::ModelStatus* response) override;
  grpc::ServerUnaryReactor* Rollback(grpc::CallbackServerContext* context,
                                     const v1::RollbackRequest* request,
                                     v1::ModelStatus* response) override;

 private:
  ServiceCore* const core_;
};

}  // namespace reds

#endif  // REDS_SERVER_RPC_MODEL_SERVICE_H_
