// The gRPC adapters (internal to the server; use reward_server.h): the
// callback implementations of reds.v1.RewardService and reds.v1.ModelService
// on top of the registry, batcher, session manager and thread pool that
// ServiceCore bundles. Each unary handler checks its input, makes one call
// into the core on the worker pool and converts the status once
// (ToGrpcStatus). A Score stream is a ServerBidiReactor state machine
// (read -> decode -> batcher -> write -> read ...) that never blocks a gRPC
// thread.
//
// Thread safety: the services are thread-safe; ServiceCore's members are
// constant after construction.
#ifndef REDS_SERVER_SERVICES_H_
#define REDS_SERVER_SERVICES_H_

#include <atomic>
#include <functional>
#include <memory>

#include "reds/v1/reward.grpc.pb.h"
#include "absl/time/clock.h"
#include "server/auth.h"
#include "server/batcher.h"
#include "server/limits.h"
#include "server/metrics.h"
#include "server/session_manager.h"
#include "server/status_util.h"
#include "server/thread_pool.h"
#include "server/version_registry.h"

namespace reds {

// Pointers to the metrics the services update.
struct ServerMetrics {
  explicit ServerMetrics(MetricsRegistry* registry);
  MetricsRegistry* registry;
  MetricsRegistry::Family<Counter>* requests;       // {method}
  MetricsRegistry::Family<Counter>* errors;         // {method, code}
  MetricsRegistry::Family<Histogram>* latency;      // {method} seconds
  Histogram* step_latency;                          // Score steps, seconds
  Histogram* queue_delay;                           // seconds in the batcher queue
  Histogram* batch_size;                            // steps per model batch
  Counter* steps;                                   // Score steps answered
  MetricsRegistry::Family<Counter>* steps_refused;  // {reason}: overload, deadline, queue_full
  Counter* frames_encoded;                          // frames the encoder ran on
  Gauge* active_sessions;
  Counter* sessions_total;
  MetricsRegistry::Family<Counter>* sessions_by_version;  // {model, version}
  Counter* sessions_expired;
  MetricsRegistry::Family<Gauge>* versions;         // {model, state}
  void RecordError(const char* method, int code);
};

struct ServiceOptions {
  RequestLimits limits;                 // what one request may ask for (limits.h)
  int64_t max_frame_bytes = 4 << 20;    // per frame
  int default_episode_batch = 64;       // ScoreEpisode windows per model batch
  int score_threads = 0;                // LibTorch threads per scoring thread; 0 = every core
  // Stream steps: the longest budget from arrival to the start of the model
  // batch (a session may ask for less with ScoreOptions.step_timeout_ms).
  absl::Duration step_timeout = absl::Seconds(5);
};

// Pins the calling scoring thread's LibTorch threads to options.score_threads
// (once per thread).
void UseScoreThreads(const ServiceOptions& options);

class DatasetStore;
class JobManager;
class Lifecycle;

struct ServiceCore {
  ServiceOptions options;
  VersionRegistry* registry = nullptr;
  StepBatcher* batcher = nullptr;
  SessionManager* sessions = nullptr;
  ThreadPool* pool = nullptr;
  ServerMetrics* metrics = nullptr;
  // The lifecycle (datasets, jobs); null when the server runs without a
  // --data_root (the lifecycle services are then not registered).
  // Access tokens; null = every call is allowed (loopback or --insecure).
  TokenAuthorizer* auth = nullptr;
  DatasetStore* datasets = nullptr;
  JobManager* jobs = nullptr;
  Lifecycle* lifecycle = nullptr;
  // The server's folders, which no answer names (status_util.h).
  ServerPaths paths;
  std::atomic<uint64_t> next_session_id{1};

  // The batcher's expiry callback: a step whose budget ran out in the queue
  // is answered DEADLINE_EXCEEDED without a model call.
  void ExpireStep(std::unique_ptr<BatchItem> item, int64_t now_ns);
  // The batcher's runner: one ScoreStreamSteps call for a batch of steps.
  void RunBatch(std::vector<std::unique_ptr<BatchItem>>& batch);
};

// The caller of a call that needs `scope` (UNAUTHENTICATED / PERMISSION_DENIED
// with tokens; without tokens everyone is allowed and named by their peer
// address). The one place where calls are authorised.
absl::StatusOr<Caller> Authorize(const ServiceCore& core, const grpc::CallbackServerContext* context,
                                 Scope scope);

// Authorize for `scope`, then UNAVAILABLE during a drain: the check every
// call but a running Score stream passes (docs/SERVER.md, "Graceful
// shutdown").
absl::Status AllowCall(const ServiceCore& core, const grpc::CallbackServerContext* context,
                       Scope scope);

// `work()`, with any exception it throws (LibTorch, OpenCV, the filesystem,
// std::bad_alloc) turned into INTERNAL and logged: nothing thrown below the
// services reaches a gRPC or worker thread.
absl::Status GuardedCall(const std::function<absl::Status()>& work);

// Runs `work` (returning absl::Status) on the worker pool and finishes the
// unary reactor with its status, counted in the method's metrics. The call
// is authorised for `scope` first. During a drain every unary call gets
// UNAVAILABLE.
template <typename Work>
grpc::ServerUnaryReactor* RunUnary(ServiceCore* core, grpc::CallbackServerContext* context,
                                   const char* method, Scope scope, Work work) {
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  core->metrics->requests->Get({method})->Increment();
  const int64_t start = absl::GetCurrentTimeNanos();
  auto finish = [core, reactor, method, start](const absl::Status& status) {
    if (!status.ok()) core->metrics->RecordError(method, static_cast<int>(status.code()));
    core->metrics->latency->Get({method})->Observe(
        static_cast<double>(absl::GetCurrentTimeNanos() - start) * 1e-9);
    reactor->Finish(ToGrpcStatus(status));
  };
  if (absl::StatusOr<Caller> caller = Authorize(*core, context, scope); !caller.ok()) {
    finish(caller.status());
    return reactor;
  }
  if (core->sessions->draining()) {
    finish(absl::UnavailableError("server is shutting down"));
    return reactor;
  }
  absl::Status scheduled =
      core->pool->Schedule([work, finish]() { finish(GuardedCall(work)); });
  if (!scheduled.ok()) finish(scheduled);
  return reactor;
}

// `info` as a client sees it: load errors and manifests without the
// server's paths (`paths`).
void FillModelStatus(const ModelInfo& info, const ServerPaths& paths, v1::ModelStatus* out);

class RewardServiceImpl final : public v1::RewardService::CallbackService {
 public:
  explicit RewardServiceImpl(ServiceCore* core) : core_(core) {}
  grpc::ServerBidiReactor<v1::ScoreRequest, v1::ScoreResponse>* Score(
      grpc::CallbackServerContext* context) override;
  grpc::ServerUnaryReactor* ScoreEpisode(grpc::CallbackServerContext* context,
                                         const v1::ScoreEpisodeRequest* request,
                                         v1::ScoreEpisodeResponse* response) override;
  grpc::ServerUnaryReactor* InferSubtask(grpc::CallbackServerContext* context,
                                         const v1::InferSubtaskRequest* request,
                                         v1::InferSubtaskResponse* response) override;

 private:
  ServiceCore* const core_;
};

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

}  // namespace reds

#endif  // REDS_SERVER_SERVICES_H_
