// The gRPC connection of the C++ clients (see channel.h).
#include "client/channel.h"

#include <cctype>
#include <condition_variable>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <mutex>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "grpcpp/generic/generic_stub.h"
#include "proto/retry_after.h"

namespace reds {

absl::Status FromGrpcStatus(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(static_cast<int>(status.error_code())),
                      status.error_message());
}

absl::Status FromStreamError(const v1::StreamError& error) {
  return WithRetryAfter(absl::Status(static_cast<absl::StatusCode>(error.code()), error.message()),
                        absl::Milliseconds(error.retry_after_ms()));
}

std::shared_ptr<grpc::Channel> MakeChannel(const std::string& address, const ClientOptions& options) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(options.max_message_bytes);
  args.SetMaxSendMessageSize(options.max_message_bytes);
  std::shared_ptr<grpc::ChannelCredentials> credentials = grpc::InsecureChannelCredentials();
  if (options.use_tls || !options.tls_root_certs.empty()) {
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = options.tls_root_certs;
    ssl.pem_cert_chain = options.tls_client_cert;
    ssl.pem_private_key = options.tls_client_key;
    credentials = grpc::SslCredentials(ssl);
    if (!options.tls_server_name.empty()) {
      args.SetSslTargetNameOverride(options.tls_server_name);
    }
  }
  if (!options.load_balancing.empty()) args.SetLoadBalancingPolicyName(options.load_balancing);
  // Come back quickly after a restart (gRPC's default backoff starts at 1 s
  // and grows to 120 s): a refused connection is tried again after 100 ms,
  // then up to 2 s apart. GRPC_ARG_MIN_RECONNECT_BACKOFF_MS is not part of
  // that wait: gRPC's core takes it as the deadline of one connection
  // attempt, handshake included (its MIN_CONNECT_TIMEOUT), so it keeps
  // gRPC's 20 s. At 100 ms, a server whose handshake took longer (TLS, a far
  // link, a loaded machine) could not be reached at all
  // (session_client_test ASlowHandshakeStillConnects).
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 100);
  args.SetInt(GRPC_ARG_MIN_RECONNECT_BACKOFF_MS, 20000);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 2000);
  return grpc::CreateCustomChannel(address, credentials, args);
}

absl::Status CheckHealth(const std::shared_ptr<grpc::Channel>& channel, const ClientOptions& options,
                         const std::string& service) {
  // HealthCheckRequest{service = 1} and HealthCheckResponse{status = 1} by
  // hand: two fields do not justify generating grpc/health/v1/health.proto.
  std::string request_bytes;
  if (!service.empty()) {
    if (service.size() > 127) return absl::InvalidArgumentError("service name too long");
    request_bytes.push_back(0x0a);
    request_bytes.push_back(static_cast<char>(service.size()));
    request_bytes += service;
  }
  grpc::Slice slice(request_bytes);
  grpc::ByteBuffer request(&slice, 1), response;
  grpc::ClientContext context;
  PrepareContext(&context, options, options.deadline);
  grpc::GenericStub stub(channel);
  std::mutex mu;
  std::condition_variable cv;
  bool done = false;
  grpc::Status status;
  stub.UnaryCall(&context, "/grpc.health.v1.Health/Check", grpc::StubOptions(), &request,
                 &response, [&](grpc::Status s) {
                   std::lock_guard<std::mutex> lock(mu);
                   status = std::move(s);
                   done = true;
                   cv.notify_all();
                 });
  {
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [&] { return done; });
  }
  if (!status.ok()) return FromGrpcStatus(status);
  std::vector<grpc::Slice> slices;
  if (!response.Dump(&slices).ok()) return absl::InternalError("unreadable health response");
  std::string bytes;
  for (const grpc::Slice& s : slices) bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  // status: 1 SERVING, 2 NOT_SERVING, 3 SERVICE_UNKNOWN; absent = 0 UNKNOWN.
  const int value = bytes.size() >= 2 && bytes[0] == 0x08 ? bytes[1] : 0;
  if (value == 1) return absl::OkStatus();
  return absl::UnavailableError(value == 2 ? "NOT_SERVING" : absl::StrCat("health status ", value));
}

absl::StatusOr<std::string> LoadAccessToken(const std::string& token_file) {
  std::string token;
  if (!token_file.empty()) {
    std::ifstream in(token_file, std::ios::binary);
    if (!in) return absl::NotFoundError(absl::StrCat("cannot read the token file ", token_file));
    token.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  } else if (const char* env = std::getenv("REDS_TOKEN"); env != nullptr) {
    token = env;
  }
  while (!token.empty() && std::isspace(static_cast<unsigned char>(token.back()))) token.pop_back();
  return token;
}

void PrepareContext(grpc::ClientContext* context, const ClientOptions& options,
                    absl::Duration deadline) {
  context->set_deadline(absl::ToChronoTime(absl::Now() + deadline));
  if (!options.access_token.empty()) {
    context->AddMetadata("authorization", "Bearer " + options.access_token);
  }
}

}  // namespace reds
