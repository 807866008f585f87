// The manifest of a model artefact (manifest.json, docs/MODEL_FORMAT.md):
// what a trained model is (architecture, inference options), what it knows
// of each training task (cursor thresholds, percentile tables,
// normalisation), how it was trained, and its JSON form. Reading and writing
// the artefact folder (checksums, atomic writes) is artefact.h. Value types
// and pure functions: thread-safe. No LibTorch.
#ifndef REDS_MODEL_MANIFEST_H_
#define REDS_MODEL_MANIFEST_H_

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "model/cursor.h"
#include "model/options.h"
#include "nlohmann/json.hpp"

namespace reds {

inline constexpr int kModelFormatVersion = 1;

class ConfidenceModel;  // model/confidence.h

// The artefact file that holds a model's confidence references.
inline constexpr char kConfidenceFile[] = "confidence.f32";

// What a trained model knows about one task of its training data.
struct TaskInfo {
  std::string name;
  std::vector<std::string> instructions;     // (m)
  std::vector<double> advance_thresholds;    // (m) T_k, percentile of s_k
  // (m) F_k, on `failure_signal`: percentiles of s_k (similarity) or of the
  // raw reward f(v, z_k) (reward) over the calibration experts labelled k.
  std::vector<double> failure_thresholds;
  FailureSignal failure_signal = FailureSignal::kSimilarity;
  // How the cursor dates a detected failure.
  FailureOnset failure_onset = FailureOnset::kRunStart;
  // Consecutive low steps before the cursor fails; 0 = the model's
  // InferenceOptions::failure_patience.
  int failure_patience = 0;
  // The percentiles the calibration chose (informational; the thresholds
  // above are what the cursor uses).
  double advance_percentile = 0.0;
  double failure_percentile = 0.0;
  // Score percentiles per subtask over the calibration experts:
  // (percentile, (m) thresholds) pairs, for cursor rules other than the
  // calibrated one (e.g. the paper's 75th percentile). May be empty.
  std::vector<std::pair<double, std::vector<double>>> score_percentiles;
  // The same for the other failure signals' values on the expert frames
  // labelled k: the raw reward f(v, z_k), and minus the failure head's logit
  // (models with a failure head). May be empty (older models).
  std::vector<std::pair<double, std::vector<double>>> reward_percentiles;
  std::vector<std::pair<double, std::vector<double>>> head_percentiles;
  // The table of a failure signal (score_percentiles for the similarity).
  using PercentileTable = std::vector<std::pair<double, std::vector<double>>>;
  PercentileTable& percentiles(FailureSignal signal);
  const PercentileTable& percentiles(FailureSignal signal) const;
  // Normalisation: normalized = (reward - reward_offset) / reward_scale, so
  // that expert episodes start near 0 and reach 1 (calibration.h).
  double reward_offset = 0.0;
  double reward_scale = 1.0;
  double max_expert_reward = 1.0;            // largest raw expert reward seen
};

// The manifest key of a failure signal's percentile table:
// "score_percentiles", "reward_percentiles" or "head_percentiles".
const char* PercentileTableKey(FailureSignal signal);
inline constexpr FailureSignal kFailureSignals[] = {
    FailureSignal::kSimilarity, FailureSignal::kReward, FailureSignal::kHead};

// The manifest of a model artefact (manifest.json).
struct ModelManifest {
  int format_version = 1;
  std::string created;                       // ISO-8601 UTC
  ArchitectureOptions architecture;
  InferenceOptions inference;
  std::vector<TaskInfo> tasks;
  // Normalisation for instructions that are not a training task (over all
  // tasks' experts).
  double reward_offset = 0.0;
  double reward_scale = 1.0;
  double max_expert_reward = 1.0;            // over all tasks
  std::string data_digest;                   // Dataset::digest() of the training data
  nlohmann::json training = nlohmann::json::object();  // train options, steps run
  // The final validation reward metrics (EPIC, precision per split:
  // evaluation.h), the manifest's "metrics" entry.
  nlohmann::json metrics = nlohmann::json::object();
  // The confidence signal's references and calibration (model/confidence.h;
  // the manifest's "confidence" entry and kConfidenceFile), or null: a model
  // trained before it existed, whose scores then carry no confidence.
  std::shared_ptr<const ConfidenceModel> confidence;
};

nlohmann::json ManifestToJson(const ModelManifest& manifest);
// INVALID_ARGUMENT for a malformed manifest (naming the field),
// FAILED_PRECONDITION for a format version this build does not read.
absl::StatusOr<ModelManifest> ManifestFromJson(const nlohmann::json& json);

}  // namespace reds

#endif  // REDS_MODEL_MANIFEST_H_
