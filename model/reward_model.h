// Inference with a trained REDS model: start here. A RewardModel is loaded
// from a model artefact folder (see artefact.h / docs/MODEL_FORMAT.md; its
// manifest in manifest.h), is
// immutable after loading and is shared (shared_ptr<const RewardModel>) by
// every request and session that uses it. A StreamSession holds the per-
// episode state (recent frame embeddings, optional monotonic subtask cursor)
// so that each new step encodes only its new frames.
//
// Thread safety: RewardModel is thread-safe (all methods const, no mutable
// state). A StreamSession is not synchronised: one caller at a time.
//
// This header does not include LibTorch.
#ifndef REDS_MODEL_REWARD_MODEL_H_
#define REDS_MODEL_REWARD_MODEL_H_

#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/cursor.h"
#include "model/manifest.h"
#include "model/options.h"
#include "opencv2/core.hpp"

namespace reds {

// One step's frames: one RGB image (CV_8UC3, R-G-B order, frame_size x
// frame_size) per camera, in the model's camera order.
using StepFrames = std::vector<cv::Mat>;

// Precomputed subtask embeddings z_0..z_{m-1} for a list of instructions,
// plus the thresholds and normalisation constant when they are known.
class Subtasks {
 public:
  virtual ~Subtasks() = default;
  virtual const std::vector<std::string>& instructions() const = 0;
  int size() const { return static_cast<int>(instructions().size()); }
  // Empty when the instructions are not a task of the training data.
  virtual const std::vector<double>& advance_thresholds() const = 0;
  virtual const std::vector<double>& failure_thresholds() const = 0;
  virtual double max_expert_reward() const = 0;
  // normalized_reward = (reward - reward_offset()) / reward_scale().
  virtual double reward_offset() const = 0;
  virtual double reward_scale() const = 0;  // > 0
  // Failure patience of this task's calibrated cursor; 0 = the model's.
  virtual int failure_patience() const = 0;
  // What this task's failure thresholds apply to (TaskInfo::failure_signal).
  virtual FailureSignal failure_signal() const = 0;
  // How this task's cursor dates a failure (TaskInfo::failure_onset).
  virtual FailureOnset failure_onset() const = 0;
  // Thresholds at a stored score percentile (see TaskInfo), or empty.
  std::vector<double> ThresholdsAt(double percentile) const {
    return SignalThresholdsAt(FailureSignal::kSimilarity, percentile);
  }
  // The same for the stored percentiles of any failure signal, or empty.
  virtual std::vector<double> SignalThresholdsAt(FailureSignal signal, double percentile) const = 0;
};

struct StepScore {
  int subtask = 0;                 // inferred subtask i_hat (or the cursor)
  double reward = 0.0;             // raw f(v, z_i_hat)
  double normalized_reward = 0.0;  // (reward - offset) / scale, see TaskInfo
  std::vector<double> similarity;  // (m) (cos(v_t, z_i) + 1) / 2
  std::vector<double> score;       // (m) similarity + eta * (m - 1 - i)
  // (m) raw f(v, z_i) for every subtask and, for a model with a failure head,
  // its logit g(v, z_i) that the window is in a failure phase of subtask i
  // (sigmoid = probability); when asked for (SessionOptions::subtask_rewards)
  // or needed by the cursor's failure signal; empty otherwise.
  std::vector<double> subtask_rewards;
  std::vector<double> failure_logits;
  bool failed = false;             // cursor sessions: failure detected
  // How familiar the window looks (model/confidence.h): its novelty (mean
  // cosine distance of v_t to the nearest training expert windows of the
  // inferred subtask) and its confidence (the share of held-out expert
  // windows at least as novel, in [0, 1]). NaN for a model without
  // confidence references.
  double novelty = std::numeric_limits<double>::quiet_NaN();
  double confidence = std::numeric_limits<double>::quiet_NaN();
  // The video representation v_t (D floats) when asked for
  // (SessionOptions::embeddings, ScoreEpisode only); empty otherwise.
  std::vector<float> embedding;
};

// Timings of one batched call, for the server's breakdown.
struct ScoreTiming {
  double encode_ms = 0.0;    // frame encoder on the new frames
  double temporal_ms = 0.0;  // transformer, similarity and reward head
  int frames_encoded = 0;
  int windows = 0;
};

struct SessionOptions {
  // Monotonic cursor: the subtask only advances, one at a time, when the next
  // subtask wins and clears its threshold (REDS_SPEC.md "Inference").
  bool monotonic = false;
  // Also compute the reward of every subtask (StepScore::subtask_rewards)
  // and, with a failure head, every failure logit: one head row per subtask
  // instead of one per window.
  bool subtask_rewards = false;
  // ScoreEpisode: also return every window's v_t (StepScore::embedding), for
  // fitting the confidence references. Ignored by stream steps.
  bool embeddings = false;
};

// The per-subtask values a cursor with failure signal `signal` reads from one
// step besides its scores (SubtaskCursor::Update): the rewards, the negated
// failure logits, or nothing for the similarity.
std::vector<double> FailureSignalValues(const StepScore& step, FailureSignal signal);

class StreamSession;

// How a model is prepared for serving when it is loaded.
struct LoadOptions {
  // Small batches (stream steps, a few sessions) run a packed forward of the
  // temporal model and head (weights packed once here). false: LibTorch's
  // forward for every batch, the reference the benchmarks compare against.
  // On a CPU with neither AVX-512F nor AVX2 + FMA the packed forward is off
  // whatever this says.
  bool packed_forward = true;
  // The packed forward's weights: "" = the manifest's
  // inference.weight_precision, else "fp32" or "bf16" (INVALID_ARGUMENT
  // otherwise; FAILED_PRECONDITION for "bf16" on a CPU without the packed
  // forward, where it cannot be served).
  std::string weight_precision;
};

class RewardModel {
 public:
  // Loads and verifies an artefact folder (format version, checksums).
  // NOT_FOUND if missing; DATA_LOSS for truncated or corrupt files;
  // FAILED_PRECONDITION for an unsupported format version; INVALID_ARGUMENT
  // for a malformed manifest.
  static absl::StatusOr<std::shared_ptr<const RewardModel>> Load(const std::string& dir,
                                                                 const LoadOptions& options = {});

  virtual ~RewardModel() = default;
  virtual const ModelManifest& manifest() const = 0;
  // The forward that serves small batches: "packed fp32 (avx512)", "packed
  // bf16 (avx2)" (precision and kernel set), ... or "libtorch" (LoadOptions).
  virtual std::string serving_forward() const = 0;
  const ArchitectureOptions& architecture() const { return manifest().architecture; }
  int window() const { return architecture().window; }
  int num_cameras() const { return static_cast<int>(architecture().cameras.size()); }

  // Subtasks of a task of the training data (with its thresholds), NOT_FOUND
  // for an unknown task.
  virtual absl::StatusOr<std::shared_ptr<const Subtasks>> TaskSubtasks(
      const std::string& task) const = 0;
  // Subtasks from instructions (any text; a known task's thresholds are used
  // when the instructions match it exactly). INVALID_ARGUMENT if empty or an
  // instruction is empty.
  virtual absl::StatusOr<std::shared_ptr<const Subtasks>> MakeSubtasks(
      const std::vector<std::string>& instructions) const = 0;

  // Scores the window of steps ending at every step of an episode
  // (frames[t] = step t), in batches of `batch_size` windows. Steps before
  // the first are padded by repeating the first frame. With
  // options.monotonic the subtask of each step comes from a cursor run over
  // the episode (exactly what a monotonic StreamSession returns); otherwise
  // from the per-window argmax. INVALID_ARGUMENT for a wrong camera count or
  // frame size (naming the step).
  virtual absl::StatusOr<std::vector<StepScore>> ScoreEpisode(
      const std::vector<StepFrames>& frames, const Subtasks& subtasks,
      int batch_size = 64, ScoreTiming* timing = nullptr,
      const SessionOptions& options = SessionOptions()) const = 0;

  // One stream step for many sessions at once: encodes each item's new
  // frames in one encoder batch, then scores every session's window in one
  // transformer batch. Sessions must come from this model and be distinct.
  // Per-item problems (bad frames) are reported in results[i] and do not
  // affect the other items; the returned status is for the call as a whole.
  // A failed forward pass (INTERNAL; never an exception) fails every valid
  // item of the call and changes no session: each session's new window and
  // cursor are committed only after the whole pass succeeded, so its next
  // step scores as if the failed one had never been sent.
  struct StreamStep {
    StreamSession* session = nullptr;
    const StepFrames* frames = nullptr;
  };
  virtual absl::Status ScoreStreamSteps(const std::vector<StreamStep>& steps,
                                        std::vector<absl::StatusOr<StepScore>>* results,
                                        ScoreTiming* timing = nullptr) const = 0;

  // Checks one step's frames against the model (camera count, size, type).
  virtual absl::Status ValidateFrames(const StepFrames& frames) const = 0;

  // The monotonic cursor's settings for a subtask set: its thresholds and
  // the model's failure patience.
  CursorOptions CursorOptionsFor(const Subtasks& subtasks) const;
  // True when the network has a failure head (ArchitectureOptions).
  bool has_failure_head() const { return architecture().failure_head; }
};

// Per-episode state of a Score stream.
class StreamSession {
 public:
  static std::unique_ptr<StreamSession> Create(std::shared_ptr<const RewardModel> model,
                                               std::shared_ptr<const Subtasks> subtasks,
                                               SessionOptions options = {});
  ~StreamSession();

  // Scores the next step (a batch of one through ScoreStreamSteps).
  absl::StatusOr<StepScore> Step(const StepFrames& frames);
  // Forgets the episode (frame cache and cursor): the next step is step 0.
  void Reset();
  // A session that starts where this one is (its window of frame tokens, its
  // cursor, its step count) and then steps on its own: neither changes the
  // other. The tokens are shared, not copied.
  std::unique_ptr<StreamSession> Fork() const;
  int steps() const { return steps_; }
  const RewardModel& model() const { return *model_; }
  const Subtasks& subtasks() const { return *subtasks_; }
  const SessionOptions& options() const { return options_; }

  // Internal state, used by the model implementation only.
  struct State;
  State& state() { return *state_; }

 private:
  StreamSession(std::shared_ptr<const RewardModel> model, std::shared_ptr<const Subtasks> subtasks,
                SessionOptions options);
  friend class RewardModelImpl;
  std::shared_ptr<const RewardModel> model_;
  std::shared_ptr<const Subtasks> subtasks_;
  SessionOptions options_;
  std::unique_ptr<State> state_;
  int steps_ = 0;
};

// Scores continuations of `session`'s episode without changing it:
// candidates[k][j] holds the frames of step session.steps() + j of
// continuation k. Each continuation steps a Fork of the session, so its
// scores are exactly those the session would return had it been sent those
// steps (window, padding and, when monotonic, the cursor and its failure
// state carry on from the session). The continuations' steps at one depth
// share one ScoreStreamSteps call. INVALID_ARGUMENT, before anything is
// scored, for no candidates, an empty candidate or bad frames (naming the
// candidate and the step); INTERNAL for a failed forward pass.
absl::StatusOr<std::vector<std::vector<StepScore>>> ScoreContinuations(
    const StreamSession& session, const std::vector<std::vector<StepFrames>>& candidates,
    ScoreTiming* timing = nullptr);

// Testing only (fault injection): `hook`, when set, is called on the scoring
// thread at each stage of ScoreStreamSteps — "encoded" (after the frame
// encoder) and "scored" (every session's window, cursor and score computed,
// nothing committed yet) — and may throw to simulate a forward pass that
// fails there. Null, the default: no calls. Set it while no model scores.
void SetStreamFaultHookForTesting(std::function<void(const char* stage)> hook);

// LibTorch intra-op threads of the calling thread's model calls from now on
// (0 = every core). The server sets it on its scoring threads so that a
// training job's own setting (TrainOptions::threads) does not leak into them.
void SetComputeThreadsForThisThread(int threads);

// Packed forwards on more than one LibTorch thread split their layers over a
// team of helper threads that is woken once per packed call and spins only
// while it runs (model/internal/forward_team.h), instead of LibTorch's OpenMP
// workers, which a sleeping wait policy wakes once per layer. Off unless set
// (reds-server --forward_team); results are the same either way.
void SetPackedForwardTeams(bool enabled);

}  // namespace reds

#endif  // REDS_MODEL_REWARD_MODEL_H_
