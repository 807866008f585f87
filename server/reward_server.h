// The REDS reward server: start here. RewardServer serves a model
// repository (<root>/<model>/<version>/ artefact folders, see
// version_registry.h) over gRPC — reds.v1.RewardService (Score stream,
// ScoreEpisode, InferSubtask) and reds.v1.ModelService — plus
// grpc.health.v1.Health (per service, NOT_SERVING while draining), server
// reflection (v1alpha) and Prometheus metrics over HTTP (/metrics); with a
// data root also the lifecycle: reds.v1.DatasetService, reds.v1.JobService
// (Train, Relabel) and reds.v1.ModelAdminService (labels).
// Shutdown() drains: new sessions and calls get UNAVAILABLE, open sessions
// may finish within the grace period, then the rest are ended.
//
// Layers: the gRPC-free core in server/ (registry, sessions, batcher and
// stream scoring, episode scoring, uploads, jobs, datasets, tokens) and
// everything that knows gRPC in server/rpc/ (the services, the status
// conversion, the gRPC server); this file wires them (docs/SERVER.md,
// "Design").
//
// Thread safety: thread-safe. Options are read once, at Start.
#ifndef REDS_SERVER_REWARD_SERVER_H_
#define REDS_SERVER_REWARD_SERVER_H_

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "model/reward_model.h"
#include "server/batcher.h"
#include "server/frames.h"
#include "server/limits.h"
#include "server/session_manager.h"
#include "server/tenants.h"
#include "server/version_registry.h"

namespace reds {

class MetricsRegistry;

struct ServerOptions {
  std::string address = "127.0.0.1:50051";      // host:port; port 0 = pick one
  std::string metrics_address = "127.0.0.1:9464";  // empty = no HTTP endpoint; port 0 = pick
  RegistryOptions registry;                     // root, version policy, polling
  LoadOptions model_loading;                    // serving forward and weight precision
  BatcherOptions batcher;
  SessionManagerOptions sessions;
  // Worker threads of the unary calls (ScoreEpisode, InferSubtask, the
  // lifecycle) and, as many again, of Score stream starts.
  int unary_threads = 2;
  int max_unary_queue = 64;       // waiting unary calls before RESOURCE_EXHAUSTED
  int64_t max_message_bytes = 16 << 20;  // gRPC receive limit (RESOURCE_EXHAUSTED)
  int64_t max_frame_bytes = 4 << 20;     // one frame, raw or encoded
  RequestLimits limits;                  // instructions, episodes, steps per request
  int default_episode_batch = 64;
  absl::Duration grace_period = absl::Seconds(10);
  bool reflection = true;
  // The model lifecycle (DatasetService, JobService): datasets under
  // data_root, job records under <data_root>/.jobs. Empty: off (the services
  // answer FAILED_PRECONDITION).
  std::string data_root;
  int max_jobs = 1;               // jobs running at once
  int max_queued_jobs = 16;       // waiting jobs before RESOURCE_EXHAUSTED
  int train_threads = 1;          // LibTorch threads of one training / relabel job
  // Jobs run this many nice steps below the other threads (0..19; 0 = off).
  // A niced job yields to every process of the machine, not only to scoring.
  int job_nice = 0;
  // A training job checkpoints every this many steps (under
  // <data_root>/.jobs/checkpoints; 0 = never), and a job that a shutdown or
  // a crash stopped continues from its checkpoint after the restart.
  int train_checkpoint_every = 200;
  // Pre-trained encoder files Train requests may name (LifecycleOptions).
  std::string encoder_dir;
  // Frozen encoders' frame features on disk for training jobs; empty: memory.
  std::string feature_cache_dir;
  int score_threads = 0;          // LibTorch threads of each scoring thread; 0 = every core
  // Decodes every frame of every request (Score, ScoreEpisode, InferSubtask,
  // uploads); empty: DecodeFrame (frames.h). Tests inject one to see where
  // decoding runs.
  FrameDecoder frame_decoder;
  // Stream steps: longest budget from arrival to the start of the model batch
  // (ScoreOptions.step_timeout_ms may ask for less); later ones are answered
  // RESOURCE_EXHAUSTED (on arrival) or DEADLINE_EXCEEDED (while queued).
  absl::Duration step_timeout = absl::Seconds(5);
  // Transport and access (docs/SERVER.md, "Security"). TLS when cert and key
  // are given (PEM files); with a client CA, clients must present a
  // certificate it signed (mTLS). The files are re-read every
  // tls_reload_interval: a changed set that checks goes to new connections,
  // open ones keep theirs; one that does not check is logged and ignored.
  std::string tls_cert_file, tls_key_file, tls_client_ca_file;
  absl::Duration tls_reload_interval = absl::Seconds(10);
  std::string tokens_file;        // access tokens (server/auth.h); empty: none
  // What each tenant of the token file may hold at most, besides the limits
  // above, which hold for all together (server/tenants.h; 0 = no quota).
  TenantQuotas tenant_quotas;
  // Without tokens the server only listens on loopback addresses unless this
  // is set (e.g. inside a container behind a trusted network).
  bool insecure = false;
};

// reds-server's default --score_threads on a machine of `cores` cores: half
// of them (at least one), so that gRPC's threads, training jobs and the
// caller's own work (a planner's renders) keep the rest. Measured on 2 cores
// (docs/BENCHMARKS.md, "Spinning OpenMP workers"): one thread is faster than
// two at one and at eight streams, quiet and loaded, and the only setting
// within 1.2 cores at one stream. `cores` <= 0: the machine's.
int DefaultScoreThreads(int cores = 0);

class RewardServer {
 public:
  // Loads the repository (every version the policy selects; failures are
  // reported per version, not here) and starts serving. INVALID_ARGUMENT /
  // NOT_FOUND for bad options or a missing repository; UNAVAILABLE if a port
  // cannot be bound. `loader` defaults to the REDS model loader.
  static absl::StatusOr<std::unique_ptr<RewardServer>> Start(
      ServerOptions options, std::unique_ptr<ServableLoader> loader = nullptr);
  ~RewardServer();  // Shutdown() with a zero grace period if still running

  int port() const;          // the bound gRPC port
  int metrics_port() const;  // the bound HTTP port, 0 if none
  VersionRegistry& registry();  // the default tenant's
  TenantSpaces& tenants();
  MetricsRegistry& metrics();
  SessionManager& sessions();

  // Graceful shutdown: health NOT_SERVING, refuse new work, wait up to
  // `grace` for open sessions, end the others with UNAVAILABLE, stop.
  // Idempotent; blocks until stopped.
  void Shutdown(absl::Duration grace);
  void Shutdown();  // with options.grace_period
  // Blocks until Shutdown() finished.
  void Wait();

  struct Impl;

 private:
  explicit RewardServer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace reds

#endif  // REDS_SERVER_REWARD_SERVER_H_
