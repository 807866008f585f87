// reds-server: serves a REDS model repository over gRPC. `reds-server
// --help` lists every flag; the defaults serve ./models on 127.0.0.1:50051
// with metrics on 127.0.0.1:9464. SIGTERM / SIGINT drain gracefully.
#include <csignal>
#include <cstdlib>
#include <iostream>
#include <thread>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/flags/usage_config.h"
#include "absl/strings/match.h"
#include "absl/time/clock.h"
#include "glog/logging.h"
#include "model/runtime.h"
#include "server/auth.h"
#include "server/reward_server.h"

ABSL_FLAG(std::string, repository, "./models",
          "Model repository folder: <repository>/<model>/<version>/ artefact folders "
          "(numeric versions), optional <repository>/<model>/labels.json {\"stable\": 3}.");
ABSL_FLAG(std::string, address, "127.0.0.1:50051",
          "gRPC listen address host:port (port 0 picks a free port). A non-loopback address "
          "needs --tokens (and should have TLS) or --insecure.");
ABSL_FLAG(std::string, metrics_address, "127.0.0.1:9464",
          "HTTP address for Prometheus /metrics and /healthz; empty disables it.");
ABSL_FLAG(std::string, version_policy, "latest:1",
          "Versions to load per model: latest, latest:N, all, or specific:V1,V2.");
ABSL_FLAG(absl::Duration, poll_interval, absl::Seconds(2),
          "How often the repository is scanned for new or removed versions; 0 disables polling.");
ABSL_FLAG(int, max_load_attempts, 3, "Load attempts per version (one per poll) before it stays FAILED.");
ABSL_FLAG(int, max_sessions, 256, "Open Score streams at most; more get RESOURCE_EXHAUSTED.");
ABSL_FLAG(absl::Duration, idle_timeout, absl::Seconds(60),
          "A Score session without a message for this long is ended with FAILED_PRECONDITION; "
          "0 disables expiry.");
ABSL_FLAG(int, max_batch_size, 32, "Most stream steps per model batch.");
ABSL_FLAG(absl::Duration, max_queue_delay, absl::Microseconds(500),
          "Longest a step waits for other sessions' steps to fill a batch (never when every "
          "active session's step is already queued, e.g. with one stream).");
ABSL_FLAG(int, max_queue, 1024, "Stream steps waiting for the model at most; more get RESOURCE_EXHAUSTED.");
ABSL_FLAG(absl::Duration, step_timeout, absl::Seconds(5),
          "Longest time a stream step may wait from arrival to its model batch (sessions may ask "
          "for less with ScoreOptions.step_timeout_ms). A step that cannot start in time is "
          "answered RESOURCE_EXHAUSTED on arrival, or DEADLINE_EXCEEDED if its time ran out in "
          "the queue, without a model call.");
ABSL_FLAG(int, unary_threads, 2,
          "Worker threads for ScoreEpisode, InferSubtask and the lifecycle calls (and as many "
          "again for Score stream starts).");
ABSL_FLAG(int, max_unary_queue, 64, "Unary calls waiting for a worker at most; more get RESOURCE_EXHAUSTED.");
ABSL_FLAG(int64_t, max_message_bytes, 16 << 20,
          "Largest request message (bytes); larger ones get RESOURCE_EXHAUSTED.");
ABSL_FLAG(int64_t, max_frame_bytes, 4 << 20,
          "Largest single frame, raw or encoded (bytes); larger ones get RESOURCE_EXHAUSTED.");
ABSL_FLAG(int, episode_batch, 64,
          "Default windows per model batch in ScoreEpisode (a request's batch_size may be 1 to "
          "1024).");
ABSL_FLAG(int, max_instructions, 16,
          "Subtask instructions per request (TaskSpec.instructions, upload headers) at most; more "
          "get RESOURCE_EXHAUSTED.");
ABSL_FLAG(int, max_instruction_bytes, 512,
          "Longest subtask instruction (bytes); longer ones get INVALID_ARGUMENT. Names (models, "
          "labels, datasets, cameras) and task names: at most 128 characters, always.");
ABSL_FLAG(int, max_episodes, 64,
          "Episodes per ScoreEpisode call at most; more get RESOURCE_EXHAUSTED.");
ABSL_FLAG(int64_t, max_unary_steps, 16384,
          "Steps per ScoreEpisode call (all episodes together) at most; more get "
          "RESOURCE_EXHAUSTED. InferSubtask takes 1 to window steps.");
ABSL_FLAG(int, max_candidates, 256,
          "Most candidates one CandidatesRequest of a Score stream may carry (forks of the "
          "session; their steps count against --max_unary_steps).");
ABSL_FLAG(absl::Duration, grace_period, absl::Seconds(10),
          "On SIGTERM/SIGINT: how long open sessions may continue before they are ended.");
ABSL_FLAG(bool, reflection, true, "Serve gRPC server reflection (v1alpha).");
ABSL_FLAG(std::string, data_root, "",
          "Folder of uploaded datasets (reds.v1.DatasetService) and job records (<data_root>/.jobs); "
          "enables Train and Relabel jobs (reds.v1.JobService). Empty: no lifecycle services.");
ABSL_FLAG(std::string, encoder_dir, "",
          "Folder of pre-trained encoder files (TorchScript towers, CLIP merges files) that Train "
          "requests may name (encoder_file, text_encoder_file, tokenizer_file). Empty: none.");
ABSL_FLAG(std::string, feature_cache_dir, "",
          "Folder where training jobs with a frozen encoder keep its frame features, shared by "
          "jobs (keyed by the encoder file's digest and the pixels). Empty: memory only.");
ABSL_FLAG(std::string, tls_cert, "", "PEM certificate chain of the server: serve TLS (with --tls_key).");
ABSL_FLAG(std::string, tls_key, "", "PEM private key of --tls_cert.");
ABSL_FLAG(std::string, tls_client_ca, "",
          "PEM CA bundle: clients must present a certificate it signed (mutual TLS).");
ABSL_FLAG(int, tls_reload_seconds, 10,
          "Re-read the TLS files this often: a changed set that checks (the key is the certificate's) "
          "goes to new connections without a restart; one that does not is logged and ignored.");
ABSL_FLAG(std::string, tokens, "",
          "Access token file: lines NAME SCOPE SHA256_HEX [TENANT] (scope score or admin; re-read "
          "on change). Calls need \"authorization: Bearer <token>\"; health checks stay open. A "
          "caller sees its tenant's models, datasets and jobs alone (no TENANT: the default "
          "tenant, the repository as it is).");
ABSL_FLAG(int, tenant_max_sessions, 0,
          "Open Score streams one tenant may have at once (0: only --max_sessions, for all).");
ABSL_FLAG(int, tenant_max_queued_jobs, 0,
          "Jobs one tenant may have waiting (0: only --max_queued_jobs, per tenant).");
ABSL_FLAG(int64_t, tenant_max_dataset_bytes, 0,
          "Bytes of datasets one tenant may store (uploads in progress included; 0: no quota).");
ABSL_FLAG(bool, insecure, false,
          "Allow a non-loopback --address without --tokens (a trusted network only).");
ABSL_FLAG(std::string, hash_token, "",
          "Print the SHA-256 of this token (the token file's third field) and exit.");
ABSL_FLAG(int, max_jobs, 1, "Train / Relabel jobs running at once; the others queue.");
ABSL_FLAG(std::string, weight_precision, "",
          "Weights of the packed small-batch forward for every model: fp32 or bf16; empty = "
          "each version's manifest (inference.weight_precision, fp32 unless set). bf16 halves "
          "the bytes a stream step reads (docs/BENCHMARKS.md has its cost in EPIC).");
ABSL_FLAG(bool, packed_forward, true,
          "Serve small batches with the packed forward (needs AVX-512F or AVX2 + FMA; without "
          "them LibTorch's forward serves). false: LibTorch's forward for every batch.");
ABSL_FLAG(int, score_threads, reds::DefaultScoreThreads(),
          "LibTorch threads of each scoring thread (batcher, unary workers); 0 = every core. "
          "Default: half the machine's cores, at least 1 (the rest for gRPC, jobs and clients).");
ABSL_FLAG(bool, forward_team, false,
          "Packed forwards on several --score_threads split their layers over helper threads "
          "woken once per packed call (spinning only while it runs) instead of OpenMP's workers, "
          "woken once per layer; the team backs off to one thread on a busy machine. Faster "
          "than OpenMP's workers quiet, about level loaded, at more CPU (docs/BENCHMARKS.md, "
          "\"Spinning OpenMP workers\").");
ABSL_FLAG(int, max_queued_jobs, 16, "Jobs waiting to run at most; more get RESOURCE_EXHAUSTED.");
ABSL_FLAG(int, train_threads, 1,
          "LibTorch threads of one training job (scoring keeps the others: keep the sum of "
          "max_jobs x train_threads below the core count).");
ABSL_FLAG(int, train_checkpoint_every, 200,
          "A training job writes a checkpoint every N steps (0 = never); a job that a shutdown or "
          "crash stopped continues from it when the server starts again.");
ABSL_FLAG(int, job_nice, 0,
          "Train / Relabel jobs run this many nice steps below the server's other threads "
          "(0..19), so that scoring and the RPC threads win the cores whenever a job would "
          "oversubscribe them (e.g. 10). A niced job also yields to every other process on "
          "the machine (simulators, other servers), so it is off by default.");

namespace {
// Async-signal-safe: the handler only sets a flag that main() polls.
volatile std::sig_atomic_t g_stop = 0;
void OnSignal(int) { g_stop = 1; }
}  // namespace

int main(int argc, char** argv) {
  reds::SleepIdleOpenMpWorkers(argv);  // may re-execute the server
  absl::SetProgramUsageMessage(
      "Serves REDS reward models from a versioned repository over gRPC "
      "(reds.v1.RewardService, reds.v1.ModelService, grpc.health.v1, reflection) with "
      "Prometheus metrics over HTTP.\nUsage: reds-server --repository=DIR [flags]");
  // --help lists the flags of this file (the server's flags).
  absl::FlagsUsageConfig usage;
  usage.contains_help_flags = [](absl::string_view path) {
    return absl::EndsWith(path, "server/main.cc");
  };
  absl::SetFlagsUsageConfig(usage);
  absl::ParseCommandLine(argc, argv);
  if (!absl::GetFlag(FLAGS_hash_token).empty()) {
    std::cout << reds::TokenDigest(absl::GetFlag(FLAGS_hash_token)) << "\n";
    return 0;
  }
  google::InitGoogleLogging(argv[0]);
  reds::TuneAllocatorForTensors();
  FLAGS_logtostderr = true;

  reds::ServerOptions options;
  options.address = absl::GetFlag(FLAGS_address);
  options.metrics_address = absl::GetFlag(FLAGS_metrics_address);
  options.registry.root = absl::GetFlag(FLAGS_repository);
  absl::StatusOr<reds::VersionPolicy> policy =
      reds::ParseVersionPolicy(absl::GetFlag(FLAGS_version_policy));
  if (!policy.ok()) {
    std::cerr << "reds-server: " << policy.status() << "\n";
    return 2;
  }
  options.registry.policy = *policy;
  options.registry.poll_interval = absl::GetFlag(FLAGS_poll_interval);
  options.registry.max_load_attempts = absl::GetFlag(FLAGS_max_load_attempts);
  options.sessions.max_sessions = absl::GetFlag(FLAGS_max_sessions);
  options.sessions.idle_timeout = absl::GetFlag(FLAGS_idle_timeout);
  options.batcher.max_batch_size = absl::GetFlag(FLAGS_max_batch_size);
  options.batcher.max_queue_delay = absl::GetFlag(FLAGS_max_queue_delay);
  options.batcher.max_queued = absl::GetFlag(FLAGS_max_queue);
  options.unary_threads = absl::GetFlag(FLAGS_unary_threads);
  options.max_unary_queue = absl::GetFlag(FLAGS_max_unary_queue);
  options.max_message_bytes = absl::GetFlag(FLAGS_max_message_bytes);
  options.max_frame_bytes = absl::GetFlag(FLAGS_max_frame_bytes);
  options.default_episode_batch = absl::GetFlag(FLAGS_episode_batch);
  options.limits.max_instructions = absl::GetFlag(FLAGS_max_instructions);
  options.limits.max_instruction_bytes = absl::GetFlag(FLAGS_max_instruction_bytes);
  options.limits.max_episodes = absl::GetFlag(FLAGS_max_episodes);
  options.limits.max_unary_steps = absl::GetFlag(FLAGS_max_unary_steps);
  options.limits.max_candidates = absl::GetFlag(FLAGS_max_candidates);
  options.grace_period = absl::GetFlag(FLAGS_grace_period);
  options.reflection = absl::GetFlag(FLAGS_reflection);
  options.data_root = absl::GetFlag(FLAGS_data_root);
  options.encoder_dir = absl::GetFlag(FLAGS_encoder_dir);
  options.feature_cache_dir = absl::GetFlag(FLAGS_feature_cache_dir);
  options.tls_cert_file = absl::GetFlag(FLAGS_tls_cert);
  options.tls_key_file = absl::GetFlag(FLAGS_tls_key);
  options.tls_client_ca_file = absl::GetFlag(FLAGS_tls_client_ca);
  options.tls_reload_interval = absl::Seconds(absl::GetFlag(FLAGS_tls_reload_seconds));
  options.tokens_file = absl::GetFlag(FLAGS_tokens);
  options.tenant_quotas.max_sessions = absl::GetFlag(FLAGS_tenant_max_sessions);
  options.tenant_quotas.max_queued_jobs = absl::GetFlag(FLAGS_tenant_max_queued_jobs);
  options.tenant_quotas.max_dataset_bytes = absl::GetFlag(FLAGS_tenant_max_dataset_bytes);
  options.insecure = absl::GetFlag(FLAGS_insecure);
  options.max_jobs = absl::GetFlag(FLAGS_max_jobs);
  options.max_queued_jobs = absl::GetFlag(FLAGS_max_queued_jobs);
  options.train_threads = absl::GetFlag(FLAGS_train_threads);
  options.train_checkpoint_every = absl::GetFlag(FLAGS_train_checkpoint_every);
  options.job_nice = absl::GetFlag(FLAGS_job_nice);
  options.score_threads = absl::GetFlag(FLAGS_score_threads);
  reds::SetPackedForwardTeams(absl::GetFlag(FLAGS_forward_team));
  options.step_timeout = absl::GetFlag(FLAGS_step_timeout);
  options.model_loading.packed_forward = absl::GetFlag(FLAGS_packed_forward);
  options.model_loading.weight_precision = absl::GetFlag(FLAGS_weight_precision);

  // Installed before loading, so a SIGTERM during start-up also drains.
  std::signal(SIGTERM, OnSignal);
  std::signal(SIGINT, OnSignal);
  absl::StatusOr<std::unique_ptr<reds::RewardServer>> server =
      reds::RewardServer::Start(options);
  if (!server.ok()) {
    std::cerr << "reds-server: " << server.status() << "\n";
    return 1;
  }
  // The signal handler only notifies; the drain runs on this thread.
  while (g_stop == 0) absl::SleepFor(absl::Milliseconds(100));
  LOG(INFO) << "signal received: shutting down";
  (*server)->Shutdown();
  LOG(INFO) << "stopped";
  return 0;
}
