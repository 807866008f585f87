// The manifest's types and JSON form (see manifest.h).
#include "model/manifest.h"

#include "absl/strings/str_cat.h"
#include "model/confidence.h"
#include "model/names.h"
#include "model/status_macros.h"

namespace reds {

const char* PercentileTableKey(FailureSignal signal) {
  switch (signal) {
    case FailureSignal::kReward:
      return "reward_percentiles";
    case FailureSignal::kHead:
      return "head_percentiles";
    case FailureSignal::kSimilarity:
      break;
  }
  return "score_percentiles";
}

TaskInfo::PercentileTable& TaskInfo::percentiles(FailureSignal signal) {
  switch (signal) {
    case FailureSignal::kReward:
      return reward_percentiles;
    case FailureSignal::kHead:
      return head_percentiles;
    case FailureSignal::kSimilarity:
      break;
  }
  return score_percentiles;
}

const TaskInfo::PercentileTable& TaskInfo::percentiles(FailureSignal signal) const {
  return const_cast<TaskInfo*>(this)->percentiles(signal);
}

namespace {

constexpr char kFormatName[] = "reds-model";

// [{"percentile": q, "thresholds": [...]}, ...]
nlohmann::json PercentilesToJson(const std::vector<std::pair<double, std::vector<double>>>& table) {
  nlohmann::json out = nlohmann::json::array();
  for (const auto& [q, values] : table) out.push_back({{"percentile", q}, {"thresholds", values}});
  return out;
}

nlohmann::json TaskToJson(const TaskInfo& task) {
  nlohmann::json out = {{"name", task.name},
          {"instructions", task.instructions},
          {"advance_thresholds", task.advance_thresholds},
          {"failure_thresholds", task.failure_thresholds},
          {"failure_signal", FailureSignalName(task.failure_signal)},
          {"failure_onset", FailureOnsetName(task.failure_onset)},
          {"failure_patience", task.failure_patience},
          {"advance_percentile", task.advance_percentile},
          {"failure_percentile", task.failure_percentile},
          {"reward_offset", task.reward_offset},
          {"reward_scale", task.reward_scale},
          {"max_expert_reward", task.max_expert_reward}};
  for (FailureSignal signal : kFailureSignals) {
    out[PercentileTableKey(signal)] = PercentilesToJson(task.percentiles(signal));
  }
  return out;
}

}  // namespace

nlohmann::json ManifestToJson(const ModelManifest& manifest) {
  nlohmann::json tasks = nlohmann::json::array();
  for (const TaskInfo& task : manifest.tasks) tasks.push_back(TaskToJson(task));
  nlohmann::json json = {{"format", kFormatName},
          {"format_version", manifest.format_version},
          {"created", manifest.created},
          {"architecture", ToJson(manifest.architecture)},
          {"inference", ToJson(manifest.inference)},
          {"tasks", tasks},
          {"reward_offset", manifest.reward_offset},
          {"reward_scale", manifest.reward_scale},
          {"max_expert_reward", manifest.max_expert_reward},
          {"data_digest", manifest.data_digest},
          {"training", manifest.training},
          {"metrics", manifest.metrics}};
  if (manifest.confidence != nullptr) json["confidence"] = manifest.confidence->MetadataJson(kConfidenceFile);
  return json;
}

namespace {

// An integer of the manifest at `key` (or `fallback` when absent), checked
// by JsonFitsInt before the conversion.
absl::StatusOr<int> IntAt(const nlohmann::json& j, const char* key, int fallback) {
  auto it = j.find(key);
  if (it == j.end()) return fallback;
  if (!JsonFitsInt(*it)) {
    return absl::InvalidArgumentError(absl::StrCat("manifest: ", key, " must be an integer"));
  }
  return it->get<int>();
}

}  // namespace

absl::StatusOr<ModelManifest> ManifestFromJson(const nlohmann::json& json) {
  ModelManifest m;
  try {
    if (!json.is_object() || json.value("format", "") != kFormatName) {
      return absl::InvalidArgumentError("manifest: not a reds-model manifest");
    }
    if (!json.contains("format_version")) json.at("format_version");  // the library's error
    ASSIGN_OR_RETURN(m.format_version, IntAt(json, "format_version", 0));
    if (m.format_version != kModelFormatVersion) {
      return absl::FailedPreconditionError(
          absl::StrCat("manifest: unsupported model format version ", m.format_version,
                       " (this build reads version ", kModelFormatVersion, ")"));
    }
    m.created = json.value("created", "");
    ASSIGN_OR_RETURN(m.architecture, ArchitectureOptionsFromJson(json.at("architecture")));
    ASSIGN_OR_RETURN(m.inference, InferenceOptionsFromJson(json.value("inference", nlohmann::json::object())));
    for (const auto& t : json.at("tasks")) {
      TaskInfo task;
      task.name = t.at("name").get<std::string>();
      task.instructions = t.at("instructions").get<std::vector<std::string>>();
      task.advance_thresholds = t.value("advance_thresholds", std::vector<double>{});
      task.failure_thresholds = t.value("failure_thresholds", std::vector<double>{});
      task.max_expert_reward = t.value("max_expert_reward", 1.0);
      // Manifests before the offset existed divided by the expert maximum.
      task.reward_offset = t.value("reward_offset", 0.0);
      task.reward_scale = t.value("reward_scale", task.max_expert_reward);
      ASSIGN_OR_RETURN(task.failure_patience, IntAt(t, "failure_patience", 0));
      task.advance_percentile = t.value("advance_percentile", 0.0);
      task.failure_percentile = t.value("failure_percentile", 0.0);
      // Older manifests: the similarity signal, no reward percentiles.
      const std::string signal = t.value("failure_signal", "similarity");
      if (!ParseFailureSignal(signal, &task.failure_signal)) {
        return QuotingError(absl::StatusCode::kInvalidArgument,
                            absl::StrCat("manifest: task ", task.name,
                                         ": failure_signal must be similarity, reward or head, not '"),
                            signal, "'");
      }
      // Older manifests dated every failure at the start of its low run.
      const std::string onset = t.value("failure_onset", "run_start");
      if (!ParseFailureOnset(onset, &task.failure_onset)) {
        return QuotingError(absl::StatusCode::kInvalidArgument,
                            absl::StrCat("manifest: task ", task.name,
                                         ": failure_onset must be run_start or peak, not '"),
                            onset, "'");
      }
      const size_t m_sub = task.instructions.size();
      for (FailureSignal table_signal : kFailureSignals) {
        const char* key = PercentileTableKey(table_signal);
        TaskInfo::PercentileTable& table = task.percentiles(table_signal);
        for (const auto& row : t.value(key, nlohmann::json::array())) {
          auto values = row.at("thresholds").get<std::vector<double>>();
          if (values.size() != m_sub) {
            return absl::InvalidArgumentError(absl::StrCat("manifest: ", key, " of task ", task.name,
                                                           " do not match its subtasks"));
          }
          table.emplace_back(row.at("percentile").get<double>(), std::move(values));
        }
      }
      if (!(task.reward_scale > 0) || task.failure_patience < 0) {
        return absl::InvalidArgumentError("manifest: task " + task.name +
                                          " needs reward_scale > 0 and failure_patience >= 0");
      }
      if (task.name.empty() || m_sub == 0) {
        return absl::InvalidArgumentError("manifest: a task needs a name and instructions");
      }
      for (const std::string& s : task.instructions) {
        if (s.empty()) return absl::InvalidArgumentError("manifest: empty instruction in task " + task.name);
      }
      if (task.failure_signal == FailureSignal::kHead && !m.architecture.failure_head) {
        return absl::InvalidArgumentError("manifest: task " + task.name +
                                          " detects failures with a failure head the network lacks");
      }
      if ((!task.advance_thresholds.empty() && task.advance_thresholds.size() != m_sub) ||
          (!task.failure_thresholds.empty() && task.failure_thresholds.size() != m_sub)) {
        return absl::InvalidArgumentError("manifest: thresholds of task " + task.name +
                                          " do not match its subtasks");
      }
      m.tasks.push_back(std::move(task));
    }
    m.max_expert_reward = json.value("max_expert_reward", 1.0);
    m.reward_offset = json.value("reward_offset", 0.0);
    m.reward_scale = json.value("reward_scale", m.max_expert_reward);
    if (!(m.reward_scale > 0)) return absl::InvalidArgumentError("manifest: reward_scale must be > 0");
    m.data_digest = json.value("data_digest", "");
    m.training = json.value("training", nlohmann::json::object());
    m.metrics = json.value("metrics", nlohmann::json::object());
    // The confidence references need their data file: ReadModelManifest
    // reads them; here only the entry's shape is checked.
    if (json.contains("confidence") && !json["confidence"].is_object()) {
      return absl::InvalidArgumentError("manifest: confidence must be an object");
    }
  } catch (const nlohmann::json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat("manifest: ", e.what()));
  }
  return m;
}

}  // namespace reds
