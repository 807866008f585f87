#include "server/rpc/conversions.h"

#include <algorithm>
#include <iterator>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "google/protobuf/descriptor.h"
#include "google/protobuf/message.h"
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

// The value of `field` in `message` (element `index` of a repeated field,
// -1 for a singular one) as a training option's text (model/options.h
// TrainOverrides); doubles with every digit, so that they parse back equal.
std::string FieldText(const google::protobuf::Message& message,
                      const google::protobuf::FieldDescriptor& field, int index) {
  using google::protobuf::FieldDescriptor;
  const google::protobuf::Reflection& r = *message.GetReflection();
  const bool repeated = index >= 0;
  switch (field.cpp_type()) {
    case FieldDescriptor::CPPTYPE_INT32:
      return absl::StrCat(repeated ? r.GetRepeatedInt32(message, &field, index) : r.GetInt32(message, &field));
    case FieldDescriptor::CPPTYPE_INT64:
      return absl::StrCat(repeated ? r.GetRepeatedInt64(message, &field, index) : r.GetInt64(message, &field));
    case FieldDescriptor::CPPTYPE_UINT32:
      return absl::StrCat(repeated ? r.GetRepeatedUInt32(message, &field, index) : r.GetUInt32(message, &field));
    case FieldDescriptor::CPPTYPE_UINT64:
      return absl::StrCat(repeated ? r.GetRepeatedUInt64(message, &field, index) : r.GetUInt64(message, &field));
    case FieldDescriptor::CPPTYPE_DOUBLE:
      return absl::StrFormat("%.17g", repeated ? r.GetRepeatedDouble(message, &field, index)
                                               : r.GetDouble(message, &field));
    case FieldDescriptor::CPPTYPE_FLOAT:
      return absl::StrFormat("%.9g", repeated ? r.GetRepeatedFloat(message, &field, index)
                                              : r.GetFloat(message, &field));
    case FieldDescriptor::CPPTYPE_BOOL:
      return (repeated ? r.GetRepeatedBool(message, &field, index) : r.GetBool(message, &field)) ? "true"
                                                                                                  : "false";
    case FieldDescriptor::CPPTYPE_STRING:
      return repeated ? r.GetRepeatedString(message, &field, index) : r.GetString(message, &field);
    case FieldDescriptor::CPPTYPE_ENUM:
      return (repeated ? r.GetRepeatedEnum(message, &field, index) : r.GetEnum(message, &field))->name();
    case FieldDescriptor::CPPTYPE_MESSAGE:
      break;
  }
  return "";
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
  out.base_version = r.base_version();
  const v1::TrainingOptions& o = r.options();
  if (!o.preset().empty()) out.preset = o.preset();
  if (o.has_encoder_file()) out.encoder_file = o.encoder_file();
  if (o.has_text_encoder_file()) out.text_encoder_file = o.text_encoder_file();
  if (o.has_tokenizer_file()) out.tokenizer_file = o.tokenizer_file();
  // Every other field set is the training option of its name: a new option
  // needs its field in reward.proto, no line here.
  std::vector<const google::protobuf::FieldDescriptor*> fields;
  o.GetReflection()->ListFields(o, &fields);
  for (const google::protobuf::FieldDescriptor* field : fields) {
    if (std::find(std::begin(kTrainRequestFields), std::end(kTrainRequestFields), field->name()) !=
        std::end(kTrainRequestFields)) {
      continue;
    }
    std::vector<std::string> values;
    if (field->is_repeated()) {
      for (int i = 0; i < o.GetReflection()->FieldSize(o, field); ++i) {
        values.push_back(FieldText(o, *field, i));
      }
    } else {
      values.push_back(FieldText(o, *field, -1));
    }
    out.overrides[field->name()] = absl::StrJoin(values, ",");
  }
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
