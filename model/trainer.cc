// The REDS training loop (REDS_SPEC.md "Training objective"): each step draws
// its windows, runs the losses and updates the network with AdamW (warm-up,
// cosine decay); validation selects the best weights and stops early; the
// trained network is calibrated (calibration.h) and written as an artefact.
// Its parts live apart: the dataset's split and windows in
// internal/training_data.h, a step's frames and augmentation in
// internal/window_batch.h, the losses in internal/losses.h, checkpoints in
// internal/checkpoint.h, the frozen encoder's feature cache in
// internal/feature_cache.h.
#include "model/trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <ctime>
#include <filesystem>
#include <memory>
#include <optional>
#include <random>
#include <system_error>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "glog/logging.h"
#include "model/calibration.h"
#include "model/evaluation.h"
#include "model/internal/checkpoint.h"
#include "model/internal/feature_cache.h"
#include "model/internal/losses.h"
#include "model/internal/model_io.h"
#include "model/internal/networks.h"
#include "model/internal/sampling.h"
#include "model/internal/training_data.h"
#include "model/internal/window_batch.h"
#include "model/status_macros.h"

namespace reds {
namespace {

std::string NowIso8601() {
  std::time_t now = std::time(nullptr);
  char buf[32];
  std::strftime(buf, sizeof(buf), "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
  return buf;
}

double SecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

double MillisecondsBetween(std::chrono::steady_clock::time_point start,
                           std::chrono::steady_clock::time_point end) {
  return std::chrono::duration<double, std::milli>(end - start).count();
}

double LearningRate(const TrainOptions& o, int step) {
  const int warmup = o.warmup_fraction > 0 ? static_cast<int>(o.warmup_fraction * o.steps)
                                           : std::min(o.warmup_steps, o.steps);
  if (warmup > 0 && step < warmup) return o.lr * (step + 1) / warmup;
  const double progress =
      o.steps > warmup ? static_cast<double>(step - warmup) / (o.steps - warmup) : 1.0;
  return o.lr * 0.5 * (1.0 + std::cos(M_PI * std::min(1.0, progress)));
}

void SetLearningRate(torch::optim::AdamW* optimizer, double lr) {
  for (auto& group : optimizer->param_groups()) {
    static_cast<torch::optim::AdamWOptions&>(group.options()).lr(lr);
  }
}

// Which terms of the objective a step runs: every one, or with the
// "alternate" schedule either the reward terms or the contrastive one.
struct StepTerms {
  bool reward = true;
  bool contrastive = true;
};

// The windows of one step, as indices into its WindowBatch: the anchors are
// windows 0 .. B-1; the rest pair up with them for the losses.
struct StepWindows {
  std::vector<TrainingWindow> anchors;                  // (B)
  std::vector<std::pair<int, int>> progressive;         // (anchor window, later partner)
  std::vector<std::pair<int, int>> order;               // ranking baseline: (earlier, later)
  std::vector<std::pair<int, int>> failure_ranking;     // (failed anchor, earlier window)
  std::vector<int> canonical;                           // (B * S) canonical samples
};

// What the forward pass of a step computed, for the losses.
struct StepForward {
  torch::Tensor temporal;  // (W, L, D)
  torch::Tensor z_all;     // (M, D) every contrastive class's subtask embedding
  torch::Tensor gid;       // (W) each window's class
  torch::Tensor truth;     // (W) each window's target reward
  torch::Tensor z;         // (W, D) each window's subtask embedding
};

class Trainer {
 public:
  Trainer(const Dataset& data, ArchitectureOptions arch, TrainOptions train,
          InferenceOptions inference)
      : dataset_(data), arch_(std::move(arch)), train_(std::move(train)),
        inference_(std::move(inference)), rng_(train_.seed) {}

  absl::StatusOr<TrainResult> Run(const std::string& out_dir, const ProgressCallback& progress,
                                  const std::function<bool()>& cancel) {
    RETURN_IF_ERROR(Prepare());
    std::vector<torch::Tensor> params = net_->TrainableParameters();
    torch::optim::AdamW optimizer(
        params, torch::optim::AdamWOptions(train_.lr)
                    .betas({train_.beta1, train_.beta2})
                    .weight_decay(train_.weight_decay));
    // A checkpoint of this run: continue from it (before anything is computed
    // from the weights, the text features included).
    fingerprint_ = CheckpointFingerprint(dataset_.digest(), ToJson(arch_), ToJson(train_));
    TrainingRunState run;
    RETURN_IF_ERROR(ResumeFromCheckpoint(train_, fingerprint_, net_, &rng_, &optimizer, &run));
    const torch::Tensor text = net_->TextFeatures(data_.instructions);  // (M, text_dim)
    const auto start = std::chrono::steady_clock::now();
    RETURN_IF_ERROR(TrainSteps(text, &optimizer, params, progress, cancel, start, &run));
    if (!run.best.empty()) RestoreWeights(net_, run.best);
    net_->eval();
    ModelManifest manifest = TrainedManifest(run, SecondsSince(start));
    RETURN_IF_ERROR(Calibrate(&manifest));
    RETURN_IF_ERROR(StoreValidationMetrics(&manifest, &run.result));
    DetachFeatureCache();
    RETURN_IF_ERROR(SaveModel(net_, manifest, out_dir));
    RemoveCheckpoint();
    return run.result;
  }

 private:
  // --- Before the first step.

  // Checks the options, seeds LibTorch, builds the network (or loads the
  // model to fine-tune), indexes the data and attaches the feature cache.
  absl::Status Prepare() {
    RETURN_IF_ERROR(Validate(train_));
    RETURN_IF_ERROR(Validate(inference_));
    RETURN_IF_ERROR(CheckFailureSignal(inference_, arch_));
    if (train_.train_precision == "bf16" && !__builtin_cpu_supports("avx512bf16")) {
      LOG(WARNING) << "train_precision bf16 on a CPU without AVX-512 BF16: LibTorch emulates "
                      "bfloat16 here, and training is slower than in fp32";
    }
    torch::manual_seed(train_.seed);
    SetComputeThreadsForThisThread(train_.threads);
    if (!train_.init_model.empty()) {
      ModelManifest base;
      auto loaded = LoadNet(train_.init_model, &base);
      if (!loaded.ok()) {
        return absl::Status(loaded.status().code(),
                            absl::StrCat("cannot fine-tune from the given model: ",
                                         loaded.status().message()));
      }
      net_ = *loaded;
      // The base model's files (encoder, text tower, vocabulary) from its folder.
      arch_ = WithFilesIn(base.architecture, train_.init_model);
    } else {
      ASSIGN_OR_RETURN(net_, BuildRedsNet(arch_));
      arch_.text_dim = net_->options().text_dim;  // a text tower's width
    }
    ASSIGN_OR_RETURN(data_, IndexTrainingData(dataset_, arch_, train_));
    anchors_ = MakeAnchorSampler();
    net_->train();
    return AttachFeatureCache();
  }

  // A frozen encoder's features are computed once per distinct frame for the
  // whole run (internal/feature_cache.h); the encoder then sees frames
  // unaugmented.
  absl::Status AttachFeatureCache() {
    if (!net_->encoder().frozen()) return absl::OkStatus();
    ASSIGN_OR_RETURN(feature_cache_, MakeTrainingFeatureCache(arch_, train_, net_->feature_width()));
    if (feature_cache_ != nullptr) net_->SetFeatureCache(feature_cache_);
    return absl::OkStatus();
  }

  void DetachFeatureCache() {
    if (feature_cache_ == nullptr) return;
    LogFeatureCacheStats(*feature_cache_);
    net_->SetFeatureCache(nullptr);
    feature_cache_ = nullptr;
  }

  // --- The loop.

  absl::Status TrainSteps(const torch::Tensor& text, torch::optim::AdamW* optimizer,
                          std::vector<torch::Tensor>& params, const ProgressCallback& progress,
                          const std::function<bool()>& cancel,
                          std::chrono::steady_clock::time_point start, TrainingRunState* run) {
    TrainResult& result = run->result;
    ProgressInterval interval{start, 0};
    for (int step = run->resumed.step; step < train_.steps; ++step) {
      if (cancel && cancel()) return absl::CancelledError("training cancelled");
      const double lr = LearningRate(train_, step);
      SetLearningRate(optimizer, lr);
      ASSIGN_OR_RETURN(TrainProgress p, GuardedStep(step, text, optimizer, params));
      ++interval.steps;
      result.steps_run = step + 1;
      p.step = step + 1;
      p.total_steps = train_.steps;
      p.lr = lr;
      const bool last = step + 1 == train_.steps;
      const bool log_now = (step + 1) % train_.log_every == 0 || last;
      const bool eval_now = !data_.validation.empty() && ((step + 1) % train_.eval_every == 0 || last);
      if (eval_now) RETURN_IF_ERROR(ValidateAndSelect(step, &p, run));
      if (log_now || eval_now || result.stopped_early) Report(step, progress, &p, &interval);
      if (result.stopped_early) break;
      if (train_.checkpoint_every > 0 && (step + 1) % train_.checkpoint_every == 0 && !last) {
        RETURN_IF_ERROR(WriteRunCheckpoint(train_, fingerprint_, step + 1, SecondsSince(start), *run,
                                           net_, rng_, *optimizer));
      }
    }
    return absl::OkStatus();
  }

  // Step() with LibTorch's and a TorchScript encoder's exceptions as INTERNAL.
  absl::StatusOr<TrainProgress> GuardedStep(int step, const torch::Tensor& text,
                                            torch::optim::AdamW* optimizer,
                                            std::vector<torch::Tensor>& params) {
    try {
      return Step(text, optimizer, params);
    } catch (const c10::Error& e) {
      return absl::InternalError(absl::StrCat("training step ", step, " failed: ",
                                              e.what_without_backtrace()));
    } catch (const std::exception& e) {  // e.g. a TorchScript encoder's own exception
      return absl::InternalError(absl::StrCat("training step ", step, " failed: ", e.what()));
    }
  }

  // Validates after `step` (0-based) into `p` and keeps the best weights.
  // Model selection on both halves of the job: the reward's EPIC distance
  // (honest labels) and subtask identification. EPIC alone barely moves once
  // the reward is learnt (0.310 vs 0.318 on push) while precision still
  // climbs (0.62 -> 0.87), and picked the early, half-identifying weights.
  absl::Status ValidateAndSelect(int step, TrainProgress* p, TrainingRunState* run) {
    ASSIGN_OR_RETURN(std::vector<EvalRow> rows, RunValidation());
    const EvalRow& all = rows.back();
    p->validated = true;
    p->val_epic = all.epic;
    p->val_precision = all.precision;
    const double selection = all.epic + (1.0 - all.precision);
    if (selection < run->best_selection - 1e-6) {
      run->best_selection = selection;
      run->best = SnapshotWeights(net_);
      run->result.best_step = step + 1;
      run->evals_without_gain = 0;
    } else if (train_.patience > 0 && ++run->evals_without_gain >= train_.patience) {
      run->result.stopped_early = true;
    }
    return absl::OkStatus();
  }

  absl::StatusOr<std::vector<EvalRow>> RunValidation() {
    net_->eval();
    ModelManifest manifest;
    manifest.architecture = arch_;
    manifest.inference = inference_;
    auto model = MakeRewardModel(net_, manifest);
    if (!model.ok()) return model.status();
    auto rows = EvaluateEpisodes(**model, data_.validation);
    net_->train();
    return rows;
  }

  // The steps since the last report, for steps/s and the ETA.
  struct ProgressInterval {
    std::chrono::steady_clock::time_point start;
    int steps = 0;
  };

  void Report(int step, const ProgressCallback& progress, TrainProgress* p,
              ProgressInterval* interval) const {
    const auto now = std::chrono::steady_clock::now();
    const double secs = std::chrono::duration<double>(now - interval->start).count();
    p->steps_per_second = secs > 0 ? interval->steps / secs : 0.0;
    p->eta_seconds = p->steps_per_second > 0 ? (train_.steps - step - 1) / p->steps_per_second : 0.0;
    interval->start = now;
    interval->steps = 0;
    if (progress) progress(*p);
  }

  // --- One step: draw the windows, run the losses, update.

  absl::StatusOr<TrainProgress> Step(const torch::Tensor& text, torch::optim::AdamW* optimizer,
                                     std::vector<torch::Tensor>& params) {
    TrainProgress p;
    const StepTerms terms = DrawTerms();
    WindowBatch batch(data_.train, arch_, train_, &rng_, feature_cache_ != nullptr);
    const StepWindows windows = DrawWindows(terms, &batch);
    p.windows = batch.size();
    p.frames = batch.distinct_frames();
    const auto forward_start = std::chrono::steady_clock::now();
    ASSIGN_OR_RETURN(const StepForward f, Forward(text, &batch, &p.data_ms));
    torch::Tensor loss = torch::zeros({});
    if (terms.reward) AddRewardLosses(windows, f, &loss, &p);
    if (arch_.failure_head && train_.failure_head_weight > 0) {
      AddFailureHeadLoss(batch.samples(), f, &loss, &p);
    }
    if (terms.contrastive) AddContrastiveLoss(batch.samples(), f, &loss, &p);
    const auto backward_start = std::chrono::steady_clock::now();
    p.forward_ms = MillisecondsBetween(forward_start, backward_start) - p.data_ms;
    optimizer->zero_grad();
    if (loss.requires_grad()) {
      loss.backward();
      if (train_.grad_clip > 0) torch::nn::utils::clip_grad_norm_(params, train_.grad_clip);
      optimizer->step();
    }
    p.loss = loss.item<double>();
    p.backward_ms = MillisecondsBetween(backward_start, std::chrono::steady_clock::now());
    return p;
  }

  StepTerms DrawTerms() {
    StepTerms terms{true, train_.use_contrastive};
    if (train_.schedule == "alternate" && train_.use_contrastive) {
      const bool pick_reward = std::bernoulli_distribution(0.5)(rng_);
      terms.reward = pick_reward;
      terms.contrastive = !pick_reward;
    }
    return terms;
  }

  // The anchors, then each loss's partners, in this order (each draw
  // advances the sampler).
  StepWindows DrawWindows(const StepTerms& terms, WindowBatch* batch) {
    StepWindows w;
    for (int i = 0; i < train_.batch_size; ++i) {
      w.anchors.push_back(DrawAnchor());
      batch->Add(w.anchors.back());
    }
    if (terms.reward && train_.use_progressive) w.progressive = DrawProgressivePartners(w.anchors, batch);
    if (terms.reward && (train_.reward_loss == "ranking" || train_.reward_loss == "rank2reward")) {
      w.order = DrawOrderPartners(w.anchors, batch);
    }
    if (terms.reward && train_.failure_ranking > 0) {
      w.failure_ranking = DrawFailureRankingPartners(w.anchors, batch);
    }
    if (terms.reward && train_.reward_loss == "epic") w.canonical = DrawCanonical(batch);
    return w;
  }

  // An anchor window (TrainOptions::anchor_sampling).
  TrainingWindow DrawAnchor() { return data_.windows[anchors_->Draw(rng_)]; }

  // A window by frame: the canonical samples' distribution.
  TrainingWindow DrawWindow() {
    std::uniform_int_distribution<size_t> pick(0, data_.windows.size() - 1);
    return data_.windows[pick(rng_)];
  }

  // Progressive partners of expert anchors: a later step of the episode.
  std::vector<std::pair<int, int>> DrawProgressivePartners(const std::vector<TrainingWindow>& anchors,
                                                           WindowBatch* batch) {
    std::vector<std::pair<int, int>> out;  // (anchor window, partner window)
    std::uniform_int_distribution<int> offset(1, train_.progressive_max_offset);
    for (size_t i = 0; i < anchors.size(); ++i) {
      const TrainingWindow& a = anchors[i];
      const EpisodeInfo& info = InfoOf(a);
      if (info.source != EpisodeSource::kExpert || Failed(a)) continue;
      const int later = ProgressivePartnerStep(info, a.step, offset(rng_));
      if (later < 0) continue;
      out.emplace_back(static_cast<int>(i), batch->Add({a.episode, later}));
    }
    return out;
  }

  // Ranking baseline: each expert anchor against another step of its
  // episode, earlier or later.
  std::vector<std::pair<int, int>> DrawOrderPartners(const std::vector<TrainingWindow>& anchors,
                                                     WindowBatch* batch) {
    std::vector<std::pair<int, int>> out;  // (earlier window, later window)
    for (size_t i = 0; i < anchors.size(); ++i) {
      const TrainingWindow& a = anchors[i];
      const EpisodeInfo& info = InfoOf(a);
      if (info.source != EpisodeSource::kExpert || Failed(a) || info.num_steps < 2) continue;
      std::uniform_int_distribution<int> other(0, info.num_steps - 2);
      int step = other(rng_);
      if (step >= a.step) ++step;  // any step but the anchor's
      if (info.labels[static_cast<size_t>(step)] < 0 || info.failed_at(step)) continue;
      const int partner = batch->Add({a.episode, step});
      const int anchor = static_cast<int>(i);
      out.push_back(step < a.step ? std::make_pair(partner, anchor) : std::make_pair(anchor, partner));
    }
    return out;
  }

  // Failure ranking: each failed anchor against a window of its episode
  // from the 20 steps before the failure.
  std::vector<std::pair<int, int>> DrawFailureRankingPartners(const std::vector<TrainingWindow>& anchors,
                                                              WindowBatch* batch) {
    std::vector<std::pair<int, int>> out;  // (failed anchor, earlier window)
    for (size_t i = 0; i < anchors.size(); ++i) {
      const TrainingWindow& a = anchors[i];
      const EpisodeInfo& info = InfoOf(a);
      if (!Failed(a) || info.failed_from < 1) continue;
      std::uniform_int_distribution<int> before(std::max(0, info.failed_from - 20), info.failed_from - 1);
      const int step = before(rng_);
      if (info.labels[static_cast<size_t>(step)] < 0) continue;
      out.emplace_back(static_cast<int>(i), batch->Add({a.episode, step}));
    }
    return out;
  }

  // The EPIC loss's canonical samples: S per anchor, drawn from a shared pool
  // of TrainOptions::canonical_pool windows (or fresh windows without one).
  std::vector<int> DrawCanonical(WindowBatch* batch) {
    std::vector<int> pool;
    for (int i = 0; i < train_.canonical_pool; ++i) pool.push_back(batch->Add(DrawWindow()));
    std::uniform_int_distribution<size_t> pick_pool(0, pool.empty() ? 0 : pool.size() - 1);
    std::vector<int> canonical;  // (B * S) window indices
    for (int i = 0; i < train_.batch_size * train_.epic_samples; ++i) {
      canonical.push_back(pool.empty() ? batch->Add(DrawWindow()) : pool[pick_pool(rng_)]);
    }
    return canonical;
  }

  absl::StatusOr<StepForward> Forward(const torch::Tensor& text, WindowBatch* batch, double* data_ms) {
    StepForward f;
    {
      // The heads and the losses below take fp32 inputs whatever the
      // precision of the network's trunk.
      std::optional<CpuAutocast> bf16;
      if (train_.train_precision == "bf16") bf16.emplace(/*enabled=*/true, at::kBFloat16);
      torch::Tensor pad;
      ASSIGN_OR_RETURN(torch::Tensor tokens, batch->Encode(net_, &pad, data_ms));
      f.temporal = net_->Temporal(tokens, pad).to(torch::kFloat);   // (W, L, D)
      f.z_all = net_->SubtaskEmbeddings(text).to(torch::kFloat);    // (M, D)
    }
    std::vector<int64_t> gid;
    std::vector<float> truth;
    for (const TrainingWindow& w : batch->samples()) {
      gid.push_back(SubtaskClass(w));
      truth.push_back(TrueReward(w));
    }
    f.gid = torch::tensor(gid, torch::kInt64);
    f.truth = torch::tensor(truth);
    f.z = f.z_all.index_select(0, f.gid);                       // (W, D)
    return f;
  }

  // The reward terms of the objective (the reward loss, the progressive and
  // failure ranking terms), added to *loss in this order.
  void AddRewardLosses(const StepWindows& w, const StepForward& f, torch::Tensor* loss,
                       TrainProgress* p) {
    torch::Tensor reward = net_->Reward(f.temporal, f.z);        // (W)
    AddRewardLoss(w, f, reward, loss, p);
    if (!w.progressive.empty()) {
      std::vector<int64_t> early, late;
      for (const auto& [anchor, partner] : w.progressive) {
        early.push_back(anchor);
        late.push_back(partner);
      }
      torch::Tensor prog = ProgressiveLoss(reward.index_select(0, torch::tensor(early)),
                                           reward.index_select(0, torch::tensor(late)),
                                           train_.progressive_epsilon, train_.progressive_sum);
      p->progressive = prog.item<double>();
      *loss = *loss + prog;
    }
    if (!w.failure_ranking.empty()) AddFailureRankingLoss(w, f, reward, loss, p);
  }

  // The reward loss of TrainOptions::reward_loss on the anchors (its value
  // reported as TrainProgress::epic).
  void AddRewardLoss(const StepWindows& w, const StepForward& f, const torch::Tensor& reward,
                     torch::Tensor* loss, TrainProgress* p) {
    const int b = train_.batch_size;
    const int s = train_.epic_samples;
    torch::Tensor anchor_idx = torch::arange(b, torch::kInt64);
    if (train_.reward_loss == "epic") {
      torch::Tensor canon_idx = torch::tensor(std::vector<int64_t>(w.canonical.begin(), w.canonical.end()));
      torch::Tensor epic = EpicLoss(reward.index_select(0, anchor_idx),
                                    reward.index_select(0, canon_idx).view({b, s}),
                                    f.truth.index_select(0, anchor_idx),
                                    f.truth.index_select(0, canon_idx).view({b, s}));
      p->epic = epic.item<double>();
      *loss = *loss + epic;
    } else if (train_.reward_loss == "regression") {
      torch::Tensor mse = torch::mse_loss(reward.index_select(0, anchor_idx),
                                          f.truth.index_select(0, anchor_idx));
      p->epic = mse.item<double>();
      *loss = *loss + mse;
    } else if (train_.reward_loss == "discriminator") {
      torch::Tensor bce = DiscriminatorLoss(w.anchors, reward.index_select(0, anchor_idx), Negatives::kFailed);
      p->epic = bce.item<double>();
      *loss = *loss + bce;
    } else if (train_.reward_loss == "ranking" || train_.reward_loss == "rank2reward") {
      torch::Tensor term = torch::zeros({});
      if (!w.order.empty()) term = RankingLoss(w.order, reward);
      // Rank2Reward's second part: the agent's data below the experts'.
      if (train_.reward_loss == "rank2reward") {
        term = term + DiscriminatorLoss(w.anchors, reward.index_select(0, anchor_idx), Negatives::kRollouts);
      }
      p->epic = term.item<double>();
      *loss = *loss + term;
    }
  }

  // -log sigmoid(r_later - r_earlier) over the (earlier, later) pairs: the
  // later window of an expert episode ranks above.
  static torch::Tensor RankingLoss(const std::vector<std::pair<int, int>>& order, const torch::Tensor& reward) {
    std::vector<int64_t> early, late;
    for (const auto& [e, l] : order) {
      early.push_back(e);
      late.push_back(l);
    }
    return torch::softplus(reward.index_select(0, torch::tensor(early)) -
                           reward.index_select(0, torch::tensor(late)))
        .mean();
  }

  // Which windows a discriminator takes as its class 0: the failure phases
  // only (ORIL-style; a rollout before its labelled failure is unlabelled and
  // left out), or every window of a rollout (Rank2Reward-style: the agent's
  // data against the experts', whatever its labels).
  enum class Negatives { kFailed, kRollouts };

  // A discriminator of expert windows (class 1) against `negatives_are`
  // (class 0), each class weighted to half the loss; a batch without one of
  // the classes gives that class no term. Against every rollout window a
  // batch needs both classes, so that data without rollouts leaves the
  // ranking alone (ORIL-style batches keep their expert half).
  // `logits`: (B) the anchors' rewards.
  torch::Tensor DiscriminatorLoss(const std::vector<TrainingWindow>& anchors, const torch::Tensor& logits,
                                  Negatives negatives_are) {
    std::vector<float> target, weight;
    std::vector<bool> negative;
    int64_t positives = 0, negatives = 0;
    for (const TrainingWindow& a : anchors) {
      const bool expert = InfoOf(a).source == EpisodeSource::kExpert && !Failed(a);
      const bool is_negative = negatives_are == Negatives::kFailed ? Failed(a) : !expert;
      target.push_back(expert ? 1.0f : 0.0f);
      negative.push_back(is_negative);
      positives += expert;
      negatives += is_negative;
    }
    if (negatives_are == Negatives::kRollouts && (positives == 0 || negatives == 0)) {
      return torch::zeros({});
    }
    for (size_t i = 0; i < anchors.size(); ++i) {
      const bool expert = target[i] > 0;
      weight.push_back(expert ? 0.5f / static_cast<float>(positives)
                              : negative[i] ? 0.5f / static_cast<float>(negatives) : 0.0f);
    }
    return torch::binary_cross_entropy_with_logits(logits, torch::tensor(target), torch::tensor(weight),
                                                   /*pos_weight=*/{}, at::Reduction::Sum);
  }

  // Failure ranking: a failed window's reward, for every subtask of its
  // task (so that whichever subtask inference picks for it, its reward was
  // trained), below that of an earlier window of its episode by a margin.
  void AddFailureRankingLoss(const StepWindows& w, const StepForward& f, const torch::Tensor& reward,
                             torch::Tensor* loss, TrainProgress* p) {
    std::vector<int64_t> rows, classes, earlier;
    for (const auto& [anchor, before] : w.failure_ranking) {
      const TrainingEpisode& e = data_.train[static_cast<size_t>(w.anchors[static_cast<size_t>(anchor)].episode)];
      for (int c : data_.tasks[static_cast<size_t>(e.task)].classes) {
        rows.push_back(anchor);
        classes.push_back(c);
        earlier.push_back(before);
      }
    }
    torch::Tensor failed_reward = net_->Reward(f.temporal.index_select(0, torch::tensor(rows)),
                                               f.z_all.index_select(0, torch::tensor(classes)));  // (R)
    torch::Tensor earlier_reward = reward.index_select(0, torch::tensor(earlier));                // (R)
    torch::Tensor rank = torch::relu(train_.progressive_epsilon + failed_reward - earlier_reward).mean();
    p->failure_ranking = rank.item<double>();
    *loss = *loss + train_.failure_ranking * rank;
  }

  // The failure head on every window of the step, each with its own
  // subtask: in a failure phase or not, the two classes weighted equally.
  void AddFailureHeadLoss(const std::vector<TrainingWindow>& all, const StepForward& f,
                          torch::Tensor* loss, TrainProgress* p) {
    std::vector<float> target;
    for (const TrainingWindow& w : all) target.push_back(Failed(w) ? 1.0f : 0.0f);
    const double positives = std::count(target.begin(), target.end(), 1.0f);
    const double negatives = static_cast<double>(target.size()) - positives;
    torch::Tensor logit = net_->FailureLogit(f.temporal, f.z);               // (W)
    torch::Tensor bce = torch::binary_cross_entropy_with_logits(
        logit, torch::tensor(target), /*weight=*/{},
        torch::full({1}, positives > 0 ? std::max(1.0, negatives / positives) : 1.0));
    p->failure_head = bce.item<double>();
    *loss = *loss + train_.failure_head_weight * bce;
  }

  // The contrastive term: each window's v_t with its subtask embedding, the
  // windows outside failure phases by subtask class; failed windows form
  // classes of their own with TrainOptions::failure_contrastive "separate".
  void AddContrastiveLoss(const std::vector<TrainingWindow>& all, const StepForward& f,
                          torch::Tensor* loss, TrainProgress* p) {
    torch::Tensor v = RedsNetImpl::LastStep(f.temporal);                   // (W, D)
    std::vector<int64_t> ok_idx, fail_idx;
    for (int i = 0; i < train_.batch_size; ++i) {
      (Failed(all[static_cast<size_t>(i)]) ? fail_idx : ok_idx).push_back(i);
    }
    torch::Tensor cont = torch::zeros({});
    if (ok_idx.size() >= 2) {
      torch::Tensor idx = torch::tensor(ok_idx);
      torch::Tensor labels = f.gid.index_select(0, idx);
      cont = cont + SupConLoss(torch::cat({v.index_select(0, idx), f.z.index_select(0, idx)}, 0),
                               torch::cat({labels, labels}, 0), train_.temperature);
    }
    if (!fail_idx.empty() && train_.failure_contrastive == "separate") {
      // Failed windows apart from the text embedding of the subtask they
      // failed in.
      const int64_t m_total = f.z_all.size(0);
      torch::Tensor idx = torch::tensor(fail_idx);
      torch::Tensor labels = f.gid.index_select(0, idx);
      cont = cont + SupConLoss(torch::cat({v.index_select(0, idx), f.z.index_select(0, idx)}, 0),
                               torch::cat({labels + m_total, labels}, 0), train_.temperature);
    }
    p->contrastive = cont.item<double>();
    *loss = *loss + cont;
  }

  const EpisodeInfo& InfoOf(const TrainingWindow& s) const {
    return data_.train[static_cast<size_t>(s.episode)].episode->info();
  }
  // The contrastive class (= embedding row) of the window's subtask: its
  // distinct instruction.
  int SubtaskClass(const TrainingWindow& s) const {
    const TrainingEpisode& e = data_.train[static_cast<size_t>(s.episode)];
    const int label = InfoOf(s).labels[static_cast<size_t>(s.step)];
    return data_.tasks[static_cast<size_t>(e.task)].classes[static_cast<size_t>(label)];
  }
  bool Failed(const TrainingWindow& s) const { return InfoOf(s).failed_at(s.step); }
  // Groups of anchor_sampling "subtask": a task's subtask, in a failure
  // phase or not.
  std::unique_ptr<AnchorSampler> MakeAnchorSampler() const {
    std::vector<int64_t> group_of;
    group_of.reserve(data_.windows.size());
    for (const TrainingWindow& w : data_.windows) {
      const int task = data_.train[static_cast<size_t>(w.episode)].task;
      const int label = InfoOf(w).labels[static_cast<size_t>(w.step)];
      group_of.push_back((static_cast<int64_t>(task) << 32) | (static_cast<int64_t>(label) << 1) |
                         (Failed(w) ? 1 : 0));
    }
    auto sampler = std::make_unique<AnchorSampler>(group_of, train_.anchor_sampling == "subtask");
    if (train_.anchor_sampling == "subtask") {
      LOG(INFO) << "anchors drawn by subtask: " << sampler->num_groups() << " groups";
    }
    return sampler;
  }
  float TrueReward(const TrainingWindow& s) const {
    return TrainingTargetReward(InfoOf(s), s.step, train_.failure_reward == "minus_one");
  }

  // --- After the last step.

  // The manifest of the trained network before calibration: architecture,
  // inference options, the data's digest, the tasks and how training ran.
  ModelManifest TrainedManifest(const TrainingRunState& run, double seconds) const {
    ModelManifest manifest;
    manifest.created = NowIso8601();
    manifest.architecture = arch_;
    manifest.inference = inference_;
    manifest.data_digest = dataset_.digest();
    nlohmann::json train_json = ManifestTrainingJson(train_);
    train_json["steps_run"] = run.result.steps_run;
    train_json["stopped_early"] = run.result.stopped_early;
    train_json["best_step"] = run.result.best_step;
    train_json["contrastive_classes"] = data_.instructions.size();
    train_json["train_episodes"] = data_.train.size();
    train_json["validation_episodes"] = data_.validation.size();
    train_json["seconds"] = run.resumed.seconds + seconds;
    if (!run.resumed.resumed_at.empty()) train_json["resumed_at"] = run.resumed.resumed_at;
    manifest.training = train_json;
    for (const TrainingTask& task : data_.tasks) {
      TaskInfo info;
      info.name = task.name;
      info.instructions = task.instructions;
      manifest.tasks.push_back(info);
    }
    return manifest;
  }

  // Thresholds, normalisation and confidence from the training split, the
  // rule chosen on the validation split (calibration.h).
  absl::Status Calibrate(ModelManifest* manifest) {
    ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> model, MakeRewardModel(net_, *manifest));
    return CalibrateModel(*model, {data_.TrainEpisodes(), data_.validation}, train_.seed, manifest);
  }

  // The calibrated model's final validation metrics (manifest "metrics").
  absl::Status StoreValidationMetrics(ModelManifest* manifest, TrainResult* result) {
    if (data_.validation.empty()) return absl::OkStatus();
    ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> model, MakeRewardModel(net_, *manifest));
    ASSIGN_OR_RETURN(std::vector<EvalRow> rows, EvaluateEpisodes(*model, data_.validation));
    nlohmann::json metrics = nlohmann::json::object();
    for (const EvalRow& row : rows) {
      metrics[row.split] = {{"episodes", row.episodes}, {"frames", row.frames},
                            {"epic", row.epic}, {"precision", row.precision}};
    }
    manifest->metrics = {{"validation", metrics}};
    result->metrics = manifest->metrics;
    return absl::OkStatus();
  }

  // The model supersedes the run's checkpoint.
  void RemoveCheckpoint() const {
    if (train_.checkpoint_dir.empty()) return;
    std::error_code ec;
    std::filesystem::remove_all(train_.checkpoint_dir, ec);
    if (ec) LOG(WARNING) << "cannot remove the checkpoint " << train_.checkpoint_dir << ": " << ec.message();
  }

  const Dataset& dataset_;
  ArchitectureOptions arch_;
  TrainOptions train_;
  InferenceOptions inference_;
  std::mt19937_64 rng_;
  std::unique_ptr<AnchorSampler> anchors_;  // made by Prepare
  std::shared_ptr<FrameFeatureCache> feature_cache_;  // frozen encoders only
  RedsNet net_{nullptr};
  TrainingData data_;
  nlohmann::json fingerprint_;  // the run's checkpoint fingerprint
};

}  // namespace

ProgressCallback LogProgress() {
  return [](const TrainProgress& p) {
    std::string line = absl::StrFormat(
        "step %d/%d  loss %.4f  epic %.4f  prog %.4f  cont %.4f  rank %.4f  fail %.4f  lr %.2e"
        "  %.2f steps/s"
        "  ETA %.0fs  (%d windows, %d frames: data %.0f ms, fwd %.0f ms, bwd %.0f ms)",
        p.step, p.total_steps, p.loss, p.epic, p.progressive, p.contrastive, p.failure_ranking, p.failure_head, p.lr,
        p.steps_per_second, p.eta_seconds, p.windows, p.frames, p.data_ms, p.forward_ms,
        p.backward_ms);
    if (p.validated) {
      absl::StrAppendFormat(&line, "  | val epic %.4f precision %.3f", p.val_epic, p.val_precision);
    }
    LOG(INFO) << line;
  };
}

absl::StatusOr<TrainResult> Train(const Dataset& data, const ArchitectureOptions& arch,
                                  const TrainOptions& train, const InferenceOptions& inference,
                                  const std::string& out_dir, const ProgressCallback& progress,
                                  const std::function<bool()>& cancel) {
  Trainer trainer(data, arch, train, inference);
  return trainer.Run(out_dir, progress, cancel);
}

}  // namespace reds
