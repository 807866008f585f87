#include "server/rpc/conversions.h"

#include <string>
#include <vector>

#include "nlohmann/json.hpp"

namespace reds {
namespace {

v1::JobState ToProto(JobState state) {
  switch (state) {
    case JobState::kQueued:
      return v1::JOB_STATE_QUEUED;
    case JobState::kRunning:
      return v1::JOB_STATE_RUNNING;
    case JobState::kSucceeded:
      return v1::JOB_STATE_SUCCEEDED;
    case JobState::kFailed:
      return v1::JOB_STATE_FAILED;
    case JobState::kCancelled:
      return v1::JOB_STATE_CANCELLED;
  }
  return v1::JOB_STATE_UNKNOWN;
}

v1::VersionState ToProto(VersionState state) {
  switch (state) {
    case VersionState::kLoading:
      return v1::VERSION_STATE_LOADING;
    case VersionState::kReady:
      return v1::VERSION_STATE_READY;
    case VersionState::kFailed:
      return v1::VERSION_STATE_FAILED;
    case VersionState::kUnloaded:
      return v1::VERSION_STATE_UNLOADED;
  }
  return v1::VERSION_STATE_UNKNOWN;
}

}  // namespace

void FillModelStatus(const ModelInfo& info, const ServerPaths& paths, v1::ModelStatus* out) {
  out->set_name(info.name);
  out->set_default_version(info.default_version);
  for (const auto& [label, version] : info.labels) (*out->mutable_labels())[label] = version;
  out->set_canary_share(info.rollout.canary_share);
  for (const auto& [label, version] : info.rollout.previous) {
    (*out->mutable_previous_labels())[label] = version;
  }
  for (const VersionInfo& v : info.versions) {
    v1::VersionStatus* vs = out->add_versions();
    vs->set_version(v.version);
    vs->set_state(ToProto(v.state));
    vs->set_error(ScrubPaths(v.error));
    vs->set_load_attempts(v.load_attempts);
    if (!v.description.empty()) vs->set_manifest_json(paths.ClientJson(v.description));
  }
}

void FillJob(const JobRecord& r, bool with_episodes, const ServerPaths& paths, v1::Job* out) {
  out->set_id(r.id);
  out->set_kind(r.spec.kind);
  out->set_state(ToProto(r.state));
  out->set_model(r.spec.model);
  for (const std::string& d : r.spec.datasets) out->add_datasets(d);
  out->set_error(ScrubPaths(paths.Relative(r.error)));
  out->set_created_unix_ms(r.created_ms);
  out->set_started_unix_ms(r.started_ms);
  out->set_finished_unix_ms(r.finished_ms);
  v1::JobProgress* p = out->mutable_progress();
  p->set_step(r.progress.step);
  p->set_total_steps(r.progress.total_steps);
  p->set_loss(r.progress.loss);
  p->set_epic(r.progress.epic);
  p->set_progressive(r.progress.progressive);
  p->set_contrastive(r.progress.contrastive);
  p->set_failure_ranking(r.progress.failure_ranking);
  p->set_steps_per_second(r.progress.steps_per_second);
  p->set_eta_seconds(r.progress.eta_seconds);
  p->set_validated(r.progress.validated);
  p->set_validated_step(r.progress.validated_step);
  p->set_val_epic(r.progress.val_epic);
  p->set_val_precision(r.progress.val_precision);
  p->set_episodes_done(r.progress.episodes_done);
  p->set_episodes_total(r.progress.episodes_total);
  out->set_published_version(r.outcome.published_version);
  out->set_model_version(r.spec.model_version);
  out->set_output_dataset(r.spec.output_dataset);
  out->set_request_json(paths.ClientJson(r.spec.request.dump()));
  out->set_restarts(r.restarts);
  out->set_interrupted(r.interrupted);
  if (r.spec.kind == "train" && !r.outcome.result.is_null()) {
    out->set_result_json(paths.ClientJson(r.outcome.result.dump()));
  }
  if (r.spec.kind == "relabel" && r.outcome.result.is_object()) {
    nlohmann::json summary = r.outcome.result;
    const nlohmann::json episodes = summary.value("episodes", nlohmann::json::array());
    summary.erase("episodes");
    out->set_result_json(paths.ClientJson(summary.dump()));
    if (with_episodes) {
      for (const nlohmann::json& e : episodes) {
        v1::RelabelledEpisode* re = out->add_episodes();
        re->set_id(e.value("id", ""));
        re->set_source(e.value("source", ""));
        re->set_relabelled(e.value("relabelled", false));
        for (int label : e.value("labels", std::vector<int>{})) re->add_labels(label);
        re->set_failed_from(e.value("failed_from", -1));
      }
    }
  }
}

void FillSummary(const DatasetSummaryInfo& s, v1::DatasetSummary* out) {
  out->set_name(s.name);
  out->set_episodes(s.episodes);
  out->set_steps(s.steps);
  for (const std::string& t : s.tasks) out->add_tasks(t);
  for (const std::string& c : s.cameras) out->add_cameras(c);
  out->set_bytes(s.bytes);
  for (const auto& [source, n] : s.sources) (*out->mutable_sources())[source] = n;
  out->set_frame_size(s.frame_size);
  for (const std::string& j : s.used_by) out->add_used_by_jobs(j);
}

TrainJobRequest TrainRequestFromProto(const v1::TrainRequest& r) {
  TrainJobRequest out;
  out.model = r.model();
  out.datasets.assign(r.datasets().begin(), r.datasets().end());
  const v1::TrainingOptions& o = r.options();
  if (!o.preset().empty()) out.preset = o.preset();
  if (o.has_steps()) out.steps = o.steps();
  if (o.has_batch_size()) out.batch_size = o.batch_size();
  if (o.has_lr()) out.lr = o.lr();
  if (o.has_seed()) out.seed = o.seed();
  out.cameras.assign(o.cameras().begin(), o.cameras().end());
  if (o.has_failure_reward()) out.failure_reward = o.failure_reward();
  if (o.has_failure_ranking()) out.failure_ranking = o.failure_ranking();
  if (o.has_val_fraction()) out.val_fraction = o.val_fraction();
  if (o.has_eval_every()) out.eval_every = o.eval_every();
  if (o.has_patience()) out.patience = o.patience();
  if (o.has_calibration()) out.calibration = o.calibration();
  if (o.has_schedule()) out.schedule = o.schedule();
  if (o.has_canonical_pool()) out.canonical_pool = o.canonical_pool();
  if (o.has_shift_pad()) out.shift_pad = o.shift_pad();
  if (o.has_color_jitter()) out.color_jitter = o.color_jitter();
  if (o.has_window()) out.window = o.window();
  if (o.has_failure_contrastive()) out.failure_contrastive = o.failure_contrastive();
  if (o.has_failure_head()) out.failure_head = o.failure_head();
  if (o.has_failure_signal()) out.failure_signal = o.failure_signal();
  if (o.has_failure_onset()) out.failure_onset = o.failure_onset();
  if (o.has_method()) out.method = o.method();
  if (o.has_encoder()) out.encoder = o.encoder();
  if (o.has_encoder_file()) out.encoder_file = o.encoder_file();
  if (o.has_encoder_input_size()) out.encoder_input_size = o.encoder_input_size();
  if (o.has_encoder_normalisation()) out.encoder_normalisation = o.encoder_normalisation();
  if (o.has_encoder_pooling()) out.encoder_pooling = o.encoder_pooling();
  if (o.has_text_encoder_file()) out.text_encoder_file = o.text_encoder_file();
  if (o.has_tokenizer_file()) out.tokenizer_file = o.tokenizer_file();
  out.base_version = r.base_version();
  return out;
}

absl::StatusOr<RelabelJobRequest> RelabelRequestFromProto(const v1::RelabelRequest& request) {
  RelabelJobRequest r;
  r.model = request.model().name();
  if (request.model().version_choice_case() == v1::ModelSpec::kVersion) {
    if (request.model().version() <= 0) return absl::InvalidArgumentError("model.version must be > 0");
    r.version = request.model().version();
  }
  if (request.model().version_choice_case() == v1::ModelSpec::kLabel) {
    if (request.model().label().empty()) return absl::InvalidArgumentError("model.label is empty");
    r.label = request.model().label();
  }
  r.dataset = request.dataset();
  r.output_dataset = request.output_dataset();
  if (!request.keep().empty()) r.keep = request.keep();
  if (!request.failure_rule().empty()) r.failure_rule = request.failure_rule();
  return r;
}

}  // namespace reds
