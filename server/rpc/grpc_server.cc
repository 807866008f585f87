#include "server/rpc/grpc_server.h"

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "grpcpp/ext/proto_server_reflection_plugin.h"
#include "grpcpp/health_check_service_interface.h"
#include "grpcpp/security/server_credentials.h"
#include "grpcpp/security/tls_certificate_provider.h"
#include "grpcpp/security/tls_credentials_options.h"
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
  std::unique_ptr<TlsFileWatcher> watcher;
  if (!options.tls_cert_file.empty()) {
    // gRPC's file watcher reads the watcher's checked copy, never the
    // operator's files: a broken new file cannot reach the handshake.
    ASSIGN_OR_RETURN(watcher, TlsFileWatcher::Start({options.tls_cert_file, options.tls_key_file,
                                                     options.tls_client_ca_file},
                                                    options.tls_reload_interval));
    const auto refresh_s = static_cast<unsigned int>(
        std::max<int64_t>(1, absl::ToInt64Seconds(options.tls_reload_interval)));
    auto provider = std::make_shared<grpc::experimental::FileWatcherCertificateProvider>(
        watcher->private_key_file(), watcher->cert_chain_file(), watcher->client_ca_file(), refresh_s);
    grpc::experimental::TlsServerCredentialsOptions tls(provider);
    tls.watch_identity_key_cert_pairs();
    if (options.tls_client_ca_file.empty()) {
      tls.set_cert_request_type(GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE);
    } else {
      tls.watch_root_certs();
      tls.set_cert_request_type(GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
    }
    credentials = grpc::experimental::TlsServerCredentials(tls);
  }
  return std::unique_ptr<GrpcServer>(new GrpcServer(options, std::move(watcher), std::move(credentials)));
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
