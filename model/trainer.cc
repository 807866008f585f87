// REDS training loop (REDS_SPEC.md "Training objective"): window sampling,
// augmentation, the three losses, AdamW with warm-up and cosine decay,
// validation with early stopping, thresholds and normalisation, and the
// artefact.
#include "model/trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <ctime>
#include <filesystem>
#include <random>
#include <sstream>
#include <thread>
#include <unordered_map>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "glog/logging.h"
#include "model/artefact.h"
#include "model/calibration.h"
#include "model/confidence.h"
#include "model/evaluation.h"
#include "model/internal/checkpoint.h"
#include "model/internal/feature_cache.h"
#include "model/internal/losses.h"
#include "model/internal/model_io.h"
#include "model/internal/networks.h"
#include "model/internal/sampling.h"
#include "model/reward_metrics.h"
#include "model/status_macros.h"
#include "opencv2/imgproc.hpp"

namespace reds {
namespace {

// A window of the training data: the K steps ending at `step` of `episode`.
struct Sample {
  int episode = 0;
  int step = 0;
};

// What the trainer knows of each training episode.
struct EpisodeEntry {
  const Episode* episode = nullptr;
  std::vector<int> camera_index;  // model camera c -> the episode's camera index
  int task = 0;                   // index into the task table
};

struct TaskEntry {
  std::string name;
  std::vector<std::string> instructions;
  std::vector<int> classes;  // (m) subtask -> distinct-instruction class
};

std::string NowIso8601() {
  std::time_t now = std::time(nullptr);
  char buf[32];
  std::strftime(buf, sizeof(buf), "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
  return buf;
}

// Collects the windows of one training step, encodes each distinct frame
// instance once and hands back the windows' frame tokens.
class WindowBatch {
 public:
  // `cached`: the network's frozen encoder has a feature cache, so frames
  // reach it unaugmented (an augmented frame would be a new one each draw).
  WindowBatch(const std::vector<EpisodeEntry>& episodes, const ArchitectureOptions& arch,
              const TrainOptions& train, std::mt19937_64* rng, bool cached = false)
      : episodes_(episodes), arch_(arch), train_(train), rng_(rng), cached_(cached) {}

  // Adds a window; returns its index.
  int Add(const Sample& sample) {
    const int w = static_cast<int>(windows_.size());
    windows_.push_back(sample);
    // With tube augmentation the window is its own augmentation group, so its
    // frames are distinct instances; otherwise frames are shared by windows.
    const int group = train_.tube_augmentation ? w : -1;
    for (int j = 0; j < arch_.window; ++j) {
      const int step = std::max(0, sample.step - (arch_.window - 1) + j);
      for (size_t c = 0; c < arch_.cameras.size(); ++c) {
        const uint64_t key = (static_cast<uint64_t>(sample.episode) << 44) |
                             (static_cast<uint64_t>(c) << 40) | (static_cast<uint64_t>(step) << 20) |
                             static_cast<uint64_t>(group + 1);
        auto it = frame_index_.find(key);
        if (it == frame_index_.end()) {
          it = frame_index_.emplace(key, static_cast<int>(frames_.size())).first;
          frames_.push_back({sample.episode, static_cast<int>(c), step, group});
        }
        index_.push_back(it->second);
      }
    }
    return w;
  }

  int size() const { return static_cast<int>(windows_.size()); }
  int distinct_frames() const { return static_cast<int>(frames_.size()); }
  const std::vector<Sample>& samples() const { return windows_; }

  // Returns (W, K, C, D) tokens and fills (W, K) padding flags; adds the
  // time spent loading and augmenting frames to *data_ms.
  absl::StatusOr<torch::Tensor> Encode(RedsNet& net, torch::Tensor* pad, double* data_ms) {
    const auto start = std::chrono::steady_clock::now();
    std::vector<cv::Mat> images;
    images.reserve(frames_.size());
    for (const FrameRef& f : frames_) {
      ASSIGN_OR_RETURN(cv::Mat m, LoadFrame(f));
      images.push_back(std::move(m));
    }
    if (!cached_) Augment(&images);
    torch::Tensor pixels = FramesToTensor(images);                   // (N, 3, S, S)
    *data_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    torch::Tensor tokens = net->EncodeFrames(pixels);                // (N, D)
    const int64_t w = size(), k = arch_.window, c = static_cast<int64_t>(arch_.cameras.size());
    torch::Tensor index = torch::tensor(index_, torch::kInt64);
    *pad = torch::zeros({w, k}, torch::kBool);
    auto pad_a = pad->accessor<bool, 2>();
    for (int64_t i = 0; i < w; ++i) {
      for (int64_t j = 0; j < k; ++j) pad_a[i][j] = windows_[static_cast<size_t>(i)].step - (k - 1) + j < 0;
    }
    return tokens.index_select(0, index).view({w, k, c, -1});
  }

 private:
  struct FrameRef {
    int episode, camera, step, group;
  };

  absl::StatusOr<cv::Mat> LoadFrame(const FrameRef& f) const {
    const EpisodeEntry& e = episodes_[static_cast<size_t>(f.episode)];
    return e.episode->LoadFrame(e.camera_index[static_cast<size_t>(f.camera)], f.step);
  }

  // Random shift (replicate-pad, then crop back) and colour jitter
  // (brightness, contrast, saturation) on the uint8 frames, with OpenCV; one
  // draw per frame instance, or per window with tube augmentation.
  void Augment(std::vector<cv::Mat>* images) {
    if (train_.shift_pad <= 0 && train_.color_jitter <= 0) return;
    std::unordered_map<int, std::array<float, 5>> group_params;
    std::uniform_int_distribution<int> shift(0, 2 * train_.shift_pad);
    std::uniform_real_distribution<float> jitter(1.0f - static_cast<float>(train_.color_jitter),
                                                 1.0f + static_cast<float>(train_.color_jitter));
    auto draw = [&]() {
      return std::array<float, 5>{static_cast<float>(shift(*rng_)), static_cast<float>(shift(*rng_)),
                                  jitter(*rng_), jitter(*rng_), jitter(*rng_)};
    };
    const int p = train_.shift_pad;
    cv::Mat f, gray, gray3;
    for (size_t i = 0; i < images->size(); ++i) {
      const int group = frames_[i].group;
      std::array<float, 5> q;
      if (group >= 0) {
        auto it = group_params.find(group);
        if (it == group_params.end()) it = group_params.emplace(group, draw()).first;
        q = it->second;
      } else {
        q = draw();
      }
      cv::Mat& image = (*images)[i];
      if (p > 0) {
        cv::Mat padded;  // fresh per frame: `image` keeps a view into it
        cv::copyMakeBorder(image, padded, p, p, p, p, cv::BORDER_REPLICATE);
        image = padded(cv::Rect(static_cast<int>(q[0]), static_cast<int>(q[1]), image.cols, image.rows));
      }
      if (train_.color_jitter > 0) {
        image.convertTo(f, CV_32FC3, q[2] / 255.0);                       // brightness
        const cv::Scalar mean = cv::mean(f);
        const double m = (mean[0] + mean[1] + mean[2]) / 3.0;
        f.convertTo(f, -1, q[3], m * (1.0 - q[3]));                       // contrast
        cv::cvtColor(f, gray, cv::COLOR_RGB2GRAY);
        cv::cvtColor(gray, gray3, cv::COLOR_GRAY2RGB);
        cv::addWeighted(f, q[4], gray3, 1.0 - q[4], 0.0, f);              // saturation
        f.convertTo(image, CV_8UC3, 255.0);                               // saturates to [0, 255]
      }
    }
  }

  const std::vector<EpisodeEntry>& episodes_;
  const ArchitectureOptions& arch_;
  const TrainOptions& train_;
  std::mt19937_64* rng_;
  bool cached_;
  std::vector<Sample> windows_;
  std::vector<FrameRef> frames_;
  std::unordered_map<uint64_t, int> frame_index_;
  std::vector<int64_t> index_;  // (W * K * C) into frames_
};

// Snapshot of all parameters and buffers, for keeping the best model.
std::vector<torch::Tensor> Snapshot(RedsNet& net) {
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> out;
  for (auto& p : net->parameters()) out.push_back(p.detach().clone());
  for (auto& b : net->buffers()) out.push_back(b.detach().clone());
  return out;
}

void Restore(RedsNet& net, const std::vector<torch::Tensor>& snapshot) {
  torch::NoGradGuard no_grad;
  size_t i = 0;
  for (auto& p : net->parameters()) p.copy_(snapshot[i++]);
  for (auto& b : net->buffers()) b.copy_(snapshot[i++]);
}

double SecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

double LearningRate(const TrainOptions& o, int step) {
  const int warmup = o.warmup_fraction > 0 ? static_cast<int>(o.warmup_fraction * o.steps)
                                           : std::min(o.warmup_steps, o.steps);
  if (warmup > 0 && step < warmup) return o.lr * (step + 1) / warmup;
  const double progress =
      o.steps > warmup ? static_cast<double>(step - warmup) / (o.steps - warmup) : 1.0;
  return o.lr * 0.5 * (1.0 + std::cos(M_PI * std::min(1.0, progress)));
}

class Trainer {
 public:
  Trainer(const Dataset& data, ArchitectureOptions arch, TrainOptions train,
          InferenceOptions inference)
      : data_(data), arch_(std::move(arch)), train_(std::move(train)),
        inference_(std::move(inference)), rng_(train_.seed) {}

  absl::StatusOr<TrainResult> Run(const std::string& out_dir, const ProgressCallback& progress,
                                  const std::function<bool()>& cancel) {
    RETURN_IF_ERROR(Validate(train_));
    RETURN_IF_ERROR(Validate(inference_));
    RETURN_IF_ERROR(CheckFailureSignal());
    torch::manual_seed(train_.seed);
    SetThreads();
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
    RETURN_IF_ERROR(IndexData());
    net_->train();
    RETURN_IF_ERROR(AttachFeatureCache());

    std::vector<torch::Tensor> params = net_->TrainableParameters();
    torch::optim::AdamW optimizer(
        params, torch::optim::AdamWOptions(train_.lr)
                    .betas({train_.beta1, train_.beta2})
                    .weight_decay(train_.weight_decay));

    // A checkpoint of this run: continue from it (before anything is computed
    // from the weights, the text features included).
    const nlohmann::json fingerprint = CheckpointFingerprint(data_.digest(), ToJson(arch_), ToJson(train_));
    RunState run;
    RETURN_IF_ERROR(ResumeIfCheckpointed(fingerprint, &optimizer, &run));
    TrainResult& result = run.result;
    torch::Tensor text = net_->TextFeatures(all_instructions_);  // (M, text_dim)

    auto start = std::chrono::steady_clock::now();
    auto interval_start = start;
    int interval_steps = 0;
    for (int step = run.resumed.step; step < train_.steps; ++step) {
      if (cancel && cancel()) return absl::CancelledError("training cancelled");
      const double lr = LearningRate(train_, step);
      for (auto& group : optimizer.param_groups()) {
        static_cast<torch::optim::AdamWOptions&>(group.options()).lr(lr);
      }
      TrainProgress p;
      try {
        ASSIGN_OR_RETURN(p, Step(text, &optimizer, params));
      } catch (const c10::Error& e) {
        return absl::InternalError(absl::StrCat("training step ", step, " failed: ",
                                                e.what_without_backtrace()));
      } catch (const std::exception& e) {  // e.g. a TorchScript encoder's own exception
        return absl::InternalError(absl::StrCat("training step ", step, " failed: ", e.what()));
      }
      ++interval_steps;
      result.steps_run = step + 1;
      p.step = step + 1;
      p.total_steps = train_.steps;
      p.lr = lr;
      const bool log_now = (step + 1) % train_.log_every == 0 || step + 1 == train_.steps;
      const bool eval_now = !val_.empty() && ((step + 1) % train_.eval_every == 0 || step + 1 == train_.steps);
      if (eval_now) {
        ASSIGN_OR_RETURN(std::vector<EvalRow> rows, RunValidation());
        const EvalRow& all = rows.back();
        p.validated = true;
        p.val_epic = all.epic;
        p.val_precision = all.precision;
        // Model selection on both halves of the job: the reward's EPIC
        // distance (honest labels) and subtask identification. EPIC alone
        // barely moves once the reward is learnt (0.310 vs 0.318 on push)
        // while precision still climbs (0.62 -> 0.87), and picked the early,
        // half-identifying weights.
        const double selection = all.epic + (1.0 - all.precision);
        if (selection < run.best_selection - 1e-6) {
          run.best_selection = selection;
          run.best = Snapshot(net_);
          result.best_step = step + 1;
          run.evals_without_gain = 0;
        } else if (train_.patience > 0 && ++run.evals_without_gain >= train_.patience) {
          result.stopped_early = true;
        }
      }
      if (log_now || eval_now || result.stopped_early) {
        const auto now = std::chrono::steady_clock::now();
        const double secs = std::chrono::duration<double>(now - interval_start).count();
        p.steps_per_second = secs > 0 ? interval_steps / secs : 0.0;
        p.eta_seconds = p.steps_per_second > 0 ? (train_.steps - step - 1) / p.steps_per_second : 0.0;
        interval_start = now;
        interval_steps = 0;
        if (progress) progress(p);
      }
      if (result.stopped_early) break;
      if (train_.checkpoint_every > 0 && (step + 1) % train_.checkpoint_every == 0 &&
          step + 1 < train_.steps) {
        RETURN_IF_ERROR(WriteCheckpoint(fingerprint, step + 1, SecondsSince(start), run, optimizer));
      }
    }
    if (!run.best.empty()) Restore(net_, run.best);
    net_->eval();

    // Thresholds and normalisation on the expert data, then the artefact.
    ModelManifest manifest;
    manifest.created = NowIso8601();
    manifest.architecture = arch_;
    manifest.inference = inference_;
    manifest.data_digest = data_.digest();
    nlohmann::json train_json = ManifestTrainingJson(train_);
    train_json["steps_run"] = result.steps_run;
    train_json["stopped_early"] = result.stopped_early;
    train_json["best_step"] = result.best_step;
    train_json["contrastive_classes"] = all_instructions_.size();
    train_json["train_episodes"] = train_episodes_.size();
    train_json["validation_episodes"] = val_.size();
    train_json["seconds"] = run.resumed.seconds + SecondsSince(start);
    if (!run.resumed.resumed_at.empty()) train_json["resumed_at"] = run.resumed.resumed_at;
    manifest.training = train_json;
    for (const TaskEntry& task : tasks_) {
      TaskInfo info;
      info.name = task.name;
      info.instructions = task.instructions;
      manifest.tasks.push_back(info);
    }
    RETURN_IF_ERROR(Calibrate(&manifest));
    if (!val_.empty()) {
      ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> model, MakeRewardModel(net_, manifest));
      ASSIGN_OR_RETURN(std::vector<EvalRow> rows, EvaluateEpisodes(*model, val_));
      nlohmann::json metrics = nlohmann::json::object();
      for (const EvalRow& row : rows) {
        metrics[row.split] = {{"episodes", row.episodes}, {"frames", row.frames},
                              {"epic", row.epic}, {"precision", row.precision}};
      }
      manifest.metrics = {{"validation", metrics}};
      result.metrics = manifest.metrics;
    }
    DetachFeatureCache();
    RETURN_IF_ERROR(SaveModel(net_, manifest, out_dir));
    if (!train_.checkpoint_dir.empty()) {  // the model supersedes it
      std::error_code ec;
      std::filesystem::remove_all(train_.checkpoint_dir, ec);
      if (ec) LOG(WARNING) << "cannot remove the checkpoint " << train_.checkpoint_dir << ": " << ec.message();
    }
    return result;
  }

  // What a run carries from step to step besides the weights and the
  // optimizer, and what a checkpoint keeps of it.
  struct RunState {
    TrainResult result;
    std::vector<torch::Tensor> best;  // the best weights so far (validation)
    double best_selection = std::numeric_limits<double>::infinity();
    int evals_without_gain = 0;
    TrainingCheckpoint resumed;  // step 0 and no seconds unless resumed
  };

  // With a checkpoint in train_.checkpoint_dir: refused without train_.resume
  // (it would be overwritten), else the run continues from it.
  absl::Status ResumeIfCheckpointed(const nlohmann::json& fingerprint, torch::optim::AdamW* optimizer,
                                    RunState* run) {
    if (train_.checkpoint_dir.empty()) return absl::OkStatus();
    RecoverReplacedCheckpoint(train_.checkpoint_dir);
    if (!HasCheckpoint(train_.checkpoint_dir)) return absl::OkStatus();
    if (!train_.resume) {
      return absl::FailedPreconditionError(absl::StrCat(
          train_.checkpoint_dir, " holds a checkpoint: resume to continue from it, or remove it"));
    }
    TrainingCheckpoint& c = run->resumed;
    RETURN_IF_ERROR(LoadCheckpoint(train_.checkpoint_dir, fingerprint, &c, optimizer));
    RETURN_IF_ERROR(RestoreCheckpoint(c));
    run->best = c.best;
    if (!run->best.empty()) run->best_selection = c.best_selection;
    run->result.best_step = c.best_step;
    run->result.steps_run = c.step;
    run->evals_without_gain = c.evals_without_gain;
    c.resumed_at.push_back(c.step);
    LOG(INFO) << "resuming from the checkpoint in " << train_.checkpoint_dir << " at step " << c.step
              << " of " << train_.steps;
    return absl::OkStatus();
  }

  // Writes the whole state after `steps_done` steps to train_.checkpoint_dir
  // (atomically); `seconds` is this process's share of the run's time.
  absl::Status WriteCheckpoint(const nlohmann::json& fingerprint, int steps_done, double seconds,
                               const RunState& run, const torch::optim::AdamW& optimizer) {
    const auto write_start = std::chrono::steady_clock::now();
    TrainingCheckpoint c;
    c.fingerprint = fingerprint;
    c.step = steps_done;
    c.weights = Snapshot(net_);
    c.best = run.best;
    c.best_selection = run.best_selection;
    c.best_step = run.result.best_step;
    c.evals_without_gain = run.evals_without_gain;
    c.seconds = run.resumed.seconds + seconds;
    c.resumed_at = run.resumed.resumed_at;
    std::ostringstream sampler;
    sampler << rng_;
    c.sampler_state = sampler.str();
    c.generator_state = CaptureGeneratorState();
    RETURN_IF_ERROR(SaveCheckpoint(c, optimizer, train_.checkpoint_dir));
    LOG(INFO) << "checkpoint at step " << steps_done << " in " << train_.checkpoint_dir << " ("
              << absl::StrFormat("%.0f", 1000 * SecondsSince(write_start)) << " ms)";
    return absl::OkStatus();
  }

  // Puts a loaded checkpoint's weights, sampler and generator in place (the
  // optimizer was loaded by LoadCheckpoint).
  absl::Status RestoreCheckpoint(const TrainingCheckpoint& c) {
    const size_t expected = net_->parameters().size() + net_->buffers().size();
    if (c.weights.size() != expected) {
      return absl::DataLossError(absl::StrCat("the checkpoint in ", train_.checkpoint_dir, " holds ",
                                              c.weights.size(), " tensors, the network has ", expected));
    }
    if (c.step < 0 || c.step > train_.steps) {
      return absl::DataLossError(absl::StrCat("the checkpoint in ", train_.checkpoint_dir,
                                              " is at step ", c.step, " of ", train_.steps));
    }
    std::vector<torch::Tensor> current = net_->parameters();
    for (const torch::Tensor& b : net_->buffers()) current.push_back(b);
    for (size_t i = 0; i < current.size(); ++i) {
      if (c.weights[i].sizes() != current[i].sizes() || c.weights[i].scalar_type() != current[i].scalar_type()) {
        return absl::DataLossError(absl::StrCat("the checkpoint in ", train_.checkpoint_dir,
                                                " does not fit the network (tensor ", i, ")"));
      }
    }
    Restore(net_, c.weights);
    std::istringstream sampler(c.sampler_state);
    sampler >> rng_;
    if (sampler.fail()) {
      return absl::DataLossError(absl::StrCat("the checkpoint in ", train_.checkpoint_dir,
                                              " has an unreadable sampler state"));
    }
    RestoreGeneratorState(c.generator_state);
    return absl::OkStatus();
  }

  // A frozen encoder's features are computed once per distinct frame for the
  // whole run (training steps, validation, calibration): in memory within
  // frozen_feature_cache_mb and, with frozen_feature_cache_dir, on disk for
  // later runs too. The encoder then sees frames unaugmented.
  absl::Status AttachFeatureCache() {
    if (!net_->encoder().frozen()) return absl::OkStatus();
    if (train_.frozen_feature_cache_mb <= 0 && train_.frozen_feature_cache_dir.empty()) {
      return absl::OkStatus();
    }
    FeatureCacheOptions options;
    options.memory_budget_bytes = int64_t{train_.frozen_feature_cache_mb} << 20;
    options.width = net_->feature_width();
    options.dir = train_.frozen_feature_cache_dir;
    if (!options.dir.empty()) {
      ASSIGN_OR_RETURN(options.name_space,
                       FeatureCacheNamespace(arch_.encoder_path, arch_.encoder_input_size,
                                             arch_.encoder_normalisation, arch_.encoder_pooling,
                                             options.width));
    }
    ASSIGN_OR_RETURN(feature_cache_, FrameFeatureCache::Create(options));
    net_->SetFeatureCache(feature_cache_);
    LOG(INFO) << "frozen encoder: each distinct frame is encoded once (features kept in memory up to "
              << train_.frozen_feature_cache_mb << " MiB"
              << (options.dir.empty() ? "" : absl::StrCat(" and in ", feature_cache_->folder()))
              << "; no shift or colour jitter before the encoder)";
    return absl::OkStatus();
  }

  void DetachFeatureCache() {
    if (feature_cache_ == nullptr) return;
    const FeatureCacheStats s = feature_cache_->stats();
    LOG(INFO) << "frozen-encoder feature cache: " << s.encoded << " frames encoded, "
              << s.memory_hits << " memory hits, " << s.disk_hits << " disk hits, "
              << s.disk_writes << " written to disk; " << s.memory_frames << " frames ("
              << (s.memory_bytes >> 20) << " MiB) in memory"
              << (s.memory_full ? " (budget reached: later frames were read from disk or encoded at every use)" : "")
              << (s.disk_failed ? "; disk writes failed and stopped" : "");
    net_->SetFeatureCache(nullptr);
    feature_cache_ = nullptr;
  }

  // The "head" failure signal needs a network with a failure head.
  absl::Status CheckFailureSignal() const {
    if (inference_.failure_signal == "head" && !arch_.failure_head) {
      return absl::InvalidArgumentError(
          "failure_signal head needs a network with a failure head (train with --failure_head)");
    }
    return absl::OkStatus();
  }

  // Loads `model_dir`, rebuilds its training/validation split of `data`
  // (same seed and fraction) and calibrates anew with inference_.
  absl::StatusOr<nlohmann::json> Recalibrate(const std::string& model_dir, const std::string& out_dir) {
    SetThreads();
    ModelManifest manifest;
    ASSIGN_OR_RETURN(net_, LoadNet(model_dir, &manifest));
    manifest.architecture = WithFilesIn(manifest.architecture, model_dir);
    arch_ = manifest.architecture;
    RETURN_IF_ERROR(CheckFailureSignal());
    if (manifest.data_digest != data_.digest()) {
      return absl::FailedPreconditionError(
          "the dataset is not the model's training data (digest differs): calibration must see "
          "the same training/validation split");
    }
    RETURN_IF_ERROR(IndexData());
    net_->eval();
    RETURN_IF_ERROR(AttachFeatureCache());
    const double eta = manifest.inference.eta;
    manifest.inference = inference_;
    manifest.inference.eta = eta;  // the margin is part of the trained model
    RETURN_IF_ERROR(Calibrate(&manifest));
    DetachFeatureCache();
    RETURN_IF_ERROR(SaveModel(net_, manifest, out_dir));
    return manifest.training.at("calibration");
  }

 private:
  // LibTorch's intra-op threads: TrainOptions::threads, 0 = every core.
  void SetThreads() const {
    const int threads = train_.threads > 0 ? train_.threads
                                           : std::max(1u, std::thread::hardware_concurrency());
    torch::set_num_threads(threads);
  }

  absl::Status IndexData() {
    if (data_.num_episodes() == 0) return absl::InvalidArgumentError("the dataset has no episodes");
    // Validation split: a seeded shuffle, stratified by source.
    std::vector<EpisodeSource> sources;
    for (int i = 0; i < data_.num_episodes(); ++i) sources.push_back(data_.episode(i).info().source);
    const std::vector<int> val_index = ValidationSplit(sources, train_.val_fraction, train_.seed);
    std::vector<std::vector<std::string>> task_instructions;
    for (int index = 0; index < data_.num_episodes(); ++index) {
      const Episode& episode = data_.episode(index);
      const EpisodeInfo& info = episode.info();
      if (info.height != arch_.frame_size || info.width != arch_.frame_size) {
        return absl::InvalidArgumentError(absl::StrFormat(
            "episode %s has %dx%d frames, the model is built for %dx%d", info.id, info.width,
            info.height, arch_.frame_size, arch_.frame_size));
      }
      EpisodeEntry entry;
      entry.episode = &episode;
      for (const std::string& camera : arch_.cameras) {
        auto it = std::find(info.cameras.begin(), info.cameras.end(), camera);
        if (it == info.cameras.end()) {
          return absl::InvalidArgumentError(
              absl::StrCat("episode ", info.id, " has no camera '", camera, "'"));
        }
        entry.camera_index.push_back(static_cast<int>(it - info.cameras.begin()));
      }
      entry.task = -1;
      for (size_t t = 0; t < tasks_.size(); ++t) {
        if (tasks_[t].name == info.task) {
          if (tasks_[t].instructions != info.instructions) {
            return absl::InvalidArgumentError(absl::StrCat(
                "episode ", info.id, " gives task ", info.task, " other instructions than earlier episodes"));
          }
          entry.task = static_cast<int>(t);
        }
      }
      if (entry.task < 0) {
        entry.task = static_cast<int>(tasks_.size());
        tasks_.push_back({info.task, info.instructions, {}});
        task_instructions.push_back(info.instructions);
      }
      if (std::binary_search(val_index.begin(), val_index.end(), index)) {
        val_.push_back(&episode);
        continue;
      }
      const int e = static_cast<int>(train_episodes_.size());
      train_episodes_.push_back(entry);
      for (int t = 0; t < info.num_steps; ++t) {
        if (info.labels[static_cast<size_t>(t)] < 0) continue;
        if (info.failed_at(t) && !train_.use_failures) continue;
        samples_.push_back({e, t});
      }
    }
    if (samples_.empty()) return absl::InvalidArgumentError("the training split has no labelled steps");
    // Contrastive classes and embedding rows: one per distinct instruction.
    SubtaskClasses classes = BuildSubtaskClasses(task_instructions);
    all_instructions_ = std::move(classes.instructions);
    for (size_t t = 0; t < tasks_.size(); ++t) tasks_[t].classes = std::move(classes.classes[t]);
    LOG(INFO) << "training on " << train_episodes_.size() << " episodes (" << samples_.size()
              << " labelled steps, " << tasks_.size() << " task(s)); validating on " << val_.size();
    return absl::OkStatus();
  }

  const EpisodeInfo& InfoOf(const Sample& s) const {
    return train_episodes_[static_cast<size_t>(s.episode)].episode->info();
  }
  // The contrastive class (= embedding row) of the window's subtask: its
  // distinct instruction.
  int SubtaskClass(const Sample& s) const {
    const EpisodeEntry& e = train_episodes_[static_cast<size_t>(s.episode)];
    return tasks_[static_cast<size_t>(e.task)].classes[static_cast<size_t>(InfoOf(s).labels[static_cast<size_t>(s.step)])];
  }
  bool Failed(const Sample& s) const { return InfoOf(s).failed_at(s.step); }
  float TrueReward(const Sample& s) const {
    return TrainingTargetReward(InfoOf(s), s.step, train_.failure_reward == "minus_one");
  }
  Sample Draw() {
    std::uniform_int_distribution<size_t> pick(0, samples_.size() - 1);
    return samples_[pick(rng_)];
  }

  absl::StatusOr<TrainProgress> Step(const torch::Tensor& text, torch::optim::AdamW* optimizer,
                                     std::vector<torch::Tensor>& params) {
    TrainProgress p;
    bool run_reward = true, run_contrastive = train_.use_contrastive;
    if (train_.schedule == "alternate" && train_.use_contrastive) {
      const bool pick_reward = std::bernoulli_distribution(0.5)(rng_);
      run_reward = pick_reward;
      run_contrastive = !pick_reward;
    }
    const int b = train_.batch_size;
    const int s = train_.epic_samples;
    WindowBatch batch(train_episodes_, arch_, train_, &rng_, feature_cache_ != nullptr);
    std::vector<Sample> anchors;
    for (int i = 0; i < b; ++i) {
      anchors.push_back(Draw());
      batch.Add(anchors.back());
    }
    // Progressive partners of expert anchors.
    std::vector<std::pair<int, int>> progressive;  // (anchor window, partner window)
    if (run_reward && train_.use_progressive) {
      std::uniform_int_distribution<int> offset(1, train_.progressive_max_offset);
      for (int i = 0; i < b; ++i) {
        const Sample& a = anchors[static_cast<size_t>(i)];
        const EpisodeInfo& info = InfoOf(a);
        if (info.source != EpisodeSource::kExpert || Failed(a)) continue;
        const int later = ProgressivePartnerStep(info, a.step, offset(rng_));
        if (later < 0) continue;
        progressive.emplace_back(i, batch.Add({a.episode, later}));
      }
    }
    // Ranking baseline: each expert anchor against another step of its
    // episode, earlier or later.
    std::vector<std::pair<int, int>> order;  // (earlier window, later window)
    if (run_reward && train_.reward_loss == "ranking") {
      for (int i = 0; i < b; ++i) {
        const Sample& a = anchors[static_cast<size_t>(i)];
        const EpisodeInfo& info = InfoOf(a);
        if (info.source != EpisodeSource::kExpert || Failed(a) || info.num_steps < 2) continue;
        std::uniform_int_distribution<int> other(0, info.num_steps - 2);
        int step = other(rng_);
        if (step >= a.step) ++step;  // any step but the anchor's
        if (info.labels[static_cast<size_t>(step)] < 0 || info.failed_at(step)) continue;
        const int partner = batch.Add({a.episode, step});
        order.push_back(step < a.step ? std::make_pair(partner, i) : std::make_pair(i, partner));
      }
    }
    // Failure ranking: each failed anchor against a window of its episode
    // from the 20 steps before the failure.
    std::vector<std::pair<int, int>> ranking;  // (failed anchor, earlier window)
    if (run_reward && train_.failure_ranking > 0) {
      for (int i = 0; i < b; ++i) {
        const Sample& a = anchors[static_cast<size_t>(i)];
        const EpisodeInfo& info = InfoOf(a);
        if (!Failed(a) || info.failed_from < 1) continue;
        std::uniform_int_distribution<int> before(std::max(0, info.failed_from - 20), info.failed_from - 1);
        const int step = before(rng_);
        if (info.labels[static_cast<size_t>(step)] < 0) continue;
        ranking.emplace_back(i, batch.Add({a.episode, step}));
      }
    }
    // Canonical samples.
    std::vector<int> canonical;  // (B * S) window indices
    if (run_reward && train_.reward_loss == "epic") {
      std::vector<int> pool;
      for (int i = 0; i < train_.canonical_pool; ++i) pool.push_back(batch.Add(Draw()));
      std::uniform_int_distribution<size_t> pick_pool(0, pool.empty() ? 0 : pool.size() - 1);
      for (int i = 0; i < b * s; ++i) {
        canonical.push_back(pool.empty() ? batch.Add(Draw()) : pool[pick_pool(rng_)]);
      }
    }
    const std::vector<Sample>& all = batch.samples();
    p.windows = batch.size();
    p.frames = batch.distinct_frames();
    const auto forward_start = std::chrono::steady_clock::now();
    torch::Tensor pad;
    ASSIGN_OR_RETURN(torch::Tensor tokens, batch.Encode(net_, &pad, &p.data_ms));
    torch::Tensor temporal = net_->Temporal(tokens, pad);                  // (W, L, D)
    torch::Tensor z_all = net_->SubtaskEmbeddings(text);                  // (M, D)
    std::vector<int64_t> gid;
    std::vector<float> truth;
    for (const Sample& w : all) {
      gid.push_back(SubtaskClass(w));
      truth.push_back(TrueReward(w));
    }
    torch::Tensor gid_t = torch::tensor(gid, torch::kInt64);
    torch::Tensor truth_t = torch::tensor(truth);
    torch::Tensor z = z_all.index_select(0, gid_t);                        // (W, D)
    torch::Tensor loss = torch::zeros({});
    if (run_reward) {
      torch::Tensor reward = net_->Reward(temporal, z);                    // (W)
      torch::Tensor anchor_idx = torch::arange(b, torch::kInt64);
      if (train_.reward_loss == "epic") {
        torch::Tensor canon_idx = torch::tensor(std::vector<int64_t>(canonical.begin(), canonical.end()));
        torch::Tensor epic = EpicLoss(reward.index_select(0, anchor_idx),
                                      reward.index_select(0, canon_idx).view({b, s}),
                                      truth_t.index_select(0, anchor_idx),
                                      truth_t.index_select(0, canon_idx).view({b, s}));
        p.epic = epic.item<double>();
        loss = loss + epic;
      } else if (train_.reward_loss == "regression") {
        torch::Tensor mse = torch::mse_loss(reward.index_select(0, anchor_idx),
                                            truth_t.index_select(0, anchor_idx));
        p.epic = mse.item<double>();
        loss = loss + mse;
      } else if (train_.reward_loss == "discriminator") {
        // Expert windows (class 1) against failure-phase windows (class 0),
        // each class weighted to half the loss; rollout windows before their
        // failure are unlabelled for a discriminator and left out.
        std::vector<float> target, weight;
        int64_t positives = 0, negatives = 0;
        for (int i = 0; i < b; ++i) {
          const Sample& a = anchors[static_cast<size_t>(i)];
          const bool expert = InfoOf(a).source == EpisodeSource::kExpert && !Failed(a);
          target.push_back(expert ? 1.0f : 0.0f);
          positives += expert;
          negatives += Failed(a);
        }
        for (int i = 0; i < b; ++i) {
          const Sample& a = anchors[static_cast<size_t>(i)];
          const bool expert = target[static_cast<size_t>(i)] > 0;
          weight.push_back(expert ? 0.5f / static_cast<float>(positives)
                                  : Failed(a) ? 0.5f / static_cast<float>(negatives) : 0.0f);
        }
        torch::Tensor bce = torch::binary_cross_entropy_with_logits(
            reward.index_select(0, anchor_idx), torch::tensor(target), torch::tensor(weight),
            /*pos_weight=*/{}, at::Reduction::Sum);
        p.epic = bce.item<double>();
        loss = loss + bce;
      } else if (!order.empty()) {  // ranking
        std::vector<int64_t> early, late;
        for (const auto& [e, l] : order) {
          early.push_back(e);
          late.push_back(l);
        }
        // -log sigmoid(r_later - r_earlier): the later window ranks above.
        torch::Tensor rank = torch::softplus(reward.index_select(0, torch::tensor(early)) -
                                             reward.index_select(0, torch::tensor(late)))
                                 .mean();
        p.epic = rank.item<double>();
        loss = loss + rank;
      }
      if (!progressive.empty()) {
        std::vector<int64_t> early, late;
        for (const auto& [anchor, partner] : progressive) {
          early.push_back(anchor);
          late.push_back(partner);
        }
        torch::Tensor prog = ProgressiveLoss(reward.index_select(0, torch::tensor(early)),
                                             reward.index_select(0, torch::tensor(late)),
                                             train_.progressive_epsilon, train_.progressive_sum);
        p.progressive = prog.item<double>();
        loss = loss + prog;
      }
      if (!ranking.empty()) {
        // Every subtask of the failed window's task, so that whichever
        // subtask inference picks for it, its reward was trained.
        std::vector<int64_t> rows, classes, earlier;
        for (const auto& [anchor, before] : ranking) {
          const EpisodeEntry& e = train_episodes_[static_cast<size_t>(all[static_cast<size_t>(anchor)].episode)];
          for (int c : tasks_[static_cast<size_t>(e.task)].classes) {
            rows.push_back(anchor);
            classes.push_back(c);
            earlier.push_back(before);
          }
        }
        torch::Tensor failed_reward = net_->Reward(temporal.index_select(0, torch::tensor(rows)),
                                                   z_all.index_select(0, torch::tensor(classes)));  // (R)
        torch::Tensor earlier_reward = reward.index_select(0, torch::tensor(earlier));              // (R)
        torch::Tensor rank = torch::relu(train_.progressive_epsilon + failed_reward - earlier_reward).mean();
        p.failure_ranking = rank.item<double>();
        loss = loss + train_.failure_ranking * rank;
      }
    }
    if (arch_.failure_head && train_.failure_head_weight > 0) {
      // The failure head on every window of the step, each with its own
      // subtask: in a failure phase or not, the two classes weighted equally.
      std::vector<float> target;
      for (const Sample& w : all) target.push_back(Failed(w) ? 1.0f : 0.0f);
      const double positives = std::count(target.begin(), target.end(), 1.0f);
      const double negatives = static_cast<double>(target.size()) - positives;
      torch::Tensor logit = net_->FailureLogit(temporal, z);               // (W)
      torch::Tensor bce = torch::binary_cross_entropy_with_logits(
          logit, torch::tensor(target), /*weight=*/{},
          torch::full({1}, positives > 0 ? std::max(1.0, negatives / positives) : 1.0));
      p.failure_head = bce.item<double>();
      loss = loss + train_.failure_head_weight * bce;
    }
    if (run_contrastive) {
      torch::Tensor v = RedsNetImpl::LastStep(temporal);                   // (W, D)
      std::vector<int64_t> ok_idx, fail_idx;
      for (int i = 0; i < b; ++i) (Failed(all[static_cast<size_t>(i)]) ? fail_idx : ok_idx).push_back(i);
      torch::Tensor cont = torch::zeros({});
      if (ok_idx.size() >= 2) {
        torch::Tensor idx = torch::tensor(ok_idx);
        torch::Tensor labels = gid_t.index_select(0, idx);
        cont = cont + SupConLoss(torch::cat({v.index_select(0, idx), z.index_select(0, idx)}, 0),
                                 torch::cat({labels, labels}, 0), train_.temperature);
      }
      if (!fail_idx.empty() && train_.failure_contrastive == "separate") {
        // Failure term: failed windows form classes of their own, apart from
        // the text embedding of the subtask they failed in.
        const int64_t m_total = z_all.size(0);
        torch::Tensor idx = torch::tensor(fail_idx);
        torch::Tensor labels = gid_t.index_select(0, idx);
        cont = cont + SupConLoss(torch::cat({v.index_select(0, idx), z.index_select(0, idx)}, 0),
                                 torch::cat({labels + m_total, labels}, 0), train_.temperature);
      }
      p.contrastive = cont.item<double>();
      loss = loss + cont;
    }
    const auto backward_start = std::chrono::steady_clock::now();
    p.forward_ms = std::chrono::duration<double, std::milli>(backward_start - forward_start).count() - p.data_ms;
    optimizer->zero_grad();
    if (loss.requires_grad()) {
      loss.backward();
      torch::nn::utils::clip_grad_norm_(params, train_.grad_clip);
      optimizer->step();
    }
    p.loss = loss.item<double>();
    p.backward_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - backward_start).count();
    return p;
  }

  absl::StatusOr<std::vector<EvalRow>> RunValidation() {
    net_->eval();
    ModelManifest manifest;
    manifest.architecture = arch_;
    manifest.inference = inference_;
    auto model = MakeRewardModel(net_, manifest);
    if (!model.ok()) return model.status();
    auto rows = EvaluateEpisodes(**model, val_);
    net_->train();
    return rows;
  }

  // One episode scored by the model, with its ground truth. An expert
  // episode's windows also go to `confidence`: into the references' windows
  // (`fit`, labelled steps outside a failure phase) or the held-out ones
  // (with the subtask inference named).
  absl::StatusOr<ScoredEpisode> ScoreForCalibration(const RewardModel& model, const Episode& episode,
                                                    ConfidenceFitTask* confidence, bool fit) {
    const EpisodeInfo& info = episode.info();
    const bool expert = info.source == EpisodeSource::kExpert;
    ASSIGN_OR_RETURN(std::vector<StepScore> steps,
                     ScoreDatasetEpisode(model, episode, /*monotonic=*/false, /*embeddings=*/expert));
    ScoredEpisode out;
    for (size_t t = 0; expert && t < steps.size(); ++t) {
      const bool failed = info.failed_from >= 0 && static_cast<int>(t) >= info.failed_from;
      const int label = t < info.labels.size() ? info.labels[t] : -1;
      if (fit && label >= 0 && !failed) {
        confidence->fit.push_back(std::move(steps[t].embedding));
        confidence->fit_labels.push_back(label);
      } else if (!fit && !failed) {
        confidence->held_out.push_back(std::move(steps[t].embedding));
        confidence->held_out_subtasks.push_back(steps[t].subtask);
      }
    }
    for (const StepScore& step : steps) {
      out.scores.push_back(step.score);
      out.rewards.push_back(step.reward);
      out.subtask_rewards.push_back(step.subtask_rewards);
      if (!step.failure_logits.empty()) {
        out.head_signal.push_back(FailureSignalValues(step, FailureSignal::kHead));
      }
    }
    out.labels = info.labels;
    out.failed_from = info.failed_from;
    out.expert = info.source == EpisodeSource::kExpert;
    return out;
  }

  // Cursor thresholds, patience and reward normalisation per task: the
  // thresholds are percentiles over the expert episodes of the training
  // split; the percentiles and patience are chosen on the validation split
  // (calibration.h). Validation episodes never set a threshold. Writes what
  // was chosen and measured into manifest->training["calibration"].
  absl::Status Calibrate(ModelManifest* manifest) {
    ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> model, MakeRewardModel(net_, *manifest));
    CursorCalibrationOptions options;
    options.choose = inference_.calibration == "validation";
    options.advance_percentile = inference_.advance_percentile;
    options.failure_percentile = inference_.failure_percentile;
    options.failure_patience = inference_.failure_patience;
    if (inference_.failure_signal == "reward") {
      options.failure_signals = {FailureSignal::kReward};
    } else if (inference_.failure_signal == "head") {
      options.failure_signals = {FailureSignal::kHead};
    } else if (inference_.failure_signal == "auto" && options.choose) {
      options.failure_signals = {FailureSignal::kSimilarity, FailureSignal::kReward};
      if (arch_.failure_head) options.failure_signals.push_back(FailureSignal::kHead);
    }
    if (inference_.failure_onset == "peak") {
      options.failure_onsets = {FailureOnset::kPeak};
    } else if (inference_.failure_onset == "auto" && options.choose) {
      options.failure_onsets = {FailureOnset::kRunStart, FailureOnset::kPeak};
    }
    std::vector<double> table = options.advance_grid;
    table.insert(table.end(), options.failure_grid.begin(), options.failure_grid.end());
    table.push_back(inference_.advance_percentile);
    table.push_back(inference_.failure_percentile);
    std::sort(table.begin(), table.end());
    table.erase(std::unique(table.begin(), table.end()), table.end());

    std::vector<ScoredEpisode> all_fit;
    std::vector<ConfidenceFitTask> confidence_tasks;
    nlohmann::json report = nlohmann::json::object();
    for (TaskInfo& task : manifest->tasks) {
      const int m = static_cast<int>(task.instructions.size());
      ConfidenceFitTask& confidence = confidence_tasks.emplace_back();
      confidence.task = task.name;
      confidence.num_subtasks = m;
      std::vector<ScoredEpisode> fit, select;
      // Every training episode of the task: the experts set thresholds, the
      // labelled rollouts break ties of the failure rule (calibration.h).
      for (const EpisodeEntry& e : train_episodes_) {
        const EpisodeInfo& info = e.episode->info();
        const bool labelled = std::any_of(info.labels.begin(), info.labels.end(),
                                          [](int l) { return l >= 0; });
        if (info.task != task.name || !labelled) continue;
        ASSIGN_OR_RETURN(ScoredEpisode scored,
                         ScoreForCalibration(*model, *e.episode, &confidence, /*fit=*/true));
        fit.push_back(std::move(scored));
      }
      for (const Episode* episode : val_) {
        if (episode->info().task != task.name) continue;
        ASSIGN_OR_RETURN(ScoredEpisode scored,
                         ScoreForCalibration(*model, *episode, &confidence, /*fit=*/false));
        select.push_back(std::move(scored));
      }
      const CursorCalibration cal = CalibrateCursor(fit, select, m, options);
      task.advance_thresholds = cal.cursor.advance_thresholds;
      task.failure_thresholds = cal.cursor.failure_thresholds;
      task.failure_patience = cal.failure_patience;
      task.advance_percentile = cal.advance_percentile;
      task.failure_percentile = cal.failure_percentile;
      task.failure_signal = cal.failure_signal;
      task.failure_onset = cal.failure_onset;
      for (FailureSignal signal : kFailureSignals) {
        TaskInfo::PercentileTable& percentiles = task.percentiles(signal);
        percentiles.clear();
        if (signal == FailureSignal::kHead && !arch_.failure_head) continue;
        for (double q : table) percentiles.emplace_back(q, ScoreThresholds(fit, m, q, signal));
      }
      const RewardNormalization norm = FitRewardNormalization(fit);
      task.reward_offset = norm.offset;
      task.reward_scale = norm.scale;
      double task_max = -std::numeric_limits<double>::infinity();
      int fit_experts = 0;
      for (const ScoredEpisode& e : fit) {
        if (!e.expert) continue;
        ++fit_experts;
        for (double r : e.rewards) task_max = std::max(task_max, r);
      }
      task.max_expert_reward = std::isfinite(task_max) ? task_max : 0.0;
      int select_failed = 0;
      for (const ScoredEpisode& e : select) select_failed += e.failed_from >= 0 ? 1 : 0;
      auto finite_or_null = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
      report[task.name] = {{"fit_expert_episodes", fit_experts},
                           {"fit_rollouts", fit.size() - static_cast<size_t>(fit_experts)},
                           {"select_episodes", select.size()},
                           {"select_failed_episodes", select_failed},
                           {"advance_percentile", cal.advance_percentile},
                           {"failure_percentile", cal.failure_percentile},
                           {"failure_patience", cal.failure_patience},
                           {"failure_signal", FailureSignalName(cal.failure_signal)},
                           {"failure_onset", FailureOnsetName(cal.failure_onset)},
                           {"select_expert_cursor_precision", finite_or_null(cal.expert_precision)},
                           {"select_failure_f1", finite_or_null(cal.failure_f1)}};
      for (auto& e : fit) all_fit.push_back(std::move(e));
    }
    const RewardNormalization norm = FitRewardNormalization(all_fit);
    manifest->reward_offset = norm.offset;
    manifest->reward_scale = norm.scale;
    double global_max = -std::numeric_limits<double>::infinity();
    for (const TaskInfo& task : manifest->tasks) global_max = std::max(global_max, task.max_expert_reward);
    manifest->max_expert_reward = std::isfinite(global_max) ? global_max : 0.0;
    manifest->training["calibration"] = report;
    // The confidence references (confidence.h), from the windows gathered
    // above; a model whose training data has no labelled expert window has
    // none.
    manifest->confidence = nullptr;
    ConfidenceOptions confidence_options;
    confidence_options.seed = train_.seed;
    absl::StatusOr<ConfidenceModel> confidence = FitConfidence(confidence_tasks, confidence_options);
    if (confidence.ok()) {
      manifest->confidence = std::make_shared<const ConfidenceModel>(*std::move(confidence));
    } else {
      LOG(WARNING) << "no confidence references: " << confidence.status().message();
    }
    return absl::OkStatus();
  }

  const Dataset& data_;
  ArchitectureOptions arch_;
  TrainOptions train_;
  InferenceOptions inference_;
  std::mt19937_64 rng_;
  std::shared_ptr<FrameFeatureCache> feature_cache_;  // frozen encoders only
  RedsNet net_{nullptr};
  std::vector<EpisodeEntry> train_episodes_;
  std::vector<const Episode*> val_;
  std::vector<Sample> samples_;
  std::vector<TaskEntry> tasks_;
  std::vector<std::string> all_instructions_;
};

}  // namespace

absl::StatusOr<nlohmann::json> Recalibrate(const Dataset& data, const std::string& model_dir,
                                           const InferenceOptions& inference,
                                           const std::string& out_dir) {
  RETURN_IF_ERROR(Validate(inference));
  ModelManifest manifest;
  ASSIGN_OR_RETURN(manifest, ReadModelManifest(model_dir));
  TrainOptions train;
  train.seed = manifest.training.value("seed", uint64_t{0});
  train.val_fraction = manifest.training.value("val_fraction", 0.1);
  train.use_failures = manifest.training.value("use_failures", true);
  Trainer trainer(data, manifest.architecture, train, inference);
  try {
    return trainer.Recalibrate(model_dir, out_dir);
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("calibration failed: ", e.what_without_backtrace()));
  }
}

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
