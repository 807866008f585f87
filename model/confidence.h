// The confidence signal: how familiar a window looks to the model, returned
// with every reward so that a user can tell when the reward does not know
// (a state unlike any expert state of the inferred subtask, a visual change,
// a task the model never saw).
//
// For every task of the training data and each of its subtasks the model
// keeps up to `references` L2-normalised video representations v_t of
// training expert windows labelled with that subtask (outside failure
// phases), chosen at random with a fixed seed. A window's *novelty* is the
// mean cosine distance (1 - cos) of its v_t to its `neighbours` nearest
// references of the inferred subtask (of every subtask of every task, pooled,
// when its instructions are no training task). Its *confidence* is the share
// of held-out expert windows (the validation split; the training experts left
// out of the references when there is none) whose novelty is at least as
// large: 1 for a window as familiar as the most familiar held-out expert
// window, 0.05 for one less familiar than 95 % of them, 0 beyond all of them.
// docs/TRAINING.md, "Confidence".
//
// Pure arithmetic (Eigen), no LibTorch; a ConfidenceModel is immutable after
// construction and thread-safe.
#ifndef REDS_MODEL_CONFIDENCE_H_
#define REDS_MODEL_CONFIDENCE_H_

#include <cstdint>
#include <string>
#include <vector>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"

namespace reds {

struct ConfidenceOptions {
  int references = 256;  // per subtask, at most
  int neighbours = 3;    // nearest references averaged into the novelty
  int quantiles = 101;   // stored points of the held-out novelty distribution
  uint64_t seed = 0;     // which training windows become references
};

// One task's windows for fitting.
struct ConfidenceFitTask {
  std::string task;
  int num_subtasks = 0;
  // Training expert windows outside failure phases: v_t and its label.
  std::vector<std::vector<float>> fit;
  std::vector<int> fit_labels;
  // Held-out expert windows: v_t and the subtask inference named (the
  // reference set that serving will compare it with).
  std::vector<std::vector<float>> held_out;
  std::vector<int> held_out_subtasks;
};

class ConfidenceModel {
 public:
  using Matrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

  struct Task {
    std::string name;
    std::vector<Matrix> references;  // (m) each (n_k, dim), rows unit length
    // Novelty of the held-out expert windows at evenly spaced quantiles
    // (0 %, ..., 100 %), ascending.
    std::vector<double> quantiles;
    std::string source;              // "validation" or "training"
    int held_out_windows = 0;
  };

  ConfidenceModel(int dim, int neighbours, std::vector<Task> tasks,
                  std::vector<double> pooled_quantiles);

  int dim() const { return dim_; }
  int neighbours() const { return neighbours_; }
  const std::vector<Task>& tasks() const { return tasks_; }
  // Index of a task in tasks(), -1 if the model keeps none for it.
  int TaskIndex(const std::string& name) const;

  // Novelty of a window's v_t (dim() floats, any length) against subtask
  // `subtask` of task `task` (index into tasks()), or against every
  // reference when task < 0 or the subtask has none.
  double Novelty(int task, int subtask, const float* v) const;
  // The share of held-out expert windows (of `task`, or of every task when
  // task < 0) at least as novel as `novelty`, interpolated between the
  // stored quantiles: in [0, 1].
  double Confidence(int task, double novelty) const;

  // The manifest entry ("confidence") and the data file's bytes (float32
  // rows, little-endian, tasks in order, subtasks in order).
  nlohmann::json MetadataJson(const std::string& file_name) const;
  std::string DataBytes() const;
  // The inverse; INVALID_ARGUMENT for a malformed entry, DATA_LOSS when the
  // bytes do not hold what it describes.
  static absl::StatusOr<ConfidenceModel> Parse(const nlohmann::json& metadata,
                                               const std::string& bytes);

 private:
  int dim_;
  int neighbours_;
  std::vector<Task> tasks_;
  std::vector<double> pooled_quantiles_;
};

// References and held-out quantiles for every task. INVALID_ARGUMENT for
// inconsistent input (a vector of the wrong width, a label out of range, no
// window at all); a task without held-out windows is calibrated on the
// training windows that did not become references (source "training").
absl::StatusOr<ConfidenceModel> FitConfidence(const std::vector<ConfidenceFitTask>& tasks,
                                              const ConfidenceOptions& options);

}  // namespace reds

#endif  // REDS_MODEL_CONFIDENCE_H_
