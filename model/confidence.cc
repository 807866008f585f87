#include "model/confidence.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <limits>
#include <numeric>
#include <random>
#include <utility>

#include "absl/container/inlined_vector.h"
#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "model/reward_metrics.h"

namespace reds {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
// Bounds a manifest must respect (it is read from disk).
constexpr int kMaxDim = 1 << 16;
constexpr int kMaxNeighbours = 1024;
constexpr int64_t kMaxReferences = 1 << 20;
constexpr int kMaxHeldOut = std::numeric_limits<int>::max();

// Values at evenly spaced quantiles 0 %, ..., 100 % (count points; NaN
// values skipped; empty when none is left).
std::vector<double> Quantiles(std::vector<double> values, int count) {
  values.erase(std::remove_if(values.begin(), values.end(), [](double v) { return std::isnan(v); }),
               values.end());
  std::vector<double> out;
  if (values.empty() || count < 2) return out;
  // metrics.h's percentiles: the same linear interpolation as numpy.
  std::vector<double> qs;
  qs.reserve(static_cast<size_t>(count));
  for (int i = 0; i < count; ++i) qs.push_back(100.0 * i / (count - 1));
  return Percentiles(std::move(values), qs);
}

Eigen::VectorXf Unit(const float* v, int dim) {
  Eigen::VectorXf unit = Eigen::Map<const Eigen::VectorXf>(v, dim);
  const float norm = unit.norm();
  if (norm > 0.0f) unit /= norm;
  return unit;
}

absl::Status QuantilesFromJson(const nlohmann::json& json, const char* what,
                               std::vector<double>* out) {
  if (!json.is_array() || json.size() == 1 || json.size() > 100000) {
    return absl::InvalidArgumentError(
        absl::StrCat("manifest: confidence: ", what, " must be an array of 0 or 2+ numbers"));
  }
  out->clear();
  for (const auto& v : json) {
    if (!v.is_number() || !std::isfinite(v.get<double>()) ||
        (!out->empty() && v.get<double>() < out->back())) {
      return absl::InvalidArgumentError(
          absl::StrCat("manifest: confidence: ", what, " must be finite and ascending"));
    }
    out->push_back(v.get<double>());
  }
  return absl::OkStatus();
}

absl::StatusOr<int> IntField(const nlohmann::json& json, const char* key, int lo, int hi) {
  if (!json.contains(key) || !json[key].is_number_integer() || json[key].get<int64_t>() < lo || json[key].get<int64_t>() > hi) {
    return absl::InvalidArgumentError(
        absl::StrCat("manifest: confidence: '", key, "' must be an integer in [", lo, ", ", hi, "]"));
  }
  return json[key].get<int>();
}

}  // namespace

ConfidenceModel::ConfidenceModel(int dim, int neighbours, std::vector<Task> tasks,
                                 std::vector<double> pooled_quantiles)
    : dim_(dim),
      neighbours_(std::max(1, neighbours)),
      tasks_(std::move(tasks)),
      pooled_quantiles_(std::move(pooled_quantiles)) {}

int ConfidenceModel::TaskIndex(const std::string& name) const {
  for (size_t i = 0; i < tasks_.size(); ++i) {
    if (tasks_[i].name == name) return static_cast<int>(i);
  }
  return -1;
}

double ConfidenceModel::Novelty(int task, int subtask, const float* v) const {
  // On every scored window: no copy of v, and no allocation once a thread's
  // buffer has grown (up to 8 neighbours); cosines are one matrix-vector
  // product scaled by 1 / |v| (rows are unit).
  const Eigen::Map<const Eigen::VectorXf> x(v, dim_);
  const float norm = x.norm();
  const float inv_norm = norm > 0.0f ? 1.0f / norm : 0.0f;
  // The `neighbours_` largest cosines seen, kept sorted descending.
  absl::InlinedVector<float, 9> best;
  thread_local Eigen::VectorXf cosines;
  const auto scan = [&](const Matrix& references) {
    if (references.rows() == 0) return;
    cosines.resize(references.rows());
    cosines.noalias() = references * x;
    for (Eigen::Index r = 0; r < references.rows(); ++r) {
      const float c = cosines[r] * inv_norm;
      if (static_cast<int>(best.size()) == neighbours_ && c <= best.back()) continue;
      best.insert(std::upper_bound(best.begin(), best.end(), c, std::greater<float>()), c);
      if (static_cast<int>(best.size()) > neighbours_) best.pop_back();
    }
  };
  const bool known_task = task >= 0 && task < static_cast<int>(tasks_.size());
  const Task* t = known_task ? &tasks_[static_cast<size_t>(task)] : nullptr;
  if (t != nullptr && subtask >= 0 && subtask < static_cast<int>(t->references.size()) &&
      t->references[static_cast<size_t>(subtask)].rows() > 0) {
    scan(t->references[static_cast<size_t>(subtask)]);
  } else if (t != nullptr) {
    for (const Matrix& m : t->references) scan(m);
  } else {
    for (const Task& each : tasks_) {
      for (const Matrix& m : each.references) scan(m);
    }
  }
  if (best.empty()) return kNaN;
  double sum = 0.0;
  for (float c : best) sum += c;
  return 1.0 - sum / static_cast<double>(best.size());
}

double ConfidenceModel::Confidence(int task, double novelty) const {
  const std::vector<double>& q = task >= 0 && task < static_cast<int>(tasks_.size())
                                     ? tasks_[static_cast<size_t>(task)].quantiles
                                     : pooled_quantiles_;
  if (q.size() < 2 || std::isnan(novelty)) return kNaN;
  if (novelty < q.front()) return 1.0;
  if (novelty >= q.back()) return 0.0;
  // The largest i with q[i] <= novelty (< q.back(), so i + 1 exists).
  const size_t i = static_cast<size_t>(std::upper_bound(q.begin(), q.end(), novelty) - q.begin()) - 1;
  const double span = q[i + 1] - q[i];
  const double frac = span > 0 ? (novelty - q[i]) / span : 0.0;
  const double below = (static_cast<double>(i) + frac) / static_cast<double>(q.size() - 1);
  return std::clamp(1.0 - below, 0.0, 1.0);
}

nlohmann::json ConfidenceModel::MetadataJson(const std::string& file_name) const {
  nlohmann::json tasks = nlohmann::json::array();
  for (const Task& t : tasks_) {
    nlohmann::json counts = nlohmann::json::array();
    for (const Matrix& m : t.references) counts.push_back(m.rows());
    tasks.push_back({{"task", t.name},
                     {"references", counts},
                     {"quantiles", t.quantiles},
                     {"source", t.source},
                     {"held_out_windows", t.held_out_windows}});
  }
  return {{"file", file_name},
          {"dim", dim_},
          {"neighbours", neighbours_},
          {"tasks", tasks},
          {"pooled_quantiles", pooled_quantiles_}};
}

std::string ConfidenceModel::DataBytes() const {
  std::string bytes;
  for (const Task& t : tasks_) {
    for (const Matrix& m : t.references) {
      bytes.append(reinterpret_cast<const char*>(m.data()),
                   static_cast<size_t>(m.size()) * sizeof(float));
    }
  }
  return bytes;
}

absl::StatusOr<ConfidenceModel> ConfidenceModel::Parse(const nlohmann::json& metadata,
                                                       const std::string& bytes) {
  if (!metadata.is_object()) {
    return absl::InvalidArgumentError("manifest: confidence must be an object");
  }
  absl::StatusOr<int> dim = IntField(metadata, "dim", 1, kMaxDim);
  if (!dim.ok()) return dim.status();
  absl::StatusOr<int> neighbours = IntField(metadata, "neighbours", 1, kMaxNeighbours);
  if (!neighbours.ok()) return neighbours.status();
  if (!metadata.contains("tasks") || !metadata["tasks"].is_array()) {
    return absl::InvalidArgumentError("manifest: confidence: 'tasks' must be an array");
  }
  std::vector<double> pooled;
  if (metadata.contains("pooled_quantiles")) {
    absl::Status s = QuantilesFromJson(metadata["pooled_quantiles"], "pooled_quantiles", &pooled);
    if (!s.ok()) return s;
  }
  std::vector<Task> tasks;
  int64_t total_rows = 0;
  for (const auto& entry : metadata["tasks"]) {
    if (!entry.is_object() || !entry.contains("task") || !entry["task"].is_string() ||
        !entry.contains("references") || !entry["references"].is_array()) {
      return absl::InvalidArgumentError(
          "manifest: confidence: every task needs a 'task' name and 'references' counts");
    }
    Task t;
    t.name = entry["task"].get<std::string>();
    for (const auto& count : entry["references"]) {
      if (!count.is_number_integer() || count.get<int64_t>() < 0 ||
          count.get<int64_t>() > kMaxReferences) {
        return absl::InvalidArgumentError(absl::StrCat(
            "manifest: confidence: task '", t.name, "': reference counts must be integers in [0, ",
            kMaxReferences, "]"));
      }
      total_rows += count.get<int64_t>();
      if (total_rows > kMaxReferences) {
        return absl::InvalidArgumentError("manifest: confidence: too many references");
      }
      t.references.emplace_back(count.get<int64_t>(), *dim);
    }
    if (entry.contains("quantiles")) {
      absl::Status s = QuantilesFromJson(entry["quantiles"], "quantiles", &t.quantiles);
      if (!s.ok()) return s;
    }
    if (entry.contains("source") && entry["source"].is_string()) {
      t.source = entry["source"].get<std::string>();
    }
    if (entry.contains("held_out_windows")) {
      absl::StatusOr<int> held_out = IntField(entry, "held_out_windows", 0, kMaxHeldOut);
      if (!held_out.ok()) return held_out.status();
      t.held_out_windows = *held_out;
    }
    tasks.push_back(std::move(t));
  }
  const size_t expected = static_cast<size_t>(total_rows) * static_cast<size_t>(*dim) * sizeof(float);
  if (bytes.size() != expected) {
    return absl::DataLossError(absl::StrCat("confidence references: ", bytes.size(),
                                            " bytes, the manifest describes ", expected));
  }
  size_t offset = 0;
  for (Task& t : tasks) {
    for (Matrix& m : t.references) {
      const size_t n = static_cast<size_t>(m.size()) * sizeof(float);
      if (n > 0) std::memcpy(m.data(), bytes.data() + offset, n);
      offset += n;
      if (!m.allFinite()) return absl::DataLossError("confidence references: a value is not finite");
    }
  }
  return ConfidenceModel(*dim, *neighbours, std::move(tasks), std::move(pooled));
}

absl::StatusOr<ConfidenceModel> FitConfidence(const std::vector<ConfidenceFitTask>& tasks,
                                              const ConfidenceOptions& options) {
  if (options.references < 1 || options.neighbours < 1 || options.quantiles < 2) {
    return absl::InvalidArgumentError(
        "confidence: references and neighbours must be >= 1, quantiles >= 2");
  }
  int dim = -1;
  for (const ConfidenceFitTask& task : tasks) {
    if (task.num_subtasks < 1) {
      return absl::InvalidArgumentError(absl::StrCat("confidence: task '", task.task, "' has no subtask"));
    }
    if (task.fit.size() != task.fit_labels.size() ||
        task.held_out.size() != task.held_out_subtasks.size()) {
      return absl::InvalidArgumentError(
          absl::StrCat("confidence: task '", task.task, "': windows and labels differ in number"));
    }
    for (const auto* list : {&task.fit, &task.held_out}) {
      for (const std::vector<float>& v : *list) {
        if (dim < 0) dim = static_cast<int>(v.size());
        if (static_cast<int>(v.size()) != dim || dim == 0) {
          return absl::InvalidArgumentError("confidence: windows of different or zero width");
        }
      }
    }
    for (const auto* labels : {&task.fit_labels, &task.held_out_subtasks}) {
      for (int l : *labels) {
        if (l < 0 || l >= task.num_subtasks) {
          return absl::InvalidArgumentError(
              absl::StrCat("confidence: task '", task.task, "': subtask ", l, " out of range"));
        }
      }
    }
  }
  if (dim < 0) return absl::InvalidArgumentError("confidence: no window to fit on");
  if (dim > kMaxDim) return absl::InvalidArgumentError("confidence: windows too wide");

  // References: a seeded random choice per subtask; with no held-out window
  // a fifth of each subtask's windows stays out to calibrate on.
  std::vector<ConfidenceModel::Task> fitted;
  std::vector<std::vector<std::pair<int, const std::vector<float>*>>> calibration(tasks.size());
  for (size_t ti = 0; ti < tasks.size(); ++ti) {
    const ConfidenceFitTask& task = tasks[ti];
    std::mt19937_64 rng(options.seed + 0x9E3779B97F4A7C15ull * (ti + 1));
    ConfidenceModel::Task t;
    t.name = task.task;
    const bool held_out = !task.held_out.empty();
    for (int k = 0; k < task.num_subtasks; ++k) {
      std::vector<size_t> rows;
      for (size_t i = 0; i < task.fit.size(); ++i) {
        if (task.fit_labels[i] == k) rows.push_back(i);
      }
      std::shuffle(rows.begin(), rows.end(), rng);
      size_t keep = std::min(rows.size(), static_cast<size_t>(options.references));
      if (!held_out && rows.size() >= 2) keep = std::min(keep, rows.size() - (rows.size() + 4) / 5);
      ConfidenceModel::Matrix m(static_cast<Eigen::Index>(keep), dim);
      for (size_t r = 0; r < keep; ++r) {
        m.row(static_cast<Eigen::Index>(r)) = Unit(task.fit[rows[r]].data(), dim).transpose();
      }
      t.references.push_back(std::move(m));
      if (!held_out) {
        for (size_t r = keep; r < rows.size(); ++r) calibration[ti].emplace_back(k, &task.fit[rows[r]]);
      }
    }
    if (held_out) {
      for (size_t i = 0; i < task.held_out.size(); ++i) {
        calibration[ti].emplace_back(task.held_out_subtasks[i], &task.held_out[i]);
      }
    }
    t.source = held_out ? "validation" : (calibration[ti].empty() ? "none" : "training");
    t.held_out_windows = static_cast<int>(calibration[ti].size());
    fitted.push_back(std::move(t));
  }
  // Novelties of the calibration windows against the references serving
  // will use: the subtask's for the task, every reference for the pool.
  ConfidenceModel references(dim, options.neighbours, fitted, {});
  std::vector<double> pooled;
  for (size_t ti = 0; ti < tasks.size(); ++ti) {
    std::vector<double> novelties;
    for (const auto& [subtask, v] : calibration[ti]) {
      novelties.push_back(references.Novelty(static_cast<int>(ti), subtask, v->data()));
      pooled.push_back(references.Novelty(-1, 0, v->data()));
    }
    fitted[ti].quantiles = Quantiles(std::move(novelties), options.quantiles);
  }
  return ConfidenceModel(dim, options.neighbours, std::move(fitted),
                         Quantiles(std::move(pooled), options.quantiles));
}

}  // namespace reds
