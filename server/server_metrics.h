// The server's Prometheus metrics (docs/SERVER.md, "Metrics"): the families
// every service updates, declared once in the server's MetricsRegistry
// (metrics.h), and the hot-path pointers to them. Not the model's EPIC or
// precision figures (model/metrics.h).
//
// Thread safety: thread-safe (the pointers are constant after construction;
// the metrics themselves are atomic).
#ifndef REDS_SERVER_SERVER_METRICS_H_
#define REDS_SERVER_SERVER_METRICS_H_

#include "absl/status/status.h"
#include "server/metrics.h"

namespace reds {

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
  Counter* candidate_steps;                         // CandidatesRequest steps scored
  MetricsRegistry::Family<Counter>* steps_refused;  // {reason}: overload, deadline, queue_full
  Counter* frames_encoded;                          // frames the encoder ran on
  Gauge* active_sessions;
  Counter* sessions_total;
  MetricsRegistry::Family<Counter>* sessions_by_version;  // {tenant, model, version}
  Counter* sessions_expired;
  MetricsRegistry::Family<Gauge>* versions;         // {tenant, model, state}
  // Per tenant (server/tenants.h); the gauges are set when /metrics is read.
  MetricsRegistry::Family<Counter>* tenant_requests;    // {tenant, method}
  MetricsRegistry::Family<Gauge>* tenant_sessions;      // {tenant}
  MetricsRegistry::Family<Gauge>* tenant_dataset_bytes; // {tenant}
  MetricsRegistry::Family<Gauge>* tenant_queued_jobs;   // {tenant}

  // One error answered by `method` (a status or an in-stream error),
  // labelled with the code's name (absl::StatusCodeToString: the gRPC name).
  void RecordError(const char* method, absl::StatusCode code);
};

}  // namespace reds

#endif  // REDS_SERVER_SERVER_METRICS_H_
