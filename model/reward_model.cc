// RewardModel implementation: batched scoring of windows and stream steps on
// a loaded RedsNet, plus loading and saving of artefacts.
#include "model/reward_model.h"

#include <algorithm>
#include <atomic>
#include <thread>
#include <chrono>
#include <cmath>
#include <deque>
#include <filesystem>
#include <optional>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "glog/logging.h"
#include "model/artefact.h"
#include "model/confidence.h"
#include "model/cursor.h"
#include "model/file_util.h"
#include "model/internal/fast_forward.h"
#include "model/internal/forward_team.h"  // SetPackedForwardTeams
#include "model/internal/model_io.h"
#include "model/internal/networks.h"
#include "model/names.h"
#include "model/status_macros.h"

namespace reds {
namespace fs = std::filesystem;

namespace {

// SetStreamFaultHookForTesting.
absl::Mutex g_fault_mu;
std::atomic<bool> g_fault_set{false};
std::function<void(const char*)>* g_fault_hook ABSL_GUARDED_BY(g_fault_mu) = nullptr;

void MaybeInjectFault(const char* stage) {
  if (!g_fault_set.load(std::memory_order_acquire)) return;
  std::function<void(const char*)> hook;
  {
    absl::MutexLock lock(&g_fault_mu);
    if (g_fault_hook != nullptr) hook = *g_fault_hook;
  }
  if (hook) hook(stage);
}

double MsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start)
      .count();
}

class SubtasksImpl : public Subtasks {
 public:
  // `task`: what the model knows of the task these instructions belong to
  // (thresholds, percentile tables, normalisation); its name and
  // instructions are not read.
  // `confidence_task`: the task's index in the model's confidence references
  // (-1: none, every reference pooled).
  SubtasksImpl(std::vector<std::string> instructions, torch::Tensor z, TaskInfo task,
               int confidence_task)
      : instructions_(std::move(instructions)),
        z_(std::move(z)),
        task_(std::move(task)),
        confidence_task_(confidence_task) {
    if (!(task_.reward_scale > 0)) task_.reward_scale = 1.0;
  }
  const std::vector<std::string>& instructions() const override { return instructions_; }
  const std::vector<double>& advance_thresholds() const override { return task_.advance_thresholds; }
  const std::vector<double>& failure_thresholds() const override { return task_.failure_thresholds; }
  double max_expert_reward() const override { return task_.max_expert_reward; }
  double reward_offset() const override { return task_.reward_offset; }
  double reward_scale() const override { return task_.reward_scale; }
  int failure_patience() const override { return task_.failure_patience; }
  FailureSignal failure_signal() const override { return task_.failure_signal; }
  FailureOnset failure_onset() const override { return task_.failure_onset; }
  std::vector<double> SignalThresholdsAt(FailureSignal signal, double percentile) const override {
    for (const auto& [q, values] : task_.percentiles(signal)) {
      if (std::abs(q - percentile) < 1e-9) return values;
    }
    return {};
  }
  const torch::Tensor& z() const { return z_; }  // (m, D)
  int confidence_task() const { return confidence_task_; }

 private:
  std::vector<std::string> instructions_;
  torch::Tensor z_;
  TaskInfo task_;
  int confidence_task_;
};

}  // namespace

// Per-session state: the frame tokens of the last K steps.
struct StreamSession::State {
  std::deque<torch::Tensor> steps;  // each (C, D), oldest first, at most K
  torch::Tensor first;              // (C, D) tokens of step 0 (left padding)
  std::optional<SubtaskCursor> cursor;
};

// fp32: batches of at most this many temporal rows (windows x K x C) run the
// packed forward; larger ones LibTorch's (BLAS GEMMs win there;
// docs/BENCHMARKS.md).
constexpr int64_t kPackedMaxRows = 64;
// Up to this many frames the embedded conv encoder runs packed too (oneDNN's
// convolutions pay their dispatch at small batches and win at large ones).
constexpr int64_t kPackedEncoderMaxFrames = 8;
// Larger batches are cut into forwards of at most this many windows, so the
// activations stay in the caches (batch 256 in one call ran at 60 % of batch
// 32's rate).
constexpr int64_t kMaxWindowsPerForward = 32;

class RewardModelImpl : public RewardModel {
 public:
  RewardModelImpl(RedsNet net, ModelManifest manifest, std::unique_ptr<FastForward> fast)
      : net_(std::move(net)), manifest_(std::move(manifest)), fast_(std::move(fast)) {
    net_->eval();
    for (const TaskInfo& task : manifest_.tasks) {
      auto subtasks = BuildSubtasks(task.instructions, task);
      task_subtasks_.emplace_back(task.name, std::move(subtasks));
    }
  }

  const ModelManifest& manifest() const override { return manifest_; }
  std::string serving_forward() const override {
    return fast_ ? absl::StrCat("packed ", WeightPrecisionName(fast_->precision()), " (",
                                KernelIsaName(fast_->isa()), ")")
                 : "libtorch";
  }

  absl::StatusOr<std::shared_ptr<const Subtasks>> TaskSubtasks(
      const std::string& task) const override {
    for (const auto& [name, subtasks] : task_subtasks_) {
      if (name == task) return subtasks;
    }
    return QuotingError(absl::StatusCode::kNotFound, "the model knows no task '", task, "'");
  }

  absl::StatusOr<std::shared_ptr<const Subtasks>> MakeSubtasks(
      const std::vector<std::string>& instructions) const override {
    if (instructions.empty()) return absl::InvalidArgumentError("no subtask instructions given");
    for (size_t i = 0; i < instructions.size(); ++i) {
      if (instructions[i].empty()) {
        return absl::InvalidArgumentError(absl::StrCat("subtask instruction ", i, " is empty"));
      }
    }
    for (const auto& [name, subtasks] : task_subtasks_) {
      if (subtasks->instructions() == instructions) return subtasks;
    }
    try {
      // Not a training task: no thresholds, the normalisation over all tasks.
      TaskInfo unseen;
      unseen.max_expert_reward = manifest_.max_expert_reward;
      unseen.reward_offset = manifest_.reward_offset;
      unseen.reward_scale = manifest_.reward_scale;
      return std::shared_ptr<const Subtasks>(BuildSubtasks(instructions, std::move(unseen)));
    } catch (const c10::Error& e) {
      return absl::InternalError(absl::StrCat("subtask embedding failed: ", e.what_without_backtrace()));
    } catch (const std::exception& e) {
      return absl::InternalError(absl::StrCat("subtask embedding failed: ", e.what()));
    }
  }

  absl::Status ValidateFrames(const StepFrames& frames) const override {
    const auto& arch = manifest_.architecture;
    if (frames.size() != arch.cameras.size()) {
      return absl::InvalidArgumentError(absl::StrCat("expected frames of ", arch.cameras.size(),
                                                     " camera(s), got ", frames.size()));
    }
    for (size_t c = 0; c < frames.size(); ++c) {
      const cv::Mat& m = frames[c];
      if (m.empty()) {
        return absl::InvalidArgumentError(absl::StrCat("camera '", arch.cameras[c], "': empty frame"));
      }
      if (m.type() != CV_8UC3) {
        return absl::InvalidArgumentError(absl::StrCat(
            "camera '", arch.cameras[c], "': frame must be 8-bit RGB with 3 channels, got ",
            m.channels(), " channel(s)"));
      }
      if (m.rows != arch.frame_size || m.cols != arch.frame_size) {
        return absl::InvalidArgumentError(absl::StrFormat(
            "camera '%s': frame is %dx%d, the model needs %dx%d", arch.cameras[c], m.cols, m.rows,
            arch.frame_size, arch.frame_size));
      }
    }
    return absl::OkStatus();
  }

  absl::StatusOr<std::vector<StepScore>> ScoreEpisode(const std::vector<StepFrames>& frames,
                                                      const Subtasks& subtasks, int batch_size,
                                                      ScoreTiming* timing,
                                                      const SessionOptions& options) const override {
    if (frames.empty()) return absl::InvalidArgumentError("episode has no steps");
    for (size_t t = 0; t < frames.size(); ++t) {
      absl::Status s = ValidateFrames(frames[t]);
      if (!s.ok()) return absl::InvalidArgumentError(absl::StrCat("step ", t, ": ", s.message()));
    }
    const auto& impl = static_cast<const SubtasksImpl&>(subtasks);
    batch_size = std::max(1, batch_size);
    const int64_t t_count = static_cast<int64_t>(frames.size());
    const int64_t c = num_cameras();
    const int64_t k = window();
    try {
      torch::InferenceMode guard;
      // 1. Encode every frame once: (T, C, D).
      auto start = std::chrono::steady_clock::now();
      std::vector<torch::Tensor> chunks;
      std::vector<cv::Mat> batch;
      for (int64_t t = 0; t < t_count; ++t) {
        for (const cv::Mat& m : frames[static_cast<size_t>(t)]) batch.push_back(m);
        if (static_cast<int>(batch.size()) >= batch_size * c || t + 1 == t_count) {
          chunks.push_back(Encode(FramesToTensor(batch)));
          batch.clear();
        }
      }
      torch::Tensor tokens = torch::cat(chunks, 0).view({t_count, c, -1});
      const double encode_ms = MsSince(start);
      start = std::chrono::steady_clock::now();
      // 2. Windows ending at every step, in batches.
      std::optional<SubtaskCursor> cursor;
      bool every_subtask = options.subtask_rewards;
      if (options.monotonic) {
        const CursorOptions cursor_options = CursorOptionsFor(subtasks);
        every_subtask = every_subtask || cursor_options.needs_signal_values();
        cursor.emplace(subtasks.size(), cursor_options);
      }
      std::vector<StepScore> out;
      out.reserve(static_cast<size_t>(t_count));
      for (int64_t begin = 0; begin < t_count; begin += batch_size) {
        const int64_t end = std::min<int64_t>(t_count, begin + batch_size);
        const int64_t b = end - begin;
        torch::Tensor index = torch::empty({b, k}, torch::kInt64);
        torch::Tensor pad = torch::empty({b, k}, torch::kBool);
        auto index_a = index.accessor<int64_t, 2>();
        auto pad_a = pad.accessor<bool, 2>();
        for (int64_t i = 0; i < b; ++i) {
          for (int64_t j = 0; j < k; ++j) {
            const int64_t step = begin + i - (k - 1) + j;
            index_a[i][j] = std::max<int64_t>(0, step);
            pad_a[i][j] = step < 0;
          }
        }
        torch::Tensor windows = tokens.index_select(0, index.flatten()).view({b, k, c, -1});
        torch::Tensor temporal = RunTemporal(windows, pad);
        std::vector<StepScore> scores =
            Finish(temporal, impl, every_subtask, options.embeddings, [&cursor](int64_t, StepScore& s) {
              if (cursor.has_value()) {
                s.subtask = cursor->Update(
                    s.score, FailureSignalValues(s, cursor->options().failure_signal));
                s.failed = cursor->failed();
              }
            });
        for (auto& s : scores) out.push_back(std::move(s));
      }
      if (timing != nullptr) {
        timing->encode_ms += encode_ms;
        timing->temporal_ms += MsSince(start);
        timing->frames_encoded += static_cast<int>(t_count * c);
        timing->windows += static_cast<int>(t_count);
      }
      return out;
    } catch (const c10::Error& e) {
      return absl::InternalError(absl::StrCat("scoring failed: ", e.what_without_backtrace()));
    } catch (const std::exception& e) {
      // E.g. a TorchScript encoder: its interpreter reports errors as
      // std::runtime_error.
      return absl::InternalError(absl::StrCat("scoring failed: ", e.what()));
    }
  }

  absl::Status ScoreStreamSteps(const std::vector<StreamStep>& steps,
                                std::vector<absl::StatusOr<StepScore>>* results,
                                ScoreTiming* timing) const override {
    results->assign(steps.size(), absl::UnknownError("not scored"));
    std::vector<size_t> valid;
    std::vector<cv::Mat> frames;
    for (size_t i = 0; i < steps.size(); ++i) {
      const StreamStep& step = steps[i];
      if (step.session == nullptr || step.frames == nullptr) {
        (*results)[i] = absl::InvalidArgumentError("null session or frames");
        continue;
      }
      if (&step.session->model() != this) {
        (*results)[i] = absl::InvalidArgumentError("session belongs to another model");
        continue;
      }
      absl::Status s = ValidateFrames(*step.frames);
      if (!s.ok()) {
        (*results)[i] = s;
        continue;
      }
      valid.push_back(i);
      for (const cv::Mat& m : *step.frames) frames.push_back(m);
    }
    if (valid.empty()) return absl::OkStatus();
    const int64_t c = num_cameras();
    const int64_t k = window();
    // Each session's new state (window and cursor) is computed aside and
    // committed only once the whole forward pass succeeded: a step that
    // fails (an exception from LibTorch or a TorchScript encoder) leaves
    // every session of the call as it was, so its next step scores as if
    // the failed one had never been sent.
    struct Pending {
      StreamSession* session = nullptr;
      torch::Tensor step_tokens;  // (C, D) the new step
      torch::Tensor first;        // (C, D) left padding after the step
      std::optional<SubtaskCursor> cursor;
      StepScore score;
    };
    std::vector<Pending> pending(valid.size());
    try {
      torch::InferenceMode guard;
      auto start = std::chrono::steady_clock::now();
      torch::Tensor tokens = Encode(FramesToTensor(frames));  // (n*C, D)
      const int64_t d = tokens.size(1);
      tokens = tokens.view({static_cast<int64_t>(valid.size()), c, d});
      const double encode_ms = MsSince(start);
      MaybeInjectFault("encoded");
      start = std::chrono::steady_clock::now();
      // Each session's window: its last K-1 steps, then the new one.
      const int64_t b = static_cast<int64_t>(valid.size());
      std::vector<torch::Tensor> windows;
      torch::Tensor pad = torch::zeros({b, k}, torch::kBool);
      auto pad_a = pad.accessor<bool, 2>();
      for (int64_t i = 0; i < b; ++i) {
        Pending& p = pending[static_cast<size_t>(i)];
        p.session = steps[valid[static_cast<size_t>(i)]].session;
        const StreamSession::State& state = p.session->state();
        p.step_tokens = tokens[i].clone();  // (C, D)
        p.first = state.steps.empty() && p.session->steps() == 0 ? p.step_tokens : state.first;
        p.cursor = state.cursor;
        const int64_t kept = std::min<int64_t>(k - 1, static_cast<int64_t>(state.steps.size()));
        const int64_t missing = k - 1 - kept;
        std::vector<torch::Tensor> parts;
        for (int64_t j = 0; j < missing; ++j) {
          parts.push_back(p.first);
          pad_a[i][j] = true;
        }
        for (auto it = state.steps.end() - kept; it != state.steps.end(); ++it) parts.push_back(*it);
        parts.push_back(p.step_tokens);
        windows.push_back(torch::stack(parts, 0));  // (K, C, D)
      }
      torch::Tensor temporal = RunTemporal(torch::stack(windows, 0), pad);
      // All sessions of one call may use different subtask sets: score each
      // group of sessions sharing a set together.
      std::vector<bool> done(static_cast<size_t>(b), false);
      for (int64_t i = 0; i < b; ++i) {
        if (done[static_cast<size_t>(i)]) continue;
        const Subtasks* set = &pending[static_cast<size_t>(i)].session->subtasks();
        std::vector<int64_t> group;
        bool every_subtask = false;  // some session of the group needs them
        for (int64_t j = i; j < b; ++j) {
          const Pending& p = pending[static_cast<size_t>(j)];
          if (!done[static_cast<size_t>(j)] && &p.session->subtasks() == set) {
            group.push_back(j);
            done[static_cast<size_t>(j)] = true;
            every_subtask = every_subtask || p.session->options().subtask_rewards ||
                            (p.cursor.has_value() && p.cursor->options().needs_signal_values());
          }
        }
        torch::Tensor rows = temporal.index_select(0, torch::tensor(group, torch::kInt64));
        std::vector<StepScore> group_scores =
            Finish(rows, static_cast<const SubtasksImpl&>(*set), every_subtask, /*embeddings=*/false,
                   [&](int64_t g, StepScore& s) {
              auto& cursor = pending[static_cast<size_t>(group[static_cast<size_t>(g)])].cursor;
              if (cursor.has_value()) {
                s.subtask = cursor->Update(
                    s.score, FailureSignalValues(s, cursor->options().failure_signal));
                s.failed = cursor->failed();
              }
            });
        for (size_t g = 0; g < group.size(); ++g) {
          pending[static_cast<size_t>(group[g])].score = std::move(group_scores[g]);
        }
      }
      MaybeInjectFault("scored");
      if (timing != nullptr) {
        timing->encode_ms += encode_ms;
        timing->temporal_ms += MsSince(start);
        timing->frames_encoded += static_cast<int>(frames.size());
        timing->windows += static_cast<int>(b);
      }
    } catch (const c10::Error& e) {
      return FailSteps(absl::InternalError(absl::StrCat("scoring failed: ", e.what_without_backtrace())),
                       valid, results);
    } catch (const std::exception& e) {
      // E.g. a TorchScript encoder: its interpreter reports errors as
      // std::runtime_error.
      return FailSteps(absl::InternalError(absl::StrCat("scoring failed: ", e.what())), valid,
                       results);
    }
    // Commit (nothing here runs the network).
    for (size_t i = 0; i < valid.size(); ++i) {
      Pending& p = pending[i];
      StreamSession::State& state = p.session->state();
      state.first = p.first;
      state.steps.push_back(p.step_tokens);
      while (static_cast<int64_t>(state.steps.size()) > k) state.steps.pop_front();
      state.cursor = std::move(p.cursor);
      p.session->steps_++;
      (*results)[valid[i]] = std::move(p.score);
    }
    return absl::OkStatus();
  }

  RedsNet net() const { return net_; }

 private:
  // bf16 weights serve every batch (a reward must not depend on how many
  // sessions shared the call); fp32 ones small batches only.
  bool UsePacked(int64_t rows) const {
    return fast_ != nullptr &&
           (fast_->precision() == WeightPrecision::kBFloat16 || rows <= kPackedMaxRows);
  }

  // Frames (N, 3, S, S) -> tokens (N, D).
  torch::Tensor Encode(const torch::Tensor& pixels) const {
    if (!UsePacked(pixels.size(0))) return net_->EncodeFrames(pixels);
    if (fast_->has_encoder() && pixels.size(0) <= kPackedEncoderMaxFrames) {
      return fast_->EncodeFrames(pixels);
    }
    return fast_->Project(net_->EncoderFeatures(pixels));
  }

  // As RedsNet::Temporal, packed for small batches, in slices of at most
  // kMaxWindowsPerForward windows for large ones.
  torch::Tensor RunTemporal(const torch::Tensor& windows, const torch::Tensor& pad) const {
    const int64_t b = windows.size(0), rows_per_window = windows.size(1) * windows.size(2);
    if (UsePacked(b * rows_per_window)) return fast_->Temporal(windows, pad);
    if (b <= kMaxWindowsPerForward) return net_->Temporal(windows, pad);
    std::vector<torch::Tensor> parts;
    for (int64_t begin = 0; begin < b; begin += kMaxWindowsPerForward) {
      const int64_t n = std::min(kMaxWindowsPerForward, b - begin);
      parts.push_back(net_->Temporal(windows.narrow(0, begin, n), pad.narrow(0, begin, n)));
    }
    return torch::cat(parts, 0);
  }

  // `error` for every valid step of a failed ScoreStreamSteps call, and as
  // the call's status.
  static absl::Status FailSteps(const absl::Status& error, const std::vector<size_t>& valid,
                                std::vector<absl::StatusOr<StepScore>>* results) {
    for (size_t i : valid) (*results)[i] = error;
    return error;
  }

  std::shared_ptr<SubtasksImpl> BuildSubtasks(const std::vector<std::string>& instructions,
                                              TaskInfo task) const {
    torch::InferenceMode guard;
    torch::Tensor text = net_->TextFeatures(instructions);
    torch::Tensor z = net_->SubtaskEmbeddings(text).contiguous();  // (m, D)
    const int confidence_task =
        manifest_.confidence != nullptr && !task.name.empty() ? manifest_.confidence->TaskIndex(task.name)
                                                              : -1;
    return std::make_shared<SubtasksImpl>(instructions, z, std::move(task), confidence_task);
  }

  // The reward head on temporal outputs (B, L, D) and embeddings (B, D).
  torch::Tensor HeadReward(const torch::Tensor& temporal, const torch::Tensor& z) const {
    return (UsePacked(temporal.size(0) * temporal.size(1)) ? fast_->Reward(temporal, z)
                                                           : net_->Reward(temporal, z))
        .contiguous();  // (B)
  }
  // The failure head, likewise.
  torch::Tensor HeadFailureLogit(const torch::Tensor& temporal, const torch::Tensor& z) const {
    return (UsePacked(temporal.size(0) * temporal.size(1)) ? fast_->FailureLogit(temporal, z)
                                                           : net_->FailureLogit(temporal, z))
        .contiguous();  // (B)
  }

  // Similarities, subtask choice (argmax with margin, which `choose` may
  // override, e.g. with a cursor) and rewards for temporal outputs (B, L, D)
  // sharing one subtask set. With `every_subtask` the heads score every
  // window with every subtask first (StepScore::subtask_rewards and
  // failure_logits, which `choose` may read).
  // With `embeddings` every StepScore also gets its v_t.
  template <typename Choose>
  std::vector<StepScore> Finish(const torch::Tensor& temporal, const SubtasksImpl& subtasks,
                                bool every_subtask, bool embeddings, const Choose& choose) const {
    const int64_t b = temporal.size(0);
    const int m = subtasks.size();
    const double eta = manifest_.inference.eta;
    const torch::Tensor v = RedsNetImpl::LastStep(temporal).contiguous();  // (B, D)
    torch::Tensor sim = RedsNetImpl::Similarity(v, subtasks.z()).contiguous();  // (B, m)
    auto sim_a = sim.accessor<float, 2>();
    std::vector<StepScore> out(static_cast<size_t>(b));
    if (every_subtask) {
      // Row i * m + j: window i with subtask j.
      const torch::Tensor rows = temporal.repeat_interleave(m, 0);
      const torch::Tensor z = subtasks.z().repeat({b, 1});
      const torch::Tensor rewards = HeadReward(rows, z);
      const torch::Tensor logits = has_failure_head() ? HeadFailureLogit(rows, z) : torch::Tensor();
      auto rewards_a = rewards.accessor<float, 1>();
      for (int64_t i = 0; i < b; ++i) {
        StepScore& s = out[static_cast<size_t>(i)];
        s.subtask_rewards.resize(static_cast<size_t>(m));
        for (int j = 0; j < m; ++j) s.subtask_rewards[static_cast<size_t>(j)] = rewards_a[i * m + j];
      }
      if (logits.defined()) {
        auto logits_a = logits.accessor<float, 1>();
        for (int64_t i = 0; i < b; ++i) {
          StepScore& s = out[static_cast<size_t>(i)];
          s.failure_logits.resize(static_cast<size_t>(m));
          for (int j = 0; j < m; ++j) s.failure_logits[static_cast<size_t>(j)] = logits_a[i * m + j];
        }
      }
    }
    std::vector<int64_t> chosen(static_cast<size_t>(b));
    for (int64_t i = 0; i < b; ++i) {
      StepScore& s = out[static_cast<size_t>(i)];
      s.similarity.resize(static_cast<size_t>(m));
      s.score.resize(static_cast<size_t>(m));
      int best = 0;
      for (int j = 0; j < m; ++j) {
        s.similarity[static_cast<size_t>(j)] = sim_a[i][j];
        s.score[static_cast<size_t>(j)] = sim_a[i][j] + eta * (m - 1 - j);
        if (s.score[static_cast<size_t>(j)] > s.score[static_cast<size_t>(best)]) best = j;
      }
      s.subtask = best;
      choose(i, s);
      chosen[static_cast<size_t>(i)] = s.subtask;
    }
    // The reward of the chosen subtask, in a batch of its own even when every
    // subtask's was computed above: a reward must not depend on whether the
    // other subtasks' were asked for (the batch shape changes the rounding).
    torch::Tensor reward =
        HeadReward(temporal, subtasks.z().index_select(0, torch::tensor(chosen, torch::kInt64)));
    auto reward_a = reward.accessor<float, 1>();
    for (int64_t i = 0; i < b; ++i) out[static_cast<size_t>(i)].reward = reward_a[i];
    for (StepScore& s : out) {
      s.normalized_reward = (s.reward - subtasks.reward_offset()) / subtasks.reward_scale();
    }
    const ConfidenceModel* confidence = manifest_.confidence.get();
    if (confidence != nullptr || embeddings) {
      const int64_t d = v.size(1);
      const float* rows = v.data_ptr<float>();
      for (int64_t i = 0; i < b; ++i) {
        StepScore& s = out[static_cast<size_t>(i)];
        const float* row = rows + i * d;
        if (confidence != nullptr) {
          s.novelty = confidence->Novelty(subtasks.confidence_task(), s.subtask, row);
          s.confidence = confidence->Confidence(subtasks.confidence_task(), s.novelty);
        }
        if (embeddings) s.embedding.assign(row, row + d);
      }
    }
    return out;
  }

  mutable RedsNet net_;  // forward in eval mode does not modify it
  ModelManifest manifest_;
  std::unique_ptr<FastForward> fast_;  // packed small-batch forward, or null
  std::vector<std::pair<std::string, std::shared_ptr<SubtasksImpl>>> task_subtasks_;
};

std::vector<double> FailureSignalValues(const StepScore& step, FailureSignal signal) {
  switch (signal) {
    case FailureSignal::kReward:
      return step.subtask_rewards;
    case FailureSignal::kHead: {
      std::vector<double> out(step.failure_logits.size());
      for (size_t i = 0; i < out.size(); ++i) out[i] = -step.failure_logits[i];
      return out;
    }
    case FailureSignal::kSimilarity:
      break;
  }
  return {};
}

CursorOptions RewardModel::CursorOptionsFor(const Subtasks& subtasks) const {
  CursorOptions options;
  options.advance_thresholds = subtasks.advance_thresholds();
  options.failure_thresholds = subtasks.failure_thresholds();
  options.failure_patience = subtasks.failure_patience() > 0 ? subtasks.failure_patience()
                                                             : manifest().inference.failure_patience;
  options.failure_signal = subtasks.failure_signal();
  options.failure_onset = subtasks.failure_onset();
  return options;
}

// ---------------------------------------------------------------------------
// StreamSession.

StreamSession::StreamSession(std::shared_ptr<const RewardModel> model,
                             std::shared_ptr<const Subtasks> subtasks, SessionOptions options)
    : model_(std::move(model)),
      subtasks_(std::move(subtasks)),
      options_(options),
      state_(std::make_unique<State>()) {
  Reset();
}

StreamSession::~StreamSession() = default;

std::unique_ptr<StreamSession> StreamSession::Create(std::shared_ptr<const RewardModel> model,
                                                     std::shared_ptr<const Subtasks> subtasks,
                                                     SessionOptions options) {
  CHECK(model != nullptr && subtasks != nullptr);
  return std::unique_ptr<StreamSession>(
      new StreamSession(std::move(model), std::move(subtasks), options));
}

void StreamSession::Reset() {
  state_->steps.clear();
  state_->first = torch::Tensor();
  state_->cursor.reset();
  if (options_.monotonic) {
    state_->cursor.emplace(subtasks_->size(), model_->CursorOptionsFor(*subtasks_));
  }
  steps_ = 0;
}

std::unique_ptr<StreamSession> StreamSession::Fork() const {
  std::unique_ptr<StreamSession> fork(new StreamSession(model_, subtasks_, options_));
  *fork->state_ = *state_;  // tensors are immutable once stored: shared
  fork->steps_ = steps_;
  return fork;
}

absl::StatusOr<std::vector<std::vector<StepScore>>> ScoreContinuations(
    const StreamSession& session, const std::vector<std::vector<StepFrames>>& candidates,
    ScoreTiming* timing) {
  if (candidates.empty()) return absl::InvalidArgumentError("no candidates");
  const RewardModel& model = session.model();
  size_t depth = 0;
  for (size_t k = 0; k < candidates.size(); ++k) {
    if (candidates[k].empty()) {
      return absl::InvalidArgumentError(absl::StrCat("candidate ", k, " has no step"));
    }
    for (size_t j = 0; j < candidates[k].size(); ++j) {
      absl::Status valid = model.ValidateFrames(candidates[k][j]);
      if (!valid.ok()) {
        return absl::InvalidArgumentError(
            absl::StrCat("candidate ", k, " step ", j, ": ", valid.message()));
      }
    }
    depth = std::max(depth, candidates[k].size());
  }
  std::vector<std::unique_ptr<StreamSession>> forks;
  forks.reserve(candidates.size());
  for (size_t k = 0; k < candidates.size(); ++k) forks.push_back(session.Fork());
  std::vector<std::vector<StepScore>> out(candidates.size());
  for (size_t j = 0; j < depth; ++j) {
    std::vector<RewardModel::StreamStep> steps;
    std::vector<size_t> which;
    for (size_t k = 0; k < candidates.size(); ++k) {
      if (j >= candidates[k].size()) continue;
      steps.push_back({forks[k].get(), &candidates[k][j]});
      which.push_back(k);
    }
    std::vector<absl::StatusOr<StepScore>> results;
    RETURN_IF_ERROR(model.ScoreStreamSteps(steps, &results, timing));
    for (size_t i = 0; i < which.size(); ++i) {
      if (!results[i].ok()) {
        return absl::Status(results[i].status().code(),
                            absl::StrCat("candidate ", which[i], " step ", j, ": ",
                                         results[i].status().message()));
      }
      out[which[i]].push_back(std::move(*results[i]));
    }
  }
  return out;
}

absl::StatusOr<StepScore> StreamSession::Step(const StepFrames& frames) {
  std::vector<RewardModel::StreamStep> steps = {{this, &frames}};
  std::vector<absl::StatusOr<StepScore>> results;
  RETURN_IF_ERROR(model_->ScoreStreamSteps(steps, &results));
  return std::move(results[0]);
}

// ---------------------------------------------------------------------------
// Loading and saving.

absl::StatusOr<std::shared_ptr<const RewardModel>> MakeRewardModel(RedsNet net,
                                                                   ModelManifest manifest,
                                                                   const LoadOptions& options) {
  if (manifest.confidence != nullptr && manifest.confidence->dim() != manifest.architecture.embed_dim) {
    return absl::DataLossError(absl::StrCat("confidence references are ", manifest.confidence->dim(),
                                            " wide, the network's representations ",
                                            manifest.architecture.embed_dim));
  }
  try {
    std::unique_ptr<FastForward> fast;
    ASSIGN_OR_RETURN(WeightPrecision precision,
                     ParseWeightPrecision(options.weight_precision.empty()
                                              ? manifest.inference.weight_precision
                                              : options.weight_precision));
    // bf16 weights exist only in the packed forward, so they pack even when
    // packed_forward is off; fp32 packs only when asked.
    if (options.packed_forward || precision == WeightPrecision::kBFloat16) {
      net->eval();
      auto packed = FastForward::Create(*net, precision);
      if (packed.ok()) {
        fast = *std::move(packed);
      } else if (precision == WeightPrecision::kBFloat16 ||
                 packed.status().code() != absl::StatusCode::kFailedPrecondition) {
        // bf16 weights exist only in the packed forward: refuse rather than
        // serve something else than what was asked for.
        return packed.status();
      }
    }
    return std::shared_ptr<const RewardModel>(
        std::make_shared<RewardModelImpl>(std::move(net), std::move(manifest), std::move(fast)));
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("model does not run: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("model does not run: ", e.what()));
  }
}

RedsNet NetworkOf(const RewardModel& model) {
  return static_cast<const RewardModelImpl&>(model).net();
}

absl::Status SaveModel(RedsNet& net, ModelManifest manifest, const std::string& dir) {
  ASSIGN_OR_RETURN(std::string staging, MakeStagingDir(dir));
  std::vector<std::string> files = {"weights.pt"};
  absl::Status status = SaveWeights(net, (fs::path(staging) / "weights.pt").string());
  if (status.ok() && manifest.confidence != nullptr) {
    status = WriteFileAtomic((fs::path(staging) / kConfidenceFile).string(),
                             manifest.confidence->DataBytes());
    files.push_back(kConfidenceFile);
  }
  // Pre-trained files travel with the model (a TorchScript frame encoder, a
  // text tower and its vocabulary), so that it loads and embeds new
  // instructions wherever it is served; the manifest then names the copies.
  ArchitectureOptions& arch = manifest.architecture;
  std::vector<std::pair<std::string*, const char*>> travel;
  if (arch.encoder == "torchscript") travel.emplace_back(&arch.encoder_path, "encoder.pt");
  if (arch.text_encoder == "torchscript") {
    travel.emplace_back(&arch.text_encoder_path, "text_encoder.pt");
    travel.emplace_back(&arch.text_vocab_path, "text_vocab.bpe");
  }
  for (auto& [path, name] : travel) {
    if (!status.ok()) break;
    std::error_code ec;
    fs::copy_file(*path, fs::path(staging) / name, fs::copy_options::overwrite_existing, ec);
    if (ec) {
      status = absl::InternalError(absl::StrCat("cannot copy ", fs::path(*path).filename().string(),
                                                " into the model: ", ec.message()));
    }
    *path = name;
    files.push_back(name);
  }
  if (status.ok()) status = WriteManifestWithFiles(manifest, files, staging);
  if (status.ok()) status = CommitStagingDir(staging, dir);
  if (!status.ok()) {
    std::error_code ec;
    fs::remove_all(staging, ec);
  }
  return status;
}

absl::StatusOr<RedsNet> LoadNet(const std::string& dir, ModelManifest* manifest) {
  ASSIGN_OR_RETURN(*manifest, ReadModelManifest(dir));
  auto net = BuildRedsNet(WithFilesIn(manifest->architecture, dir));
  if (!net.ok()) {
    return absl::DataLossError(absl::StrCat("model cannot be rebuilt: ", net.status().message()));
  }
  RETURN_IF_ERROR(LoadWeights(*net, (fs::path(dir) / "weights.pt").string()));
  (*net)->eval();
  return *net;
}

absl::StatusOr<std::shared_ptr<const RewardModel>> RewardModel::Load(const std::string& dir,
                                                                     const LoadOptions& options) {
  // The boundary of the model library's loading (files, LibTorch): nothing
  // thrown below leaves it.
  try {
    ModelManifest manifest;
    ASSIGN_OR_RETURN(RedsNet net, LoadNet(dir, &manifest));
    return MakeRewardModel(std::move(net), std::move(manifest), options);
  } catch (const c10::Error& e) {
    return absl::DataLossError(absl::StrCat("model cannot be loaded: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::DataLossError(absl::StrCat("model cannot be loaded: ", e.what()));
  }
}

absl::Status WriteInitialModel(const ModelManifest& manifest, uint64_t seed,
                               const std::string& dir) {
  try {
    torch::manual_seed(seed);
    ASSIGN_OR_RETURN(RedsNet net, BuildRedsNet(manifest.architecture));
    return SaveModel(net, manifest, dir);
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("cannot write the model: ", e.what()));
  }
}

void SetStreamFaultHookForTesting(std::function<void(const char* stage)> hook) {
  absl::MutexLock lock(&g_fault_mu);
  delete g_fault_hook;
  g_fault_hook = hook ? new std::function<void(const char*)>(std::move(hook)) : nullptr;
  g_fault_set.store(g_fault_hook != nullptr, std::memory_order_release);
}

void SetPackedForwardTeams(bool enabled) { SetForwardTeamsEnabled(enabled); }

void SetComputeThreadsForThisThread(int threads) {
  torch::set_num_threads(threads > 0 ? threads
                                     : static_cast<int>(std::max(1u, std::thread::hardware_concurrency())));
}

}  // namespace reds
