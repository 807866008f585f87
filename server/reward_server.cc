#include "server/reward_server.h"

#include <filesystem>
#include <system_error>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "grpcpp/ext/proto_server_reflection_plugin.h"
#include "grpcpp/grpcpp.h"
#include "grpcpp/health_check_service_interface.h"
#include "httplib.h"
#include "model/status_macros.h"
#include "server/metrics.h"
#include "server/model_servable.h"
#include "absl/strings/match.h"
#include "model/file_util.h"
#include "server/auth.h"
#include "server/dataset_store.h"
#include "server/job_manager.h"
#include "server/lifecycle.h"
#include "server/lifecycle_services.h"
#include "server/services.h"

namespace reds {
namespace {

absl::Status SplitHostPort(const std::string& address, std::string* host, int* port) {
  const size_t colon = address.rfind(':');
  if (colon == std::string::npos ||
      !absl::SimpleAtoi(address.substr(colon + 1), port) || *port < 0 || *port > 65535) {
    return absl::InvalidArgumentError(absl::StrCat("address '", address, "' is not host:port"));
  }
  *host = address.substr(0, colon);
  if (host->size() >= 2 && host->front() == '[' && host->back() == ']') {
    *host = host->substr(1, host->size() - 2);
  }
  return absl::OkStatus();
}

// A folder flag as an absolute, normalised path ("" stays ""): every path
// the server builds from it, and so every message naming one, is then
// absolute, which is what the status conversion scrubs (status_util.h).
std::string AbsoluteFolder(const std::string& dir) {
  if (dir.empty()) return dir;
  std::error_code ec;
  const std::filesystem::path absolute = std::filesystem::absolute(dir, ec);
  if (ec) return dir;
  std::string out = absolute.lexically_normal().string();
  while (out.size() > 1 && out.back() == '/') out.pop_back();
  return out;
}

const char* const kServices[] = {"",
                                 "reds.v1.RewardService",
                                 "reds.v1.ModelService",
                                 "reds.v1.ModelAdminService",
                                 "reds.v1.DatasetService",
                                 "reds.v1.JobService"};

}  // namespace

struct RewardServer::Impl {
  ServerOptions options;
  MetricsRegistry metrics_registry;
  std::unique_ptr<ServerMetrics> metrics;
  std::unique_ptr<VersionRegistry> registry;
  std::unique_ptr<SessionManager> sessions;
  std::unique_ptr<ThreadPool> pool;
  std::unique_ptr<StepBatcher> batcher;
  ServiceCore core;
  std::unique_ptr<RewardServiceImpl> reward_service;
  std::unique_ptr<ModelServiceImpl> model_service;
  std::unique_ptr<TokenAuthorizer> auth;
  std::unique_ptr<DatasetStore> datasets;
  std::unique_ptr<JobManager> jobs;
  std::unique_ptr<Lifecycle> lifecycle;
  std::unique_ptr<ModelAdminServiceImpl> admin_service;
  std::unique_ptr<DatasetServiceImpl> dataset_service;
  std::unique_ptr<JobServiceImpl> job_service;
  std::unique_ptr<grpc::Server> server;
  int port = 0;
  std::unique_ptr<httplib::Server> http;
  std::thread http_thread;
  int metrics_port = 0;

  absl::Mutex mu;
  bool shutdown_started ABSL_GUARDED_BY(mu) = false;
  bool stopped ABSL_GUARDED_BY(mu) = false;
};

RewardServer::RewardServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

RewardServer::~RewardServer() { Shutdown(absl::ZeroDuration()); }

absl::StatusOr<std::unique_ptr<RewardServer>> RewardServer::Start(
    ServerOptions options, std::unique_ptr<ServableLoader> loader) {
  if (options.batcher.max_batch_size < 1) {
    return absl::InvalidArgumentError("max_batch_size must be >= 1");
  }
  if (options.step_timeout <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("step_timeout must be > 0");
  }
  if (options.sessions.max_sessions < 1) {
    return absl::InvalidArgumentError("max_sessions must be >= 1");
  }
  if (options.limits.max_instructions < 1 || options.limits.max_instruction_bytes < 1 ||
      options.limits.max_episodes < 1 || options.limits.max_unary_steps < 1) {
    return absl::InvalidArgumentError(
        "max_instructions, max_instruction_bytes, max_episodes and max_unary_steps must be >= 1");
  }
  std::string grpc_host;
  int grpc_port = 0;
  RETURN_IF_ERROR(SplitHostPort(options.address, &grpc_host, &grpc_port));
  if (!options.model_loading.weight_precision.empty() &&
      options.model_loading.weight_precision != "fp32" &&
      options.model_loading.weight_precision != "bf16") {
    return absl::InvalidArgumentError("weight_precision must be fp32 or bf16 (or empty)");
  }
  options.registry.root = AbsoluteFolder(options.registry.root);
  options.data_root = AbsoluteFolder(options.data_root);
  options.encoder_dir = AbsoluteFolder(options.encoder_dir);
  options.feature_cache_dir = AbsoluteFolder(options.feature_cache_dir);
  if (loader == nullptr) loader = std::make_unique<RewardModelLoader>(options.model_loading);
  const bool loopback = grpc_host == "127.0.0.1" || grpc_host == "localhost" || grpc_host == "::1" ||
                        absl::StartsWith(grpc_host, "127.");
  if (!loopback && options.tokens_file.empty() && !options.insecure) {
    return absl::InvalidArgumentError(absl::StrCat(
        "refusing to listen on ", options.address,
        " without access tokens: give --tokens FILE (and TLS), or --insecure on a trusted network"));
  }
  if (options.tls_cert_file.empty() != options.tls_key_file.empty()) {
    return absl::InvalidArgumentError("TLS needs both --tls_cert and --tls_key");
  }
  if (!options.tls_client_ca_file.empty() && options.tls_cert_file.empty()) {
    return absl::InvalidArgumentError("--tls_client_ca needs --tls_cert and --tls_key");
  }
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

  auto impl = std::make_unique<Impl>();
  impl->options = options;
  impl->metrics = std::make_unique<ServerMetrics>(&impl->metrics_registry);
  if (!options.tokens_file.empty()) {
    ASSIGN_OR_RETURN(impl->auth, TokenAuthorizer::FromFile(options.tokens_file));
    impl->core.auth = impl->auth.get();
  }
  ASSIGN_OR_RETURN(impl->registry, VersionRegistry::Create(options.registry, std::move(loader)));
  RETURN_IF_ERROR(impl->registry->Start());
  impl->sessions = std::make_unique<SessionManager>(options.sessions);
  impl->pool = std::make_unique<ThreadPool>(options.unary_threads, options.max_unary_queue);
  Impl* raw = impl.get();
  impl->batcher = std::make_unique<StepBatcher>(
      options.batcher,
      [raw](std::vector<std::unique_ptr<BatchItem>>& batch) { raw->core.RunBatch(batch); },
      [raw](std::unique_ptr<BatchItem> item, int64_t now_ns) {
        raw->core.ExpireStep(std::move(item), now_ns);
      });
  impl->core.paths = ServerPaths({options.registry.root, options.data_root, options.encoder_dir,
                                  options.feature_cache_dir});
  impl->core.options.max_frame_bytes = options.max_frame_bytes;
  impl->core.options.limits = options.limits;
  impl->core.options.default_episode_batch = options.default_episode_batch;
  impl->core.options.score_threads = options.score_threads;
  impl->core.options.step_timeout = options.step_timeout;
  impl->core.registry = impl->registry.get();
  impl->core.batcher = impl->batcher.get();
  impl->core.sessions = impl->sessions.get();
  impl->core.pool = impl->pool.get();
  impl->core.metrics = impl->metrics.get();
  impl->metrics_registry.AddCollector([raw]() {
    for (const ModelInfo& model : raw->registry->ListModels()) {
      int counts[4] = {0, 0, 0, 0};
      for (const VersionInfo& v : model.versions) ++counts[static_cast<int>(v.state)];
      for (int s = 0; s < 4; ++s) {
        raw->metrics->versions->Get({model.name, VersionStateName(static_cast<VersionState>(s))})
            ->Set(counts[s]);
      }
    }
  });

  if (!options.data_root.empty()) {
    if (options.train_checkpoint_every < 0) {
      return absl::InvalidArgumentError("train_checkpoint_every must be >= 0");
    }
    ASSIGN_OR_RETURN(impl->datasets, DatasetStore::Open(options.data_root));
    JobManagerOptions job_options;
    job_options.dir = options.data_root + "/.jobs";
    job_options.max_jobs = options.max_jobs;
    job_options.max_queued = options.max_queued_jobs;
    job_options.nice = options.job_nice;
    ASSIGN_OR_RETURN(impl->jobs, JobManager::Create(job_options));
    LifecycleOptions lifecycle_options;
    lifecycle_options.repository = options.registry.root;
    lifecycle_options.train_threads = options.train_threads;
    lifecycle_options.encoder_dir = options.encoder_dir;
    lifecycle_options.feature_cache_dir = options.feature_cache_dir;
    lifecycle_options.checkpoint_dir = job_options.dir + "/checkpoints";
    lifecycle_options.checkpoint_every = options.train_checkpoint_every;
    impl->lifecycle = std::make_unique<Lifecycle>(lifecycle_options, impl->registry.get(),
                                                  impl->datasets.get(), impl->jobs.get());
    impl->lifecycle->CleanUpStaging();
    impl->lifecycle->ResumeInterruptedJobs();
    impl->core.datasets = impl->datasets.get();
    impl->core.jobs = impl->jobs.get();
    impl->core.lifecycle = impl->lifecycle.get();
  }
  impl->admin_service = std::make_unique<ModelAdminServiceImpl>(&impl->core);
  impl->dataset_service = std::make_unique<DatasetServiceImpl>(&impl->core);
  impl->job_service = std::make_unique<JobServiceImpl>(&impl->core);
  impl->reward_service = std::make_unique<RewardServiceImpl>(&impl->core);
  impl->model_service = std::make_unique<ModelServiceImpl>(&impl->core);
  grpc::EnableDefaultHealthCheckService(true);
  if (options.reflection) grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(options.address, credentials, &impl->port);
  builder.SetMaxReceiveMessageSize(static_cast<int>(options.max_message_bytes));
  builder.SetMaxSendMessageSize(static_cast<int>(options.max_message_bytes));
  builder.RegisterService(impl->reward_service.get());
  builder.RegisterService(impl->model_service.get());
  builder.RegisterService(impl->admin_service.get());
  builder.RegisterService(impl->dataset_service.get());
  builder.RegisterService(impl->job_service.get());
  impl->server = builder.BuildAndStart();
  if (impl->server == nullptr || impl->port == 0) {
    return absl::UnavailableError(absl::StrCat("cannot listen on ", options.address));
  }
  for (const char* service : kServices) {
    impl->server->GetHealthCheckService()->SetServingStatus(service, true);
  }

  if (!options.metrics_address.empty()) {
    std::string host;
    int port = 0;
    RETURN_IF_ERROR(SplitHostPort(options.metrics_address, &host, &port));
    impl->http = std::make_unique<httplib::Server>();
    impl->http->Get("/metrics", [raw](const httplib::Request&, httplib::Response& res) {
      res.set_content(raw->metrics_registry.Render(), "text/plain; version=0.0.4; charset=utf-8");
    });
    impl->http->Get("/healthz", [raw](const httplib::Request&, httplib::Response& res) {
      const bool draining = raw->sessions->draining();
      res.status = draining ? 503 : 200;
      res.set_content(draining ? "draining\n" : "ok\n", "text/plain");
    });
    if (port == 0) {
      impl->metrics_port = impl->http->bind_to_any_port(host);
    } else {
      impl->metrics_port = impl->http->bind_to_port(host, port) ? port : -1;
    }
    if (impl->metrics_port <= 0) {
      impl->server->Shutdown();
      return absl::UnavailableError(
          absl::StrCat("cannot listen on metrics address ", options.metrics_address));
    }
    impl->http_thread = std::thread([raw] { raw->http->listen_after_bind(); });
  }
  LOG(INFO) << "reds-server listening on " << grpc_host << ":" << impl->port
            << (impl->metrics_port > 0 ? absl::StrCat(", metrics on port ", impl->metrics_port)
                                       : std::string());
  return std::unique_ptr<RewardServer>(new RewardServer(std::move(impl)));
}

int RewardServer::port() const { return impl_->port; }
int RewardServer::metrics_port() const { return std::max(0, impl_->metrics_port); }
VersionRegistry& RewardServer::registry() { return *impl_->registry; }
MetricsRegistry& RewardServer::metrics() { return impl_->metrics_registry; }
SessionManager& RewardServer::sessions() { return *impl_->sessions; }

void RewardServer::Shutdown() { Shutdown(impl_->options.grace_period); }

void RewardServer::Shutdown(absl::Duration grace) {
  {
    absl::MutexLock lock(&impl_->mu);
    if (impl_->shutdown_started) {
      impl_->mu.Await(absl::Condition(&impl_->stopped));
      return;
    }
    impl_->shutdown_started = true;
  }
  LOG(INFO) << "draining: " << impl_->sessions->size() << " open sessions, grace "
            << absl::FormatDuration(grace);
  for (const char* service : kServices) {
    impl_->server->GetHealthCheckService()->SetServingStatus(service, false);
  }
  impl_->sessions->StartDraining();
  if (!impl_->sessions->WaitUntilEmpty(grace)) {
    LOG(INFO) << "grace period over: ending " << impl_->sessions->size() << " sessions";
    impl_->sessions->EndAll(absl::UnavailableError("server shutting down: grace period over"));
  }
  // Running jobs are cancelled (they end FAILED "server shut down",
  // interrupted; nothing partial is published) before the registry they
  // publish into stops, and before gRPC ends the calls still open: a
  // WatchJob writes that final state and finishes OK.
  if (impl_->jobs != nullptr) impl_->jobs->Stop();
  impl_->server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
  impl_->server->Wait();
  impl_->batcher->Stop();
  impl_->pool->Stop();
  impl_->registry->Stop();
  if (impl_->http != nullptr) {
    impl_->http->stop();
    if (impl_->http_thread.joinable()) impl_->http_thread.join();
  }
  absl::MutexLock lock(&impl_->mu);
  impl_->stopped = true;
}

void RewardServer::Wait() {
  absl::MutexLock lock(&impl_->mu);
  impl_->mu.Await(absl::Condition(&impl_->stopped));
}

}  // namespace reds
