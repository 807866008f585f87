// The REDS reward client for robot controllers and simulators: connect to a
// reward server (or a list of replicas), open a session per episode, send
// every step's camera frames, get the reward and the subtask back.
//
//   auto client = reds::client::Client::Connect("127.0.0.1:50051", {});
//   reds::client::SessionConfig config;
//   config.model = "drawer_open";
//   auto session = (*client)->OpenSession(config);
//   reds::client::ImageView front{pixels, 64, 64};
//   absl::StatusOr<reds::client::StepReply> r = (*session)->Step({front});
//
// Frames are raw pixel buffers in the caller's memory (RGB or BGR, any row
// stride); nothing here needs OpenCV, gRPC or protobuf headers. Errors are
// absl::Status values carrying the server's gRPC code.
//
// Pipelining: with SessionConfig::max_in_flight = N, Send() returns as soon as
// the step is queued and Receive() hands back replies in step order, so a
// control loop can send step t + 1 before the reply to t arrived. Step() is
// Send() + Receive() and never waits longer than the step deadline.
//
// Reconnect: when the stream breaks (server restart, dropped connection,
// replica gone, idle expiry) the session reopens itself with the same model,
// version or label and cameras, re-sends the steps not yet answered, and marks
// the first reply after it with episode_restarted = true: the server's window
// of past frames is gone, so the reward of the next window - 1 steps is that
// of a fresh episode.
//
// Thread safety: Client is thread-safe. A Session is used by one thread at a
// time (its replies arrive on a gRPC thread and are handed over internally).
#ifndef REDS_CLIENT_INCLUDE_REDS_CLIENT_H_
#define REDS_CLIENT_INCLUDE_REDS_CLIENT_H_

#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "absl/types/span.h"

namespace reds::client {

enum class PixelFormat { kRGB, kBGR };

// One camera image in caller memory: height x width pixels of 3 bytes,
// rows `stride` bytes apart (0 = width * 3). Copied when the step is sent.
struct ImageView {
  ImageView() = default;
  // {data, height, width} and the longer brace forms read like the fields
  // below, without -Wmissing-field-initializers for the ones left out.
  ImageView(const uint8_t* data, int height, int width, size_t stride = 0,
            PixelFormat format = PixelFormat::kRGB, std::string camera = {})
      : data(data), height(height), width(width), stride(stride), format(format),
        camera(std::move(camera)) {}

  const uint8_t* data = nullptr;
  int height = 0;
  int width = 0;
  size_t stride = 0;
  PixelFormat format = PixelFormat::kRGB;
  // Camera name; empty = the frame's position selects the camera, in the
  // order of SessionInfo::cameras.
  std::string camera;
};

// How to reach the server: load balancing, TLS, the access token, the
// message size. Options (below) holds these and the deadlines.
struct ConnectionOptions {
  // Load balancing over the addresses a target resolves to:
  // "" (gRPC's default, pick_first) or "round_robin". A target may be
  // "host:port", "ipv4:127.0.0.1:5001,127.0.0.1:5002" or "dns:///name:port".
  std::string load_balancing;
  // TLS: on when use_tls or root certificates are given (PEM text; empty
  // roots = the system's). A client certificate and key for mutual TLS.
  bool use_tls = false;
  std::string tls_root_certs, tls_client_cert, tls_client_key;
  std::string tls_server_name;  // expected name in the server's certificate (override)
  std::string access_token;     // sent as "authorization: Bearer <token>"
  int max_message_bytes = 16 << 20;  // send and receive
};

struct Options : ConnectionOptions {
  absl::Duration call_deadline = absl::Seconds(30);  // each unary call
  absl::Duration step_deadline = absl::Seconds(5);   // Step() / Receive() at most
  absl::Duration open_deadline = absl::Seconds(10);  // opening (or reopening) a session
};

struct SessionConfig {
  std::string model;
  int64_t version = 0;  // > 0: this version; 0: `label`, else the default
  std::string label;    // e.g. "stable"; kept across reconnects
  std::vector<std::string> cameras;  // empty: the model's cameras
  std::string task;                  // a training task of the model, or
  std::vector<std::string> instructions;  // subtask instructions (precedence)
  bool monotonic = false;   // the monotonic subtask cursor
  bool raw_reward = false;  // StepReply::reward = raw instead of normalised
  std::string routing_key;  // canary routing (e.g. a robot id)
  int max_in_flight = 1;    // steps sent and not yet received, at most
  // The step's budget in the server (arrival to model batch); a step that
  // cannot start in time comes back at once as RESOURCE_EXHAUSTED, or as
  // DEADLINE_EXCEEDED, unscored (send it again or skip). 0: the server's.
  int step_timeout_ms = 0;
  // Back off after a step refused for load: for the k-th such refusal in a
  // row the session sends nothing for the server's retry estimate (RetryAfter)
  // x 2^(k-1), at most max_back_off, with +-25 % jitter; meanwhile Send() and
  // Step() return RESOURCE_EXHAUSTED at once ("backing off ...", RetryAfter =
  // the time left, nothing sent, the step not counted). A scored step resets
  // k. Under heavy overload this keeps the server's time for scoring
  // (docs/RELIABILITY.md "Overload"); off: every refused step may be resent
  // at once.
  bool back_off = false;
  absl::Duration max_back_off = absl::Seconds(2);
  bool reconnect = true;    // reopen after a broken stream
};

struct SessionInfo {
  std::string model;
  int64_t version = 0;
  std::vector<std::string> cameras;
  std::vector<std::string> instructions;
  int frame_size = 0;  // frames must be frame_size x frame_size
  int window = 0;      // frames per state
  std::string session_id;
};

struct StepReply {
  int64_t step = 0;  // index within the current episode (0 after a restart)
  double reward = 0.0;
  double raw_reward = 0.0;
  double normalized_reward = 0.0;
  int subtask = 0;
  std::string subtask_instruction;
  std::vector<double> similarity;
  std::vector<double> score;
  // How familiar the window looks to the model, in [0, 1] (the share of
  // held-out expert windows at least as unfamiliar; low = do not trust the
  // reward here), and the distance behind it; both NaN when the model has no
  // confidence references (docs/TRAINING.md, "Confidence").
  double confidence = std::numeric_limits<double>::quiet_NaN();
  double novelty = std::numeric_limits<double>::quiet_NaN();
  bool failed = false;  // monotonic sessions: a failure was detected
  int64_t model_version = 0;
  bool episode_restarted = false;  // the session was reopened before this step
  int64_t server_us = 0;           // server-side time of the step
};

class Session {
 public:
  virtual ~Session() = default;
  // Send(frames) then Receive(); with steps already in flight, returns the
  // oldest reply (pipelined callers use Send/Receive instead).
  virtual absl::StatusOr<StepReply> Step(absl::Span<const ImageView> frames) = 0;
  // Queues the next step. FAILED_PRECONDITION when max_in_flight replies
  // are outstanding; INVALID_ARGUMENT for a bad frame (nothing sent).
  virtual absl::Status Send(absl::Span<const ImageView> frames) = 0;
  // The oldest outstanding reply; DEADLINE_EXCEEDED after the step deadline
  // (the step stays in flight, a later Receive gets it). A frame the server
  // refused comes back as its status (INVALID_ARGUMENT), the step not counted;
  // so does a step refused for load (RESOURCE_EXHAUSTED: see RetryAfter).
  virtual absl::StatusOr<StepReply> Receive() = 0;
  virtual int in_flight() const = 0;
  // Scores continuations of the episode without changing it (a planner's
  // candidate futures): candidates[k][j] = the frames of step next + j of
  // continuation k, where next is the step the session would send next. The
  // server scores each as a fork of the session (its window of recent
  // frames, their embeddings, the monotonic cursor), so step j of candidate k
  // gets exactly the reply a Step() would have got after the candidate's
  // earlier steps; StepReply::step is next + j. Candidates travel in as many
  // requests as max_message_bytes needs (each a fork of the same state).
  // Errors: FAILED_PRECONDITION with steps in flight (Receive them first) or
  // on a closed session; INVALID_ARGUMENT for bad frames or an empty
  // candidate, RESOURCE_EXHAUSTED past the server's --max_candidates or
  // --max_unary_steps (the session stays open and unchanged for all three);
  // DEADLINE_EXCEEDED after call_deadline; a stream that broke is not
  // reopened here (the episode on the server is lost: the next Step()
  // reopens it with episode_restarted) and its status is returned.
  virtual absl::StatusOr<std::vector<std::vector<StepReply>>> ScoreCandidates(
      const std::vector<std::vector<std::vector<ImageView>>>& candidates) = 0;
  // A new episode on the same session: drops outstanding replies first.
  virtual absl::Status Reset() = 0;
  // Ends the stream; the server's final status.
  virtual absl::Status Close() = 0;
  virtual const SessionInfo& info() const = 0;
  virtual int64_t reconnects() const = 0;
};

// How long the server asks the caller to wait before sending a step it
// refused for load again: with RESOURCE_EXHAUSTED from Step / Receive, its
// estimate of when the queue ahead will have drained enough for the same step
// to be admitted. Zero when the status carries none. A control loop that
// waits this long (skipping its reward for those steps, or holding its
// action) instead of resending at once keeps an overloaded server's time for
// the steps it can serve.
absl::Duration RetryAfter(const absl::Status& status);

struct ModelSummary {
  std::string name;
  int64_t default_version = 0;
  std::vector<int64_t> ready_versions;
  std::vector<std::pair<std::string, int64_t>> labels;
};

class Client {
 public:
  virtual ~Client() = default;
  // Creates the channel (connects lazily). INVALID_ARGUMENT for bad options.
  static absl::StatusOr<std::unique_ptr<Client>> Connect(const std::string& target,
                                                         const Options& options);
  virtual absl::StatusOr<std::unique_ptr<Session>> OpenSession(const SessionConfig& config) = 0;
  // Whole episodes in one call: episodes[e][t] = the frames of step t. The
  // episodes travel in as many ScoreEpisode requests as Options's
  // max_message_bytes needs, in order; every request after the first names the
  // version that scored the first, so one call is scored by one version. An
  // episode that alone exceeds the limit is refused (RESOURCE_EXHAUSTED).
  virtual absl::StatusOr<std::vector<std::vector<StepReply>>> ScoreEpisodes(
      const SessionConfig& config,
      const std::vector<std::vector<std::vector<ImageView>>>& episodes) = 0;
  // The subtask of the last of `steps` (1 to window steps, oldest first).
  virtual absl::StatusOr<StepReply> InferSubtask(
      const SessionConfig& config, const std::vector<std::vector<ImageView>>& steps) = 0;
  virtual absl::StatusOr<std::vector<ModelSummary>> ListModels() = 0;
  // OK when gRPC health reports SERVING for `service` ("" = the server).
  virtual absl::Status CheckHealth(const std::string& service = "") = 0;
};

}  // namespace reds::client

#endif  // REDS_CLIENT_INCLUDE_REDS_CLIENT_H_
