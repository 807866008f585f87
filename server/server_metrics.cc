#include "server/server_metrics.h"

#include <vector>

namespace reds {

ServerMetrics::ServerMetrics(MetricsRegistry* r) : registry(r) {
  const std::vector<double> latency_bounds =
      MetricsRegistry::ExponentialBounds(25e-6, 2.0, 18);  // 25 us .. 3.3 s
  requests = r->AddCounter("reds_requests_total",
                           "RPCs started (Score: streams opened), by method.", {"method"});
  errors = r->AddCounter("reds_request_errors_total",
                         "Errors answered (statuses and in-stream errors), by method and code.",
                         {"method", "code"});
  latency = r->AddHistogram("reds_request_latency_seconds",
                            "Server-side latency of unary RPCs, by method.", {"method"},
                            latency_bounds);
  step_latency = r->AddHistogram("reds_step_latency_seconds",
                                 "Server-side latency of Score stream steps (read to reply).", {},
                                 latency_bounds)
                     ->Get({});
  queue_delay = r->AddHistogram("reds_queue_delay_seconds",
                                "Time Score steps waited in the batcher queue.", {},
                                latency_bounds)
                    ->Get({});
  batch_size = r->AddHistogram("reds_batch_size", "Steps per model batch.", {},
                               {1, 2, 4, 8, 16, 32, 64, 128, 256})
                   ->Get({});
  steps = r->AddCounter("reds_stream_steps_total", "Score stream steps scored.")->Get({});
  candidate_steps = r->AddCounter("reds_candidate_steps_total",
                                  "Candidate steps scored as forks of Score sessions "
                                  "(CandidatesRequest).")
                        ->Get({});
  steps_refused = r->AddCounter(
      "reds_stream_steps_refused_total",
      "Score stream steps answered without a model call, by reason: overload (refused on arrival: "
      "the queue ahead exceeds the step's budget), deadline (the budget ran out while queued), "
      "queue_full (--max_queue steps waiting).",
      {"reason"});
  frames_encoded = r->AddCounter("reds_frames_encoded_total",
                                 "Frames the frame encoder ran on (stream steps).")
                       ->Get({});
  active_sessions = r->AddGauge("reds_active_sessions", "Open Score streams.")->Get({});
  sessions_total = r->AddCounter("reds_sessions_total", "Score streams accepted.")->Get({});
  sessions_by_version = r->AddCounter(
      "reds_sessions_by_version_total",
      "Score sessions opened, by the tenant and the model version they were pinned to (canary "
      "splits).",
      {"tenant", "model", "version"});
  sessions_expired = r->AddCounter("reds_sessions_expired_total",
                                   "Score sessions ended by the idle timeout.")
                         ->Get({});
  versions = r->AddGauge("reds_model_versions", "Model versions by tenant, model and state.",
                         {"tenant", "model", "state"});
  tenant_requests = r->AddCounter("reds_tenant_requests_total",
                                  "Calls allowed past the token check, by tenant and method.",
                                  {"tenant", "method"});
  tenant_sessions = r->AddGauge("reds_tenant_open_sessions", "Open Score streams by tenant.",
                                {"tenant"});
  tenant_dataset_bytes = r->AddGauge("reds_tenant_dataset_bytes",
                                     "Bytes of stored datasets (and uploads in progress) by tenant.",
                                     {"tenant"});
  tenant_queued_jobs = r->AddGauge("reds_tenant_queued_jobs", "Jobs waiting to run, by tenant.",
                                   {"tenant"});
  active_sessions->Set(0);
}

void ServerMetrics::RecordError(const char* method, absl::StatusCode code) {
  errors->Get({method, absl::StatusCodeToString(code)})->Increment();
}

}  // namespace reds
