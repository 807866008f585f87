// Where an agent's reward comes from: a model served by reds-server (REDS or
// any baseline artefact, by name, version or label, always through the
// service), the suite's hand-engineered dense reward, or the sparse success
// signal. Every agent of client/control (the planner, the SAC learner, the
// campaign tool) sees rewards only through this interface.
//
// An episode is BeginEpisode(first observation), then one Step() per
// environment step with the observation that step produced. Between Steps a
// planner may ask for the rewards of K candidate continuations of the episode
// so far (ScoreCandidates); they do not advance the episode.
//
// Thread safety: one RewardSource per agent thread.
#ifndef REDS_CLIENT_CONTROL_REWARD_SOURCE_H_
#define REDS_CLIENT_CONTROL_REWARD_SOURCE_H_

#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "sim/sim.h"

namespace reds::client {
class Client;
}

namespace reds::control {

// The reward of one step, and what the source thinks the ongoing subtask is
// (-1 for sources without a notion of subtask: dense, sparse).
struct StepReward {
  double reward = 0.0;
  int subtask = -1;
  bool failed = false;  // served monotonic sessions: the model flagged a failure
  // Served models with the confidence signal (docs/TRAINING.md,
  // "Confidence"): the share of held-out expert windows at least as novel as
  // this one; NaN otherwise.
  double confidence = std::numeric_limits<double>::quiet_NaN();
};

class RewardSource {
 public:
  virtual ~RewardSource() = default;
  // "dense", "sparse" or "served:<model>[@version|:label]".
  virtual std::string name() const = 0;
  // The cameras the source reads, in the order SimObservation::frames must
  // hold them (create the environment with exactly these), and their size
  // (0: any). Empty for sources that read no frames.
  virtual std::vector<std::string> cameras() const = 0;
  virtual int frame_size() const = 0;
  // Whether Step / ScoreCandidates read SimObservation::frames (a source that
  // does not lets the agent run the simulator without rendering).
  bool needs_frames() const { return !cameras().empty(); }
  // Starts an episode at `first` (the observation Reset returned): its frames
  // fill the model's window. The first observation has no reward.
  virtual absl::Status BeginEpisode(const SimObservation& first) = 0;
  // The reward of the step that produced `observation`; advances the episode.
  virtual absl::StatusOr<StepReward> Step(const SimObservation& observation) = 0;
  // The rewards of K continuations of the episode so far, without advancing
  // it: candidates[k][t] is the observation after step t of candidate k;
  // result[k][t] its reward, as Step would have returned it had the episode
  // taken that path. Candidates may differ in length (>= 1 each).
  virtual absl::StatusOr<std::vector<std::vector<StepReward>>> ScoreCandidates(
      const std::vector<std::vector<SimObservation>>& candidates) = 0;
};

// The suite's dense reward (SimObservation::dense_reward, in [0, m]).
std::unique_ptr<RewardSource> MakeDenseReward();
// 1 when the task is solved at that step (SimObservation::success), else 0.
std::unique_ptr<RewardSource> MakeSparseReward();

// A model served by reds-server. `client` must outlive the source.
struct ServedRewardOptions {
  std::string model;
  int64_t version = 0;  // > 0: that version; 0: `label`, else the default
  std::string label;
  std::vector<std::string> cameras;  // empty: the model's cameras
  // The subtask instructions to score against (the suite task's, so that a
  // model of several tasks knows which one); empty: the model's default task.
  std::vector<std::string> instructions;
  bool monotonic = false;            // the monotonic subtask cursor
  bool raw_reward = false;           // the raw reward instead of the normalised one
  // > 0: the reward paid is reward - confidence_penalty * (1 - confidence),
  // so a state the model does not know (confidence near 0) pays up to that
  // much less than one it does (docs/CONTROL.md, "The confidence penalty").
  // The model must have the confidence signal (FAILED_PRECONDITION at the
  // first scored step otherwise). The source's name() carries the setting.
  double confidence_penalty = 0.0;
};
// Opens a session (NOT_FOUND for an unknown model or version, as the server
// says); cameras() and frame_size() are the session's.
absl::StatusOr<std::unique_ptr<RewardSource>> MakeServedReward(
    client::Client* client, const ServedRewardOptions& options);

// Parses "dense", "sparse" or "served:MODEL", "served:MODEL@VERSION",
// "served:MODEL:LABEL" into its kind and served options (INVALID_ARGUMENT).
struct RewardSpec {
  enum class Kind { kDense, kSparse, kServed } kind = Kind::kDense;
  ServedRewardOptions served;
};
absl::StatusOr<RewardSpec> ParseRewardSpec(const std::string& text);

}  // namespace reds::control

#endif  // REDS_CLIENT_CONTROL_REWARD_SOURCE_H_
