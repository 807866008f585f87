// The reward sources of client/control: dense, sparse and served.
#include "client/control/reward_source.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "model/status_macros.h"
#include "reds/client.h"

namespace reds::control {
namespace {

// Rewards read off the observation itself; nothing rendered.
class StateReward : public RewardSource {
 public:
  explicit StateReward(bool dense) : dense_(dense) {}
  std::string name() const override { return dense_ ? "dense" : "sparse"; }
  std::vector<std::string> cameras() const override { return {}; }
  int frame_size() const override { return 0; }
  absl::Status BeginEpisode(const SimObservation&) override { return absl::OkStatus(); }
  absl::StatusOr<StepReward> Step(const SimObservation& observation) override {
    return Of(observation);
  }
  absl::StatusOr<std::vector<std::vector<StepReward>>> ScoreCandidates(
      const std::vector<std::vector<SimObservation>>& candidates) override {
    std::vector<std::vector<StepReward>> out(candidates.size());
    for (size_t k = 0; k < candidates.size(); ++k) {
      for (const SimObservation& obs : candidates[k]) out[k].push_back(Of(obs));
    }
    return out;
  }

 private:
  StepReward Of(const SimObservation& obs) const {
    StepReward r;
    r.reward = dense_ ? obs.dense_reward : (obs.success ? 1.0 : 0.0);
    return r;
  }
  bool dense_;
};

absl::StatusOr<StepReward> FromReply(const client::StepReply& reply, double confidence_penalty) {
  StepReward r;
  r.reward = reply.reward;
  r.subtask = reply.subtask;
  r.failed = reply.failed;
  r.confidence = reply.confidence;
  if (confidence_penalty > 0) {
    if (std::isnan(reply.confidence)) {
      return absl::FailedPreconditionError(
          "confidence_penalty needs a model with the confidence signal; this one scores without "
          "it (docs/TRAINING.md, \"Confidence\": `reds calibrate` adds it)");
    }
    r.reward -= confidence_penalty * (1.0 - reply.confidence);
  }
  return r;
}

// A model behind reds-server: one Score stream per episode for the steps
// taken; the candidates are scored in the same stream as forks of the
// episode (Session::ScoreCandidates), so the server continues each from the
// episode's window and cursor and nothing of the episode is resent.
class ServedReward : public RewardSource {
 public:
  ServedReward(ServedRewardOptions options, std::unique_ptr<client::Session> session)
      : options_(std::move(options)), session_(std::move(session)) {}

  std::string name() const override {
    std::string spec = absl::StrCat("served:", options_.model);
    if (options_.version > 0) {
      absl::StrAppend(&spec, "@", options_.version);
    } else if (!options_.label.empty()) {
      absl::StrAppend(&spec, ":", options_.label);
    }
    if (options_.confidence_penalty > 0) {
      absl::StrAppend(&spec, " confidence_penalty=", options_.confidence_penalty);
    }
    return spec;
  }
  std::vector<std::string> cameras() const override { return session_->info().cameras; }
  int frame_size() const override { return session_->info().frame_size; }

  absl::Status BeginEpisode(const SimObservation& first) override {
    if (begun_) RETURN_IF_ERROR(session_->Reset());
    begun_ = true;
    ASSIGN_OR_RETURN(client::StepReply reply, SendStep(first));
    (void)reply;  // the first frame has no reward of its own
    return absl::OkStatus();
  }

  absl::StatusOr<StepReward> Step(const SimObservation& observation) override {
    if (!begun_) return absl::FailedPreconditionError("Step before BeginEpisode");
    ASSIGN_OR_RETURN(client::StepReply reply, SendStep(observation));
    return FromReply(reply, options_.confidence_penalty);
  }

  absl::StatusOr<std::vector<std::vector<StepReward>>> ScoreCandidates(
      const std::vector<std::vector<SimObservation>>& candidates) override {
    if (!begun_) return absl::FailedPreconditionError("ScoreCandidates before BeginEpisode");
    std::vector<std::vector<std::vector<client::ImageView>>> futures;
    futures.reserve(candidates.size());
    for (size_t k = 0; k < candidates.size(); ++k) {
      if (candidates[k].empty()) {
        return absl::InvalidArgumentError(absl::StrCat("candidate ", k, " has no step"));
      }
      auto& future = futures.emplace_back();
      for (const SimObservation& obs : candidates[k]) {
        RETURN_IF_ERROR(CheckFrames(obs));
        future.push_back(Views(obs.frames));  // views into the caller's frames
      }
    }
    ASSIGN_OR_RETURN(auto scored, session_->ScoreCandidates(futures));
    if (scored.size() != candidates.size()) {
      return absl::InternalError(absl::StrCat("the server scored ", scored.size(), " of ",
                                              candidates.size(), " candidates"));
    }
    std::vector<std::vector<StepReward>> out(candidates.size());
    for (size_t k = 0; k < candidates.size(); ++k) {
      if (scored[k].size() != candidates[k].size()) {
        return absl::InternalError(absl::StrCat("candidate ", k, ": ", scored[k].size(),
                                                " scores for ", candidates[k].size(), " steps"));
      }
      for (const client::StepReply& step : scored[k]) {
        ASSIGN_OR_RETURN(StepReward r, FromReply(step, options_.confidence_penalty));
        out[k].push_back(r);
      }
    }
    return out;
  }

  // The observation's frames are the model's cameras, in its order.
  absl::Status CheckFrames(const SimObservation& obs) const {
    const size_t n = session_->info().cameras.size();
    if (obs.frames.size() != n) {
      return absl::FailedPreconditionError(absl::StrCat(
          "the observation has ", obs.frames.size(), " frames; the model reads ", n, " (",
          absl::StrJoin(session_->info().cameras, ","), "): render exactly cameras()"));
    }
    return absl::OkStatus();
  }

 private:
  static std::vector<client::ImageView> Views(const std::vector<cv::Mat>& frames) {
    std::vector<client::ImageView> views;
    for (const cv::Mat& f : frames) {
      views.emplace_back(f.data, f.rows, f.cols, f.step[0], client::PixelFormat::kRGB);
    }
    return views;
  }

  absl::StatusOr<client::StepReply> SendStep(const SimObservation& obs) {
    RETURN_IF_ERROR(CheckFrames(obs));
    return session_->Step(Views(obs.frames));
  }

  ServedRewardOptions options_;
  std::unique_ptr<client::Session> session_;
  bool begun_ = false;
};

}  // namespace

std::unique_ptr<RewardSource> MakeDenseReward() { return std::make_unique<StateReward>(true); }
std::unique_ptr<RewardSource> MakeSparseReward() { return std::make_unique<StateReward>(false); }

absl::StatusOr<std::unique_ptr<RewardSource>> MakeServedReward(
    client::Client* client, const ServedRewardOptions& options) {
  if (client == nullptr) return absl::InvalidArgumentError("no client");
  if (!(options.confidence_penalty >= 0) || !std::isfinite(options.confidence_penalty)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "confidence_penalty must be a finite number >= 0, not ", options.confidence_penalty));
  }
  client::SessionConfig config;
  config.model = options.model;
  config.version = options.version;
  config.label = options.label;
  config.cameras = options.cameras;
  config.instructions = options.instructions;
  config.monotonic = options.monotonic;
  config.raw_reward = options.raw_reward;
  ASSIGN_OR_RETURN(std::unique_ptr<client::Session> session, client->OpenSession(config));
  return std::unique_ptr<RewardSource>(new ServedReward(options, std::move(session)));
}

absl::StatusOr<RewardSpec> ParseRewardSpec(const std::string& text) {
  RewardSpec spec;
  if (text == "dense") return spec;
  if (text == "sparse") {
    spec.kind = RewardSpec::Kind::kSparse;
    return spec;
  }
  constexpr absl::string_view kServed = "served:";
  if (absl::string_view(text).substr(0, kServed.size()) != kServed) {
    return absl::InvalidArgumentError(absl::StrCat(
        "reward '", text, "': expected dense, sparse, served:MODEL, served:MODEL@VERSION or "
        "served:MODEL:LABEL"));
  }
  spec.kind = RewardSpec::Kind::kServed;
  std::string rest = text.substr(kServed.size());
  if (size_t at = rest.find('@'); at != std::string::npos) {
    if (!absl::SimpleAtoi(rest.substr(at + 1), &spec.served.version) || spec.served.version <= 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("reward '", text, "': the version after @ must be a positive integer"));
    }
    rest.resize(at);
  } else if (size_t colon = rest.find(':'); colon != std::string::npos) {
    spec.served.label = rest.substr(colon + 1);
    if (spec.served.label.empty()) {
      return absl::InvalidArgumentError(absl::StrCat("reward '", text, "': empty label"));
    }
    rest.resize(colon);
  }
  if (rest.empty()) return absl::InvalidArgumentError(absl::StrCat("reward '", text, "': no model"));
  spec.served.model = rest;
  return spec;
}

}  // namespace reds::control
