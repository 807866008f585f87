// The reward sources of client/control: dense, sparse and served.
#include "client/control/reward_source.h"

#include <algorithm>
#include <deque>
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

StepReward FromReply(const client::StepReply& reply) {
  StepReward r;
  r.reward = reply.reward;
  r.subtask = reply.subtask;
  r.failed = reply.failed;
  return r;
}

// A model behind reds-server: one Score stream per episode for the steps
// taken, ScoreEpisode calls for the candidates (each candidate is sent as
// the episode's last window - 1 frames followed by its own frames, so its
// first step is scored on the same window the stream would have used).
class ServedReward : public RewardSource {
 public:
  ServedReward(client::Client* client, ServedRewardOptions options,
               std::unique_ptr<client::Session> session)
      : client_(client), options_(std::move(options)), session_(std::move(session)) {
    // Candidates are scored by the version the stream serves, even if a
    // label moves meanwhile.
    pinned_.model = options_.model;
    pinned_.version = session_->info().version;
    pinned_.cameras = session_->info().cameras;
    pinned_.instructions = options_.instructions;
    pinned_.monotonic = options_.monotonic;
    pinned_.raw_reward = options_.raw_reward;
  }

  std::string name() const override {
    std::string spec = absl::StrCat("served:", options_.model);
    if (options_.version > 0) return absl::StrCat(spec, "@", options_.version);
    if (!options_.label.empty()) return absl::StrCat(spec, ":", options_.label);
    return spec;
  }
  std::vector<std::string> cameras() const override { return session_->info().cameras; }
  int frame_size() const override { return session_->info().frame_size; }

  absl::Status BeginEpisode(const SimObservation& first) override {
    if (begun_) RETURN_IF_ERROR(session_->Reset());
    begun_ = true;
    history_.clear();
    ASSIGN_OR_RETURN(client::StepReply reply, SendStep(first));
    (void)reply;  // the first frame has no reward of its own
    return absl::OkStatus();
  }

  absl::StatusOr<StepReward> Step(const SimObservation& observation) override {
    if (!begun_) return absl::FailedPreconditionError("Step before BeginEpisode");
    ASSIGN_OR_RETURN(client::StepReply reply, SendStep(observation));
    return FromReply(reply);
  }

  absl::StatusOr<std::vector<std::vector<StepReward>>> ScoreCandidates(
      const std::vector<std::vector<SimObservation>>& candidates) override {
    if (!begun_) return absl::FailedPreconditionError("ScoreCandidates before BeginEpisode");
    std::vector<std::vector<std::vector<client::ImageView>>> episodes;
    episodes.reserve(candidates.size());
    for (size_t k = 0; k < candidates.size(); ++k) {
      if (candidates[k].empty()) {
        return absl::InvalidArgumentError(absl::StrCat("candidate ", k, " has no step"));
      }
      auto& episode = episodes.emplace_back();
      for (const auto& frames : history_) episode.push_back(Views(frames));
      for (const SimObservation& obs : candidates[k]) {
        RETURN_IF_ERROR(CheckFrames(obs));
        episode.push_back(Views(obs.frames));  // views into the caller's frames
      }
    }
    // Requests stay well below gRPC's default 16 MiB message limit (raw
    // frames: 32 candidates of 20 two-camera 64 px steps are 18 MiB).
    std::vector<std::vector<client::StepReply>> all;
    size_t begin = 0;
    while (begin < episodes.size()) {
      size_t end = begin, bytes = 0;
      while (end < episodes.size() && (end == begin || bytes + Bytes(episodes[end]) <= kMaxRequestBytes)) {
        bytes += Bytes(episodes[end++]);
      }
      std::vector<std::vector<std::vector<client::ImageView>>> part(
          std::make_move_iterator(episodes.begin() + begin), std::make_move_iterator(episodes.begin() + end));
      auto scored = client_->ScoreEpisodes(pinned_, part);
      if (!scored.ok()) return scored.status();
      if (scored->size() != part.size()) {
        return absl::InternalError(absl::StrCat("the server scored ", scored->size(), " of ",
                                                part.size(), " candidates"));
      }
      for (auto& e : *scored) all.push_back(std::move(e));
      begin = end;
    }
    const auto* scored = &all;
    std::vector<std::vector<StepReward>> out(candidates.size());
    for (size_t k = 0; k < candidates.size(); ++k) {
      const std::vector<client::StepReply>& steps = (*scored)[k];
      const size_t n = candidates[k].size();
      if (steps.size() != history_.size() + n) {
        return absl::InternalError(absl::StrCat("candidate ", k, ": ", steps.size(),
                                                " scores for ", history_.size() + n, " steps"));
      }
      for (size_t t = history_.size(); t < steps.size(); ++t) out[k].push_back(FromReply(steps[t]));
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
  static constexpr size_t kMaxRequestBytes = 8u << 20;
  static size_t Bytes(const std::vector<std::vector<client::ImageView>>& episode) {
    size_t n = 0;
    for (const auto& step : episode) {
      for (const client::ImageView& v : step) n += static_cast<size_t>(v.height) * v.width * 3;
    }
    return n;
  }

  static std::vector<client::ImageView> Views(const std::vector<cv::Mat>& frames) {
    std::vector<client::ImageView> views;
    for (const cv::Mat& f : frames) {
      views.emplace_back(f.data, f.rows, f.cols, f.step[0], client::PixelFormat::kRGB);
    }
    return views;
  }

  absl::StatusOr<client::StepReply> SendStep(const SimObservation& obs) {
    RETURN_IF_ERROR(CheckFrames(obs));
    ASSIGN_OR_RETURN(client::StepReply reply, session_->Step(Views(obs.frames)));
    // The last window - 1 frames: the context a candidate continues from.
    // cv::Mat shares its pixels: every rendered frame is a fresh image, so
    // keeping the headers copies nothing.
    const size_t keep = static_cast<size_t>(std::max(0, session_->info().window - 1));
    if (keep > 0) {
      history_.push_back(obs.frames);
      while (history_.size() > keep) history_.pop_front();
    }
    return reply;
  }

  client::Client* client_;
  ServedRewardOptions options_;
  std::unique_ptr<client::Session> session_;
  client::SessionConfig pinned_;
  bool begun_ = false;
  std::deque<std::vector<cv::Mat>> history_;
};

}  // namespace

std::unique_ptr<RewardSource> MakeDenseReward() { return std::make_unique<StateReward>(true); }
std::unique_ptr<RewardSource> MakeSparseReward() { return std::make_unique<StateReward>(false); }

absl::StatusOr<std::unique_ptr<RewardSource>> MakeServedReward(
    client::Client* client, const ServedRewardOptions& options) {
  if (client == nullptr) return absl::InvalidArgumentError("no client");
  client::SessionConfig config;
  config.model = options.model;
  config.version = options.version;
  config.label = options.label;
  config.cameras = options.cameras;
  config.instructions = options.instructions;
  config.monotonic = options.monotonic;
  config.raw_reward = options.raw_reward;
  ASSIGN_OR_RETURN(std::unique_ptr<client::Session> session, client->OpenSession(config));
  return std::unique_ptr<RewardSource>(new ServedReward(client, options, std::move(session)));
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
