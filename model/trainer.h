// Training REDS models: from segmented demonstrations (and optionally
// relabelled rollouts) to a model artefact folder, calibrated
// (calibration.h; Recalibrate redoes it for a saved model). Runs on the calling
// thread (LibTorch uses TrainOptions::threads intra-op threads); reports
// progress through a callback. Not reentrant per output folder.
#ifndef REDS_MODEL_TRAINER_H_
#define REDS_MODEL_TRAINER_H_

#include <functional>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/dataset.h"
#include "model/options.h"
#include "nlohmann/json.hpp"

namespace reds {

struct TrainProgress {
  int step = 0;
  int total_steps = 0;
  double lr = 0.0;
  double loss = 0.0;          // total of the terms run this step
  double epic = 0.0;          // each term (0 when not run this step)
  double progressive = 0.0;
  double contrastive = 0.0;
  double failure_ranking = 0.0;  // the failure ranking term, when it ran
  double failure_head = 0.0;     // the failure head's logistic loss, when it ran
  double steps_per_second = 0.0;
  // Where this step's time went (milliseconds): loading and augmenting
  // frames, the forward pass (encoder included), backward and update.
  double data_ms = 0.0;
  double forward_ms = 0.0;
  double backward_ms = 0.0;
  int windows = 0;            // windows in this step's batch
  int frames = 0;             // distinct frame instances encoded
  double eta_seconds = 0.0;
  // Set on validation steps.
  bool validated = false;
  double val_epic = 0.0;
  double val_precision = 0.0;
};

struct TrainResult {
  int steps_run = 0;
  bool stopped_early = false;
  int best_step = 0;
  nlohmann::json metrics;     // final validation reward metrics (ModelManifest::metrics)
};

using ProgressCallback = std::function<void(const TrainProgress&)>;
// Logs one line per call through glog: step, losses, steps/s, ETA.
ProgressCallback LogProgress();

// Trains on `data` and writes the artefact to `out_dir` atomically. With
// train.init_model set, starts from that model (its architecture wins over
// `arch`). `cancel` (optional) is polled between steps: CANCELLED if it
// returns true. INVALID_ARGUMENT for bad options or data that does not fit
// the architecture (camera names, frame size).
absl::StatusOr<TrainResult> Train(const Dataset& data, const ArchitectureOptions& arch,
                                  const TrainOptions& train, const InferenceOptions& inference,
                                  const std::string& out_dir,
                                  const ProgressCallback& progress = LogProgress(),
                                  const std::function<bool()>& cancel = nullptr);

}  // namespace reds

#endif  // REDS_MODEL_TRAINER_H_
