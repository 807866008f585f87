// Every hyperparameter of REDS (see ../shared/REDS_SPEC.md) in three option
// structs: the architecture (stored with a model), training, and inference.
// Defaults follow the paper; "reference" notes give the values of the public
// reference scripts, reachable through `reds train` flags. Plain data,
// thread-compatible. JSON conversion lives in options.cc.
//
// The options a training run may be given explicitly (`reds train` flags,
// the Train RPC's TrainingOptions fields) are one list, TrainOptionList()
// in options.cc; ApplyTrainOverrides is the one "preset, then the options
// given" rule of both (docs/TRAINING.md, "Training options").
#ifndef REDS_MODEL_OPTIONS_H_
#define REDS_MODEL_OPTIONS_H_

#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "nlohmann/json.hpp"

namespace reds {

// The network's shape. Saved in the model manifest; a loaded model is rebuilt
// from it.
struct ArchitectureOptions {
  int frame_size = 64;                   // square RGB frames fed to the encoder
  std::vector<std::string> cameras = {"front"};
  int window = 4;                        // K frames per state

  // Frame encoder E_v. "conv": the embedded default, a CNN trained end to end.
  // "torchscript": a frozen pre-trained encoder loaded from
  // `encoder_path` (a TorchScript module mapping (N, 3, S, S) floats, already
  // normalised as `encoder_normalisation` says, to (N, D) or (N, tokens, D)).
  std::string encoder = "conv";
  std::string encoder_path;              // only for "torchscript"
  int encoder_input_size = 224;          // resize frames to this (torchscript)
  std::string encoder_normalisation = "clip";  // "clip" | "none" (torchscript)
  // Token handling of a token encoder: "tokens" keeps all tokens (reference;
  // 2-D sin-cos positions on the patch tokens), "cls" the first, "mean" the
  // average (cheap pooled variants).
  std::string encoder_pooling = "tokens";
  std::vector<int> conv_channels = {16, 32, 64, 64};  // stride-2 3x3 convs

  // Temporal model: causal GPT-style transformer (paper: 3 layers, 8 heads;
  // reference: 1 layer, 4 heads).
  int embed_dim = 512;
  int layers = 3;
  int heads = 8;
  int ff_mult = 4;
  double dropout = 0.1;
  bool use_transformer = true;           // ablation: false = per-frame MLP

  // Subtask embedding: a text encoder gives e (text_dim) per instruction,
  // then a residual adapter z = a * P e + (1 - a) * MLP(e), a = sigmoid(w),
  // P a learned projection to embed_dim when text_dim differs (else identity).
  // "hash": the offline hashed n-gram encoder (text_dim as set); "torchscript":
  // a frozen pre-trained text tower (e.g. CLIP's) taking CLIP's (M, 77) token
  // ids from the byte-pair tokenizer over text_vocab_path, returning (M, W) or
  // (M, 77, W) (then the end token's row); text_dim becomes W.
  std::string text_encoder = "hash";     // "hash" | "torchscript"
  std::string text_encoder_path;         // only for "torchscript"
  std::string text_vocab_path;           // CLIP merges file (gzip or plain), "torchscript"
  int text_dim = 512;
  int adapter_hidden = 1024;
  double adapter_init = 4.0;             // initial w
  bool use_subtask_embedding = true;     // ablation: false = z is a zero vector

  int head_hidden = 512;                 // reward head: 2-layer MLP
  // A failure head beside the reward head (same input and shape, one logit:
  // is this window in a failure phase of subtask z?), trained on the
  // labelled failure phases (TrainOptions::failure_head_weight) and read by
  // the cursor's "head" failure signal.
  bool failure_head = false;
};

struct TrainOptions {
  int steps = 5000;
  int batch_size = 32;
  double lr = 1e-4;                      // reference 5e-5
  double beta1 = 0.9;
  double beta2 = 0.999;                  // reference 0.98
  double weight_decay = 0.02;
  int warmup_steps = 500;                // reference: 10% of steps (warmup_fraction)
  double warmup_fraction = 0.0;          // > 0 overrides warmup_steps
  double grad_clip = 1.0;                // max global gradient norm; 0 = no clipping

  // Losses.
  // The method (ApplyMethod): "reds", or a baseline / ablation it names.
  std::string method = "reds";
  // "epic" | "regression" (ablation) | "discriminator" (expert vs failure
  // windows, logistic; ORIL-style) | "ranking" (later expert windows above
  // earlier ones, logistic on the difference) | "rank2reward" (the ranking
  // term plus a logistic discriminator of expert windows against every
  // rollout window, on the same output; Rank2Reward-style).
  std::string reward_loss = "epic";
  int epic_samples = 8;                  // canonical samples per element
  // 0: fresh canonical windows for every element (reference estimator).
  // N > 0: each element draws its samples from one shared pool of N windows
  // per step (far cheaper, documented in docs/TRAINING.md).
  int canonical_pool = 0;
  // How a step's anchor windows are drawn: "frames" (every labelled step
  // alike: a subtask is drawn as often as it lasts) or "subtask" (a group of
  // the task's subtask and failure state first, uniformly, then a step of
  // it: short subtasks are drawn as often as long ones). The canonical
  // samples are drawn by frame in both, so the EPIC loss's expectation is
  // over the data's own distribution.
  std::string anchor_sampling = "frames";
  // The arithmetic of a training step's network forward and backward: "fp32"
  // (every operation in fp32) or "bf16" (LibTorch's CPU autocast runs the
  // trainable encoder's convolutions and the linear layers and matrix
  // products of the projection, the transformer and the subtask embedding
  // in bfloat16, with fp32 accumulation; weights, gradients, AdamW's state,
  // the reward and failure heads and every loss stay fp32, as does a frozen
  // encoder). On a CPU with AVX-512 BF16 1.6-1.9x the steps per second at
  // one thread, 1.35-2.0x at two (docs/BENCHMARKS.md, "Training
  // throughput"); slower than fp32 on one without. The trained model is fp32
  // and scores as any other.
  std::string train_precision = "fp32";
  bool use_progressive = true;
  double progressive_epsilon = 0.05;     // the paper's ablation text: 0.5
  int progressive_max_offset = 19;       // j ~ U{1..19}
  bool progressive_sum = true;           // reference sums over the batch
  bool use_contrastive = true;
  double temperature = 0.1;
  std::string schedule = "sum";          // "sum" | "alternate" (reference)
  bool use_failures = true;              // train on failure phases if present
  // Target reward of a window in a failure phase: "minus_one" (-1, the
  // reference's convention) or "honest" (label + 1: the state's own
  // progress; the failure is taught by the contrastive failure class).
  std::string failure_reward = "minus_one";
  // Weight of the failure ranking term (0 = off): a failed window, paired
  // with every subtask of its task, scores below a window of the same
  // episode before its failure, by a margin of progressive_epsilon.
  double failure_ranking = 0.0;
  // Contrastive treatment of failed windows: "separate" (a class of their own
  // per failed subtask, pushed away from every text embedding, the one they
  // failed in included: what lets the cursor see a failure as a similarity
  // drop) or "off" (no contrastive term for them; their reward is still
  // trained by the reward loss).
  std::string failure_contrastive = "separate";
  // Weight of the failure head's class-balanced logistic loss (every window
  // of a step, paired with its own subtask; only for an architecture with a
  // failure head).
  double failure_head_weight = 1.0;

  // Augmentation.
  int shift_pad = 3;                     // random shift in pixels (0 = off)
  double color_jitter = 0.1;             // brightness/contrast/saturation range
  bool tube_augmentation = false;        // same augmentation for a whole window
  // A frozen (pre-trained TorchScript) encoder: each distinct frame's encoder
  // features are computed once per training run (steps, validation and
  // calibration alike) and kept in memory, up to this many MiB; 0 = no
  // memory layer. The encoder then sees frames without shift or colour
  // jitter (augmenting would need a fresh encoder pass per draw,
  // docs/ENCODERS.md); the trained parts still see every window's frames as
  // sampled.
  int frozen_feature_cache_mb = 4096;
  // And on disk, in this folder (shared by runs; "" = memory only): frames
  // past the memory budget are read back from it, and a later run with the
  // same encoder file, input size, normalisation and pooling encodes none of
  // the frames it has seen (any dataset: features are keyed by the pixels).
  std::string frozen_feature_cache_dir;

  // Validation and early stopping.
  double val_fraction = 0.1;             // of episodes, at least one if > 0
  int eval_every = 250;
  int patience = 0;                      // evaluations without improvement; 0 = off

  uint64_t seed = 0;
  int threads = 0;                       // 0 = all cores
  int log_every = 50;
  std::string init_model;                // fine-tune from this model folder
  // How the manifest names the model fine-tuned from: with parent_model set,
  // training.parent = {"model": parent_model, "version": parent_version}
  // instead of init_model's path (the server names a version of its own
  // repository so); empty: training.init_model, the path as given.
  std::string parent_model;
  int64_t parent_version = 0;

  // Checkpoints (docs/TRAINING.md "Checkpoints"): every checkpoint_every
  // steps (0 = never) the run's whole state is written atomically to
  // checkpoint_dir, which is removed once the model is written. With
  // resume, a run whose checkpoint_dir holds a checkpoint of the same run
  // (same data, architecture and arithmetic options) continues from it and
  // ends with the weights the uninterrupted run would have (bit for bit
  // with the same thread count); one of another run is FAILED_PRECONDITION. Without resume,
  // an existing checkpoint is FAILED_PRECONDITION too (nothing is
  // overwritten unasked).
  int checkpoint_every = 0;
  std::string checkpoint_dir;
  bool resume = false;
};

struct InferenceOptions {
  double eta = 0.01;                     // margin favouring earlier subtasks
  double advance_percentile = 75.0;      // thresholds T_k stored after training (spec)
  double failure_percentile = 5.0;       // failure thresholds F_k
  // Consecutive low-score steps before a cursor declares failure.
  int failure_patience = 4;
  // "validation": after training, choose the advance and failure percentiles
  // and the patience per task on the validation split (calibration.h), the
  // values above being the fallback; "fixed": use them as given (the
  // paper's rule: 75 / 75 / 1).
  std::string calibration = "validation";
  // What the cursor watches for failure (relabel.h FailureSignal):
  // "similarity" (the paper's rule: the current subtask's score), "reward"
  // (the raw reward f(v, z_k) of the current subtask), "head" (the failure
  // head's logit; needs ArchitectureOptions::failure_head) or "auto" (the
  // validation calibration chooses per task among those the network has;
  // with "fixed" calibration, auto means similarity).
  std::string failure_signal = "similarity";
  // How a detected failure is dated (relabel.h FailureOnset): "run_start"
  // (the first step of the run of low values: the paper's rule), "peak" (the
  // step after the signal's highest value in the subtask) or "auto" (the
  // validation calibration chooses per task, ties keeping run_start; with
  // "fixed" calibration, auto means run_start).
  std::string failure_onset = "auto";
  // Weights of the packed small-batch serving forward (docs/BENCHMARKS.md):
  // "fp32" (equal to the training forward to ~1e-5) or "bf16" (half the bytes
  // per step; activations and sums stay fp32). RewardModel::Load may
  // override it.
  std::string weight_precision = "fp32";
};

// The named settings of `reds train --preset` and of the Train RPC:
// "paper" (the struct defaults), "reference" (the public reference scripts:
// 1 layer, 4 heads, lr 5e-5, beta2 0.98, 10 % warm-up, alternating schedule)
// and "quick" (reference, 3000 steps, lr 3e-4, a canonical pool of 64,
// validation every 500 steps). INVALID_ARGUMENT for another name.
absl::Status ApplyPreset(const std::string& preset, ArchitectureOptions* arch, TrainOptions* train);

// REDS's baselines and ablations in the same framework, on the same data and
// encoder, each an ordinary model (docs/TRAINING.md, "Methods"): "reds"
// (changes nothing), "regression" (the reward regressed to the segmentation
// instead of EPIC), "no_progressive", "no_transformer" (frames of the window
// concatenated through an MLP), "video_only" (no subtask embedding, no
// contrastive term), "discriminator" (ORIL-style: a classifier of expert
// windows against failure-phase windows, its logit the reward), "ranking" (a
// logistic ranking of later expert windows above earlier ones) and
// "rank2reward" (Rank2Reward-style: that ranking plus a discriminator of
// expert windows against every rollout window, both on the one reward). The
// last three are task-level rewards (no subtask embedding, no progressive or
// contrastive term). Sets train->method and the fields the
// method fixes; INVALID_ARGUMENT for another name.
absl::Status ApplyMethod(const std::string& method, ArchitectureOptions* arch, TrainOptions* train);
inline constexpr const char* kMethods[] = {"reds",         "regression",  "no_progressive",
                                           "no_transformer", "video_only", "discriminator",
                                           "ranking",      "rank2reward"};

// The calibration rule of a trained model: "validation" (chosen on the
// validation split), "fixed" (the percentiles and patience as given) or
// "paper" (fixed 75 / 75 / patience 1, REDS_SPEC.md). INVALID_ARGUMENT
// otherwise.
absl::Status ApplyCalibrationRule(const std::string& rule, InferenceOptions* inference);

// False for a JSON float that an int field cannot take: a fraction or a value
// out of int range (the JSON library would convert it with an undefined
// cast). True for every other value (its conversion reports a wrong type).
bool JsonFitsInt(const nlohmann::json& value);

nlohmann::json ToJson(const ArchitectureOptions& options);
nlohmann::json ToJson(const TrainOptions& options);
// The `training` section of a model's manifest: ToJson(options) without the
// run's working folders (checkpoint_dir, frozen_feature_cache_dir: a
// manifest names no folder of the machine that trained it) and with the
// parent by name when parent_model is set (then without init_model).
nlohmann::json ManifestTrainingJson(const TrainOptions& options);
nlohmann::json ToJson(const InferenceOptions& options);
// INVALID_ARGUMENT for wrong types or values out of range.
absl::StatusOr<ArchitectureOptions> ArchitectureOptionsFromJson(const nlohmann::json& json);
absl::StatusOr<InferenceOptions> InferenceOptionsFromJson(const nlohmann::json& json);
absl::Status Validate(const ArchitectureOptions& options);
absl::Status Validate(const TrainOptions& options);
absl::Status Validate(const InferenceOptions& options);

// ---------------------------------------------------------------------------
// Training options by name.

// The three option structs of one training run.
struct TrainSetup {
  ArchitectureOptions architecture;
  TrainOptions train;
  InferenceOptions inference;
};

// Options given explicitly, by TrainOption::name, each value as text: "12",
// "3e-4", "true", "a,b" (a list, comma-separated).
using TrainOverrides = std::map<std::string, std::string>;

enum class OptionKind { kInt, kUint64, kDouble, kBool, kString, kIntList, kStringList };

// One option a training run may be given explicitly.
struct TrainOption {
  std::string name;        // the field's name: the override's and the Train RPC field's
  std::string flag;        // the `reds train` flag (`name` unless an older flag name)
  OptionKind kind = OptionKind::kString;
  std::string help;
  // Names a file or folder of the machine that trains: `reds train` only; a
  // Train request cannot set it.
  bool local_path = false;
  // Parses `text` into `setup`: INVALID_ARGUMENT naming the option for a
  // value of the wrong type.
  std::function<absl::Status(absl::string_view text, TrainSetup* setup)> set;
  // The value in `setup` as text (the defaults `reds train --help` shows).
  std::function<std::string(const TrainSetup& setup)> get;
};

// Every option, in the order ApplyTrainOverrides applies them: the
// calibration rule first (it sets several inference options, which the
// options given then override), the method last (it fixes the options it
// implies, whatever else was given).
const std::vector<TrainOption>& TrainOptionList();
// The option named `name` (TrainOption::name), or nullptr.
const TrainOption* FindTrainOption(absl::string_view name);

// The preset (ApplyPreset), then each option of `overrides`, in list order.
// INVALID_ARGUMENT for an unknown preset, an unknown option or a value its
// option cannot take. Not validated: the caller adds what comes from the
// data (frame size, the cameras unless given) and calls Validate.
absl::StatusOr<TrainSetup> ApplyTrainOverrides(const std::string& preset,
                                               const TrainOverrides& overrides);

// `reds train`'s option flags taken out of `args` (--flag=value, --flag
// value, -flag ...; a boolean also as --flag and --noflag; none after "--"),
// the other arguments left in order. INVALID_ARGUMENT for a flag without
// its value. The last of repeated flags wins.
absl::StatusOr<TrainOverrides> TakeTrainFlags(std::vector<std::string>* args);

// As JSON, each value of its option's type (a job's recorded request);
// text that does not parse stays a string.
nlohmann::json TrainOverridesToJson(const TrainOverrides& overrides);
// The inverse: any JSON scalar, or an array (joined with commas).
// INVALID_ARGUMENT for something else (null, an object).
absl::StatusOr<TrainOverrides> TrainOverridesFromJson(const nlohmann::json& json);

}  // namespace reds

#endif  // REDS_MODEL_OPTIONS_H_
