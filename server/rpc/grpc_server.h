// The gRPC side of reds-server: the listening port with its transport
// security (insecure, TLS, or mutual TLS), the reds.v1 services on a
// ServiceCore, grpc.health.v1.Health (the server and every reds.v1
// service), server reflection, and the message size limits.
//
// Thread safety: thread-safe after Start.
#ifndef REDS_SERVER_RPC_GRPC_SERVER_H_
#define REDS_SERVER_RPC_GRPC_SERVER_H_

#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "grpcpp/grpcpp.h"
#include "server/rpc/call.h"
#include "server/rpc/lifecycle_services.h"
#include "server/rpc/model_service.h"
#include "server/rpc/reward_service.h"
#include "server/tls_files.h"

namespace reds {

struct GrpcServerOptions {
  std::string address;                   // host:port; port 0 = pick one
  int64_t max_message_bytes = 16 << 20;  // receive and send limit
  bool reflection = true;
  // TLS when both are given (PEM files); with a client CA, clients must
  // present a certificate it signed (mTLS). The files are checked at
  // Create and then every `tls_reload_interval`: a changed set that checks
  // is served to new connections (server/tls_files.h), one that does not is
  // logged and the previous one stays.
  std::string tls_cert_file, tls_key_file, tls_client_ca_file;
  absl::Duration tls_reload_interval = absl::Seconds(10);
};

class GrpcServer {
 public:
  // Reads and checks the TLS files (ReadTlsMaterial's errors: NOT_FOUND,
  // INVALID_ARGUMENT, ...); listens nowhere yet.
  static absl::StatusOr<std::unique_ptr<GrpcServer>> Create(const GrpcServerOptions& options);

  // Registers the services on `core` (which must outlive the server) and
  // listens, every service SERVING. UNAVAILABLE if the address cannot be
  // bound.
  absl::Status Start(ServiceCore* core);
  int port() const { return port_; }
  // The TLS files' watcher (nullptr without TLS).
  TlsFileWatcher* tls_watcher() const { return tls_watcher_.get(); }

  // The health of the server ("") and of every reds.v1 service.
  void SetServing(bool serving);
  // Stops listening; calls still open after `grace` are cancelled. Blocks
  // until every call is done.
  void Shutdown(absl::Duration grace);

 private:
  GrpcServer(GrpcServerOptions options, std::unique_ptr<TlsFileWatcher> tls_watcher,
             std::shared_ptr<grpc::ServerCredentials> credentials)
      : options_(std::move(options)), tls_watcher_(std::move(tls_watcher)), credentials_(std::move(credentials)) {}

  const GrpcServerOptions options_;
  // Before the credentials and the server, which read its files: it goes last.
  const std::unique_ptr<TlsFileWatcher> tls_watcher_;
  const std::shared_ptr<grpc::ServerCredentials> credentials_;
  std::unique_ptr<RewardServiceImpl> reward_service_;
  std::unique_ptr<ModelServiceImpl> model_service_;
  std::unique_ptr<ModelAdminServiceImpl> admin_service_;
  std::unique_ptr<DatasetServiceImpl> dataset_service_;
  std::unique_ptr<JobServiceImpl> job_service_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
};

}  // namespace reds

#endif  // REDS_SERVER_RPC_GRPC_SERVER_H_
