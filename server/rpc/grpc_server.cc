#include "server/rpc/grpc_server.h"

#include <chrono>

#include "absl/strings/str_cat.h"
#include "grpcpp/ext/proto_server_reflection_plugin.h"
#include "grpcpp/health_check_service_interface.h"
#include "model/file_util.h"
#include "model/status_macros.h"

namespace reds {
namespace {

const char* const kServices[] = {"",
                                 "reds.v1.RewardService",
                                 "reds.v1.ModelService",
                                 "reds.v1.ModelAdminService",
                                 "reds.v1.DatasetService",
                                 "reds.v1.JobService"};

}  // namespace

absl::StatusOr<std::unique_ptr<GrpcServer>> GrpcServer::Create(const GrpcServerOptions& options) {
  std::shared_ptr<grpc::ServerCredentials> credentials = grpc::InsecureServerCredentials();
  if (!options.tls_cert_file.empty()) {
    grpc::SslServerCredentialsOptions ssl(
        options.tls_client_ca_file.empty()
            ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
            : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
    grpc::SslServerCredentialsOptions::PemKeyCertPair pair;
    ASSIGN_OR_RETURN(pair.cert_chain, ReadFile(options.tls_cert_file));
    ASSIGN_OR_RETURN(pair.private_key, ReadFile(options.tls_key_file));
    ssl.pem_key_cert_pairs.push_back(std::move(pair));
    if (!options.tls_client_ca_file.empty()) {
      ASSIGN_OR_RETURN(ssl.pem_root_certs, ReadFile(options.tls_client_ca_file));
    }
    credentials = grpc::SslServerCredentials(ssl);
  }
  return std::unique_ptr<GrpcServer>(new GrpcServer(options, std::move(credentials)));
}

absl::Status GrpcServer::Start(ServiceCore* core) {
  reward_service_ = std::make_unique<RewardServiceImpl>(core);
  model_service_ = std::make_unique<ModelServiceImpl>(core);
  admin_service_ = std::make_unique<ModelAdminServiceImpl>(core);
  dataset_service_ = std::make_unique<DatasetServiceImpl>(core);
  job_service_ = std::make_unique<JobServiceImpl>(core);
  grpc::EnableDefaultHealthCheckService(true);
  if (options_.reflection) grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(options_.address, credentials_, &port_);
  builder.SetMaxReceiveMessageSize(static_cast<int>(options_.max_message_bytes));
  builder.SetMaxSendMessageSize(static_cast<int>(options_.max_message_bytes));
  builder.RegisterService(reward_service_.get());
  builder.RegisterService(model_service_.get());
  builder.RegisterService(admin_service_.get());
  builder.RegisterService(dataset_service_.get());
  builder.RegisterService(job_service_.get());
  server_ = builder.BuildAndStart();
  if (server_ == nullptr || port_ == 0) {
    return absl::UnavailableError(absl::StrCat("cannot listen on ", options_.address));
  }
  SetServing(true);
  return absl::OkStatus();
}

void GrpcServer::SetServing(bool serving) {
  if (server_ == nullptr) return;
  for (const char* service : kServices) {
    server_->GetHealthCheckService()->SetServingStatus(service, serving);
  }
}

void GrpcServer::Shutdown(absl::Duration grace) {
  if (server_ == nullptr) return;
  server_->Shutdown(std::chrono::system_clock::now() +
                    std::chrono::nanoseconds(absl::ToInt64Nanoseconds(grace)));
  server_->Wait();
}

}  // namespace reds
