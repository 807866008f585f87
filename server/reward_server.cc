#include "server/reward_server.h"

#include <algorithm>
#include <filesystem>
#include <system_error>
#include <thread>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "httplib.h"
#include "model/status_macros.h"
#include "server/auth.h"
#include "server/dataset_store.h"
#include "server/job_manager.h"
#include "server/lifecycle.h"
#include "server/metrics.h"
#include "server/model_servable.h"
#include "server/rpc/call.h"
#include "server/rpc/grpc_server.h"
#include "server/server_metrics.h"
#include "server/stream_scorer.h"
#include "server/thread_pool.h"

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

}  // namespace

struct RewardServer::Impl {
  ServerOptions options;
  MetricsRegistry metrics_registry;
  std::unique_ptr<ServerMetrics> metrics;
  std::unique_ptr<TokenAuthorizer> auth;
  std::unique_ptr<TenantSpaces> tenants;   // every tenant's registry, datasets and jobs
  std::unique_ptr<SessionManager> sessions;
  std::unique_ptr<ThreadPool> pool;        // unary calls, upload messages
  std::unique_ptr<ThreadPool> start_pool;  // Score stream starts and candidates
  std::unique_ptr<StreamScorer> scorer;    // Score stream steps (the batcher)
  ServiceCore core;                        // what the gRPC services call
  std::unique_ptr<GrpcServer> grpc;        // last of the serving parts: uses all above
  std::unique_ptr<httplib::Server> http;
  std::thread http_thread;
  int metrics_port = 0;

  absl::Mutex mu;
  bool shutdown_started ABSL_GUARDED_BY(mu) = false;
  bool stopped ABSL_GUARDED_BY(mu) = false;
};

namespace {

// The checks of Start that need nothing but the options, in the order
// Start has always made them; `grpc_host` is the address's host.
absl::Status CheckOptions(const ServerOptions& options, std::string* grpc_host) {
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
      options.limits.max_episodes < 1 || options.limits.max_unary_steps < 1 ||
      options.limits.max_candidates < 1) {
    return absl::InvalidArgumentError(
        "max_instructions, max_instruction_bytes, max_episodes, max_unary_steps and "
        "max_candidates must be >= 1");
  }
  int grpc_port = 0;
  RETURN_IF_ERROR(SplitHostPort(options.address, grpc_host, &grpc_port));
  if (!options.model_loading.weight_precision.empty() &&
      options.model_loading.weight_precision != "fp32" &&
      options.model_loading.weight_precision != "bf16") {
    return absl::InvalidArgumentError("weight_precision must be fp32 or bf16 (or empty)");
  }
  const std::string& host = *grpc_host;
  const bool loopback = host == "127.0.0.1" || host == "localhost" || host == "::1" ||
                        absl::StartsWith(host, "127.");
  if (!loopback && options.tokens_file.empty() && !options.insecure) {
    return absl::InvalidArgumentError(absl::StrCat(
        "refusing to listen on ", options.address,
        " without access tokens: give --tokens FILE (and TLS), or --insecure on a trusted network"));
  }
  if (options.tls_cert_file.empty() != options.tls_key_file.empty()) {
    return absl::InvalidArgumentError("TLS needs both --tls_cert and --tls_key");
  }
  if (options.tls_reload_interval < absl::Seconds(1)) {
    return absl::InvalidArgumentError("--tls_reload_seconds must be >= 1");
  }
  if (!options.tls_client_ca_file.empty() && options.tls_cert_file.empty()) {
    return absl::InvalidArgumentError("--tls_client_ca needs --tls_cert and --tls_key");
  }
  return absl::OkStatus();
}

// The spaces of the tenants (server/tenants.h): each with its registry and,
// under options.data_root if given, its datasets, jobs and lifecycle.
absl::Status OpenTenants(RewardServer::Impl* impl, std::unique_ptr<ServableLoader> loader) {
  const ServerOptions& options = impl->options;
  if (options.train_checkpoint_every < 0) {
    return absl::InvalidArgumentError("train_checkpoint_every must be >= 0");
  }
  TenantSpacesOptions spaces;
  spaces.registry = options.registry;
  spaces.data_root = options.data_root;
  spaces.jobs.max_queued = options.max_queued_jobs;
  spaces.jobs.nice = options.job_nice;
  spaces.max_jobs = options.max_jobs;
  spaces.lifecycle.train_threads = options.train_threads;
  spaces.lifecycle.encoder_dir = options.encoder_dir;
  spaces.lifecycle.feature_cache_dir = options.feature_cache_dir;
  spaces.lifecycle.checkpoint_every = options.train_checkpoint_every;
  spaces.quotas = options.tenant_quotas;
  std::vector<std::string> tenants;
  if (impl->auth != nullptr) tenants = impl->auth->Tenants();
  ASSIGN_OR_RETURN(impl->tenants, TenantSpaces::Open(spaces, std::move(loader), tenants));
  return absl::OkStatus();
}

// The serving core: tenants, sessions, pools, the stream scorer and what
// the services share of them.
absl::Status StartServing(RewardServer::Impl* impl, std::unique_ptr<ServableLoader> loader) {
  const ServerOptions& options = impl->options;
  impl->metrics = std::make_unique<ServerMetrics>(&impl->metrics_registry);
  if (!options.tokens_file.empty()) {
    ASSIGN_OR_RETURN(impl->auth, TokenAuthorizer::FromFile(options.tokens_file));
  }
  RETURN_IF_ERROR(OpenTenants(impl, std::move(loader)));
  impl->sessions = std::make_unique<SessionManager>(options.sessions);
  impl->pool = std::make_unique<ThreadPool>(options.unary_threads, options.max_unary_queue);
  // Starts and CandidatesRequests of Score streams. A stream has one message
  // in flight, so at most max_sessions of them wait: none is ever refused for
  // a full queue.
  impl->start_pool = std::make_unique<ThreadPool>(options.unary_threads,
                                                  options.sessions.max_sessions, "reds-start");
  impl->scorer = std::make_unique<StreamScorer>(options.batcher, options.score_threads,
                                                impl->metrics.get());

  ServiceCore& core = impl->core;
  core.tenants = impl->tenants.get();
  core.sessions = impl->sessions.get();
  core.pool = impl->pool.get();
  core.metrics = impl->metrics.get();
  core.auth = impl->auth.get();
  core.paths = ServerPaths({options.registry.root, options.data_root, options.encoder_dir,
                            options.feature_cache_dir});
  StreamContext& stream = core.stream;
  stream.registry = impl->tenants->default_space().registry.get();
  stream.scorer = impl->scorer.get();
  stream.start_pool = impl->start_pool.get();
  stream.metrics = impl->metrics.get();
  stream.next_session_id = &impl->tenants->default_space().next_session_id;
  stream.max_frame_bytes = options.max_frame_bytes;
  stream.limits = options.limits;
  stream.step_timeout = options.step_timeout;
  stream.idle_timeout = options.sessions.idle_timeout;
  stream.score_threads = options.score_threads;
  stream.decoder = options.frame_decoder;
  core.scoring.max_frame_bytes = options.max_frame_bytes;
  core.scoring.limits = options.limits;
  core.scoring.default_episode_batch = options.default_episode_batch;
  core.scoring.score_threads = options.score_threads;
  core.scoring.decoder = options.frame_decoder;
  core.uploads.max_frame_bytes = options.max_frame_bytes;
  core.uploads.limits = options.limits;
  core.uploads.decoder = options.frame_decoder;

  // The gauges read when /metrics is: versions by state, and each tenant's
  // open sessions, stored dataset bytes and queued jobs.
  RewardServer::Impl* raw = impl;
  impl->metrics_registry.AddCollector([raw]() {
    for (TenantSpace* space : raw->tenants->All()) {
      for (const ModelInfo& model : space->registry->ListModels()) {
        int counts[4] = {0, 0, 0, 0};
        for (const VersionInfo& v : model.versions) ++counts[static_cast<int>(v.state)];
        for (int s = 0; s < 4; ++s) {
          raw->metrics->versions
              ->Get({space->name, model.name, VersionStateName(static_cast<VersionState>(s))})
              ->Set(counts[s]);
        }
      }
      raw->metrics->tenant_sessions->Get({space->name})->Set(raw->sessions->size(space->name));
      if (space->datasets != nullptr) {
        raw->metrics->tenant_dataset_bytes->Get({space->name})
            ->Set(static_cast<double>(space->datasets->StoredBytes()));
        int queued = 0;
        for (const JobRecord& job : space->jobs->List()) queued += job.state == JobState::kQueued;
        raw->metrics->tenant_queued_jobs->Get({space->name})->Set(queued);
      }
    }
  });
  return absl::OkStatus();
}

// Prometheus metrics (/metrics) and /healthz over HTTP, if asked for.
absl::Status StartHttp(RewardServer::Impl* impl) {
  const ServerOptions& options = impl->options;
  if (options.metrics_address.empty()) return absl::OkStatus();
  std::string host;
  int port = 0;
  RETURN_IF_ERROR(SplitHostPort(options.metrics_address, &host, &port));
  RewardServer::Impl* raw = impl;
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
    return absl::UnavailableError(
        absl::StrCat("cannot listen on metrics address ", options.metrics_address));
  }
  impl->http_thread = std::thread([raw] { raw->http->listen_after_bind(); });
  return absl::OkStatus();
}

}  // namespace

int DefaultScoreThreads(int cores) {
  if (cores <= 0) cores = static_cast<int>(std::thread::hardware_concurrency());
  return std::max(1, cores / 2);
}

RewardServer::RewardServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

RewardServer::~RewardServer() { Shutdown(absl::ZeroDuration()); }

absl::StatusOr<std::unique_ptr<RewardServer>> RewardServer::Start(
    ServerOptions options, std::unique_ptr<ServableLoader> loader) {
  std::string grpc_host;
  RETURN_IF_ERROR(CheckOptions(options, &grpc_host));
  options.registry.root = AbsoluteFolder(options.registry.root);
  options.data_root = AbsoluteFolder(options.data_root);
  options.encoder_dir = AbsoluteFolder(options.encoder_dir);
  options.feature_cache_dir = AbsoluteFolder(options.feature_cache_dir);
  if (loader == nullptr) loader = std::make_unique<RewardModelLoader>(options.model_loading);
  GrpcServerOptions grpc_options;
  grpc_options.address = options.address;
  grpc_options.max_message_bytes = options.max_message_bytes;
  grpc_options.reflection = options.reflection;
  grpc_options.tls_cert_file = options.tls_cert_file;
  grpc_options.tls_key_file = options.tls_key_file;
  grpc_options.tls_client_ca_file = options.tls_client_ca_file;
  grpc_options.tls_reload_interval = options.tls_reload_interval;
  ASSIGN_OR_RETURN(std::unique_ptr<GrpcServer> grpc, GrpcServer::Create(grpc_options));

  auto impl = std::make_unique<Impl>();
  impl->options = options;
  RETURN_IF_ERROR(StartServing(impl.get(), std::move(loader)));
  impl->grpc = std::move(grpc);
  RETURN_IF_ERROR(impl->grpc->Start(&impl->core));
  if (absl::Status http = StartHttp(impl.get()); !http.ok()) {
    impl->grpc->Shutdown(absl::ZeroDuration());
    return http;
  }
  LOG(INFO) << "reds-server listening on " << grpc_host << ":" << impl->grpc->port()
            << (impl->metrics_port > 0 ? absl::StrCat(", metrics on port ", impl->metrics_port)
                                       : std::string());
  return std::unique_ptr<RewardServer>(new RewardServer(std::move(impl)));
}

int RewardServer::port() const { return impl_->grpc->port(); }
int RewardServer::metrics_port() const { return std::max(0, impl_->metrics_port); }
VersionRegistry& RewardServer::registry() { return *impl_->tenants->default_space().registry; }
TenantSpaces& RewardServer::tenants() { return *impl_->tenants; }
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
  impl_->grpc->SetServing(false);
  impl_->sessions->StartDraining();
  if (!impl_->sessions->WaitUntilEmpty(grace)) {
    LOG(INFO) << "grace period over: ending " << impl_->sessions->size() << " sessions";
    impl_->sessions->EndAll(absl::UnavailableError("server shutting down: grace period over"));
  }
  // Running jobs are cancelled (they end FAILED "server shut down",
  // interrupted; nothing partial is published) before the registry they
  // publish into stops, and before gRPC ends the calls still open: a
  // WatchJob writes that final state and finishes OK.
  impl_->tenants->StopJobs();
  impl_->grpc->Shutdown(absl::Seconds(2));
  impl_->scorer->Stop();
  impl_->start_pool->Stop();
  impl_->pool->Stop();
  impl_->tenants->Stop();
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
