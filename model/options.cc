#include "model/options.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <type_traits>
#include <limits>
#include <iterator>
#include <string>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "model/names.h"
#include "model/status_macros.h"

namespace reds {

NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(
    ArchitectureOptions, frame_size, cameras, window, encoder, encoder_path, encoder_input_size,
    encoder_normalisation, encoder_pooling, conv_channels, embed_dim, layers, heads, ff_mult,
    dropout, use_transformer, text_encoder, text_encoder_path, text_vocab_path, text_dim, adapter_hidden, adapter_init, use_subtask_embedding,
    head_hidden, failure_head)

NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(
    TrainOptions, steps, batch_size, lr, beta1, beta2, weight_decay, warmup_steps,
    warmup_fraction, grad_clip, method, reward_loss, epic_samples, canonical_pool, anchor_sampling, train_precision, use_progressive,
    progressive_epsilon, progressive_max_offset, progressive_sum, use_contrastive, temperature,
    schedule, use_failures, failure_reward, failure_ranking, failure_contrastive, failure_head_weight, shift_pad, color_jitter, tube_augmentation, frozen_feature_cache_mb, frozen_feature_cache_dir, val_fraction, eval_every,
    patience, seed, threads, log_every, init_model, checkpoint_every, checkpoint_dir, resume)

NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(InferenceOptions, eta, advance_percentile,
                                                failure_percentile, failure_patience, calibration,
                                                failure_signal, failure_onset, weight_precision)

nlohmann::json ToJson(const ArchitectureOptions& options) { return options; }
nlohmann::json ToJson(const TrainOptions& options) { return options; }
nlohmann::json ToJson(const InferenceOptions& options) { return options; }

nlohmann::json ManifestTrainingJson(const TrainOptions& options) {
  nlohmann::json json = ToJson(options);
  json.erase("checkpoint_dir");
  json.erase("frozen_feature_cache_dir");
  if (!options.parent_model.empty()) {
    json.erase("init_model");
    json["parent"] = {{"model", options.parent_model}, {"version", options.parent_version}};
  }
  return json;
}

namespace {

absl::Status Invalid(const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat("invalid option: ", what));
}

}  // namespace

absl::Status ApplyMethod(const std::string& method, ArchitectureOptions* arch, TrainOptions* train) {
  if (std::find(std::begin(kMethods), std::end(kMethods), method) == std::end(kMethods)) {
    return Invalid(absl::StrCat("method must be one of ", absl::StrJoin(kMethods, ", "), ", not ", method));
  }
  train->method = method;
  if (method == "regression") train->reward_loss = "regression";
  if (method == "no_progressive") train->use_progressive = false;
  if (method == "no_transformer") arch->use_transformer = false;
  const bool task_level_baseline = method == "discriminator" || method == "ranking" || method == "rank2reward";
  if (method == "video_only" || task_level_baseline) {
    arch->use_subtask_embedding = false;
    train->use_contrastive = false;
  }
  if (task_level_baseline) {
    train->reward_loss = method;
    train->use_progressive = false;
    train->failure_ranking = 0;
  }
  return absl::OkStatus();
}

absl::Status ApplyPreset(const std::string& preset, ArchitectureOptions* arch, TrainOptions* train) {
  if (preset != "paper" && preset != "reference" && preset != "quick") {
    return absl::InvalidArgumentError(
        absl::StrCat("preset '", preset, "' is not one of paper, reference, quick"));
  }
  if (preset == "reference" || preset == "quick") {
    arch->layers = 1;
    arch->heads = 4;
    train->lr = 5e-5;
    train->beta2 = 0.98;
    train->warmup_fraction = 0.1;
    train->schedule = "alternate";
  }
  if (preset == "quick") {
    // The reference's alternating schedule: with "sum", the batch-summed
    // progressive term dominates the global-norm clip and the contrastive
    // term (subtask identification) barely learns in a short run
    // (docs/TRAINING.md).
    train->steps = 3000;
    train->lr = 3e-4;
    train->canonical_pool = 64;
    train->eval_every = 500;
  }
  return absl::OkStatus();
}

absl::Status ApplyCalibrationRule(const std::string& rule, InferenceOptions* inference) {
  if (rule == "paper") {
    // REDS_SPEC.md: one threshold (75th percentile) to advance and to fail,
    // a failure at the first step below it.
    inference->calibration = "fixed";
    inference->advance_percentile = 75.0;
    inference->failure_percentile = 75.0;
    inference->failure_patience = 1;
    inference->failure_signal = "similarity";
    inference->failure_onset = "run_start";
  } else if (rule == "validation" || rule == "fixed") {
    inference->calibration = rule;
  } else {
    return absl::InvalidArgumentError(
        absl::StrCat("calibration '", rule, "' is not one of validation, fixed, paper"));
  }
  return absl::OkStatus();
}

absl::Status Validate(const ArchitectureOptions& o) {
  if (o.frame_size < 8 || o.frame_size > 1024) return Invalid("frame_size must be in [8, 1024]");
  if (o.cameras.empty()) return Invalid("at least one camera is needed");
  for (size_t i = 0; i < o.cameras.size(); ++i) {
    if (o.cameras[i].empty()) return Invalid("empty camera name");
    for (size_t j = 0; j < i; ++j) {
      if (o.cameras[i] == o.cameras[j]) return Invalid("duplicate camera " + o.cameras[i]);
    }
  }
  if (o.window < 1 || o.window > 64) return Invalid("window must be in [1, 64]");
  if (o.encoder != "conv" && o.encoder != "torchscript") {
    return Invalid("encoder must be conv or torchscript, not " + o.encoder);
  }
  if (o.encoder == "torchscript" && o.encoder_path.empty()) {
    return Invalid("encoder torchscript needs encoder_path");
  }
  if (o.encoder_normalisation != "clip" && o.encoder_normalisation != "none") {
    return Invalid("encoder_normalisation must be clip or none");
  }
  if (o.encoder_pooling != "tokens" && o.encoder_pooling != "cls" && o.encoder_pooling != "mean") {
    return Invalid("encoder_pooling must be tokens, cls or mean");
  }
  if (o.encoder == "conv") {
    if (o.conv_channels.empty()) return Invalid("conv_channels is empty");
    int size = o.frame_size;
    for (int c : o.conv_channels) {
      if (c < 1) return Invalid("conv_channels must be positive");
      size = (size + 1) / 2;
    }
    if (size < 1) return Invalid("too many conv layers for the frame size");
  }
  if (o.embed_dim < 2 || o.heads < 1 || o.embed_dim % o.heads != 0) {
    return Invalid("embed_dim must be a positive multiple of heads");
  }
  if (o.embed_dim % 2 != 0) return Invalid("embed_dim must be even (sin-cos positions)");
  if (o.layers < 0 || o.ff_mult < 1) return Invalid("layers >= 0 and ff_mult >= 1");
  if (o.dropout < 0 || o.dropout >= 1) return Invalid("dropout must be in [0, 1)");
  if (o.text_encoder != "hash" && o.text_encoder != "torchscript") {
    return Invalid("text_encoder must be hash or torchscript, not " + o.text_encoder);
  }
  if (o.text_encoder == "torchscript" && (o.text_encoder_path.empty() || o.text_vocab_path.empty())) {
    return Invalid("text_encoder torchscript needs text_encoder_path and text_vocab_path");
  }
  if (o.text_dim < 1) return Invalid("text_dim must be positive");
  if (o.adapter_hidden < 1 || o.head_hidden < 1) return Invalid("hidden sizes must be positive");
  return absl::OkStatus();
}

absl::Status Validate(const TrainOptions& o) {
  if (o.steps < 0) return Invalid("steps must be >= 0");
  if (o.batch_size < 2) return Invalid("batch_size must be >= 2");
  if (!(o.lr > 0)) return Invalid("lr must be > 0");
  if (o.beta1 < 0 || o.beta1 >= 1 || o.beta2 < 0 || o.beta2 >= 1) return Invalid("betas in [0, 1)");
  if (o.weight_decay < 0) return Invalid("weight_decay must be >= 0");
  if (!(o.grad_clip >= 0)) return Invalid("grad_clip must be >= 0 (0 = no clipping)");
  if (o.warmup_steps < 0 || o.warmup_fraction < 0 || o.warmup_fraction > 1) {
    return Invalid("warm-up must be >= 0 (fraction <= 1)");
  }
  if (o.reward_loss != "epic" && o.reward_loss != "regression" && o.reward_loss != "discriminator" &&
      o.reward_loss != "ranking" && o.reward_loss != "rank2reward") {
    return Invalid("reward_loss must be epic, regression, discriminator, ranking or rank2reward");
  }
  if (std::find(std::begin(kMethods), std::end(kMethods), o.method) == std::end(kMethods)) {
    return Invalid(absl::StrCat("method must be one of ", absl::StrJoin(kMethods, ", ")));
  }
  if (o.epic_samples < 1) return Invalid("epic_samples must be >= 1");
  if (o.canonical_pool < 0) return Invalid("canonical_pool must be >= 0");
  if (o.anchor_sampling != "frames" && o.anchor_sampling != "subtask") {
    return Invalid("anchor_sampling must be frames or subtask, not " + o.anchor_sampling);
  }
  if (o.train_precision != "fp32" && o.train_precision != "bf16") {
    return Invalid("train_precision must be fp32 or bf16, not " + o.train_precision);
  }
  if (o.progressive_max_offset < 1) return Invalid("progressive_max_offset must be >= 1");
  if (!(o.temperature > 0)) return Invalid("temperature must be > 0");
  if (o.failure_reward != "minus_one" && o.failure_reward != "honest") {
    return Invalid("failure_reward must be minus_one or honest");
  }
  if (!(o.failure_ranking >= 0)) return Invalid("failure_ranking must be >= 0");
  if (o.failure_contrastive != "separate" && o.failure_contrastive != "off") {
    return Invalid("failure_contrastive must be separate or off, not " + o.failure_contrastive);
  }
  if (!(o.failure_head_weight >= 0)) return Invalid("failure_head_weight must be >= 0");
  if (o.frozen_feature_cache_mb < 0) return Invalid("frozen_feature_cache_mb must be >= 0");
  if (o.schedule != "sum" && o.schedule != "alternate") {
    return Invalid("schedule must be sum or alternate");
  }
  if (o.shift_pad < 0 || o.color_jitter < 0 || o.color_jitter >= 1) {
    return Invalid("shift_pad >= 0 and color_jitter in [0, 1)");
  }
  if (o.val_fraction < 0 || o.val_fraction >= 1) return Invalid("val_fraction in [0, 1)");
  if (o.eval_every < 1 || o.log_every < 1) return Invalid("eval_every and log_every >= 1");
  if (o.patience < 0 || o.threads < 0) return Invalid("patience and threads >= 0");
  if (o.checkpoint_every < 0) return Invalid("checkpoint_every must be >= 0");
  if ((o.checkpoint_every > 0 || o.resume) && o.checkpoint_dir.empty()) {
    return Invalid("checkpoint_every and resume need a checkpoint_dir");
  }
  if (!o.parent_model.empty() && (o.init_model.empty() || o.parent_version < 1)) {
    return Invalid("parent_model names the init_model's version: it needs init_model and parent_version >= 1");
  }
  return absl::OkStatus();
}

absl::Status Validate(const InferenceOptions& o) {
  if (o.eta < 0) return Invalid("eta must be >= 0");
  if (o.advance_percentile < 0 || o.advance_percentile > 100 || o.failure_percentile < 0 ||
      o.failure_percentile > 100) {
    return Invalid("percentiles must be in [0, 100]");
  }
  if (o.failure_patience < 1) return Invalid("failure_patience must be >= 1");
  if (o.calibration != "validation" && o.calibration != "fixed") {
    return Invalid("calibration must be validation or fixed");
  }
  if (o.failure_signal != "similarity" && o.failure_signal != "reward" &&
      o.failure_signal != "head" && o.failure_signal != "auto") {
    return Invalid("failure_signal must be similarity, reward, head or auto, not " +
                   o.failure_signal);
  }
  if (o.failure_onset != "run_start" && o.failure_onset != "peak" && o.failure_onset != "auto") {
    return Invalid("failure_onset must be run_start, peak or auto, not " + o.failure_onset);
  }
  if (o.weight_precision != "fp32" && o.weight_precision != "bf16") {
    return Invalid("weight_precision must be fp32 or bf16");
  }
  return absl::OkStatus();
}

bool JsonFitsInt(const nlohmann::json& value) {
  if (!value.is_number_float()) return true;
  const double x = value.get<double>();
  return std::isfinite(x) && x == std::floor(x) &&
         x >= static_cast<double>(std::numeric_limits<int>::min()) &&
         x <= static_cast<double>(std::numeric_limits<int>::max());
}

// A JSON number read into an integer field must be an integer within int
// range: the JSON library converts a float such as 3e34 with a plain cast,
// which is undefined behaviour (found by fuzz_manifest). `defaults` is the
// struct's own JSON, telling which fields are integers.
absl::Status CheckIntegerFields(const nlohmann::json& json, const nlohmann::json& defaults,
                                const std::string& where) {
  if (!json.is_object()) return absl::OkStatus();  // the conversion reports the type
  auto fits = [](const nlohmann::json& value, const nlohmann::json& like) {
    return !like.is_number_integer() || JsonFitsInt(value);
  };
  for (auto it = json.begin(); it != json.end(); ++it) {
    auto like = defaults.find(it.key());
    if (like == defaults.end()) continue;
    bool ok = fits(it.value(), *like);
    if (like->is_array() && !like->empty() && it.value().is_array()) {
      for (const auto& v : it.value()) ok = ok && fits(v, (*like)[0]);
    }
    if (!ok) return Invalid(absl::StrCat(where, ": ", it.key(), " must be an integer"));
  }
  return absl::OkStatus();
}

absl::StatusOr<ArchitectureOptions> ArchitectureOptionsFromJson(const nlohmann::json& json) {
  try {
    absl::Status integers = CheckIntegerFields(json, ArchitectureOptions(), "architecture");
    if (!integers.ok()) return integers;
    ArchitectureOptions options = json.get<ArchitectureOptions>();
    absl::Status status = Validate(options);
    if (!status.ok()) return status;
    return options;
  } catch (const nlohmann::json::exception& e) {
    return Invalid(absl::StrCat("architecture: ", e.what()));
  }
}

absl::StatusOr<InferenceOptions> InferenceOptionsFromJson(const nlohmann::json& json) {
  try {
    absl::Status integers = CheckIntegerFields(json, InferenceOptions(), "inference");
    if (!integers.ok()) return integers;
    InferenceOptions options = json.get<InferenceOptions>();
    absl::Status status = Validate(options);
    if (!status.ok()) return status;
    return options;
  } catch (const nlohmann::json::exception& e) {
    return Invalid(absl::StrCat("inference: ", e.what()));
  }
}

// ---------------------------------------------------------------------------
// Training options by name.

namespace {

// A value's text into a field of its type; false if it is not one.
bool ParseValue(absl::string_view text, int* out) { return absl::SimpleAtoi(text, out); }
bool ParseValue(absl::string_view text, uint64_t* out) { return absl::SimpleAtoi(text, out); }
bool ParseValue(absl::string_view text, double* out) { return absl::SimpleAtod(text, out); }
bool ParseValue(absl::string_view text, bool* out) { return absl::SimpleAtob(text, out); }
bool ParseValue(absl::string_view text, std::string* out) {
  *out = std::string(text);
  return true;
}
bool ParseValue(absl::string_view text, std::vector<std::string>* out) {
  *out = absl::StrSplit(text, ',', absl::SkipEmpty());
  return true;
}
bool ParseValue(absl::string_view text, std::vector<int>* out) {
  out->clear();
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipEmpty())) {
    int v;
    if (!absl::SimpleAtoi(part, &v)) return false;
    out->push_back(v);
  }
  return true;
}

std::string FormatValue(int v) { return absl::StrCat(v); }
std::string FormatValue(uint64_t v) { return absl::StrCat(v); }
std::string FormatValue(double v) { return nlohmann::json(v).dump(); }  // shortest exact text
std::string FormatValue(bool v) { return v ? "true" : "false"; }
std::string FormatValue(const std::string& v) { return v; }
std::string FormatValue(const std::vector<std::string>& v) { return absl::StrJoin(v, ","); }
std::string FormatValue(const std::vector<int>& v) { return absl::StrJoin(v, ","); }

template <typename V> constexpr OptionKind KindOf();
template <> constexpr OptionKind KindOf<int>() { return OptionKind::kInt; }
template <> constexpr OptionKind KindOf<uint64_t>() { return OptionKind::kUint64; }
template <> constexpr OptionKind KindOf<double>() { return OptionKind::kDouble; }
template <> constexpr OptionKind KindOf<bool>() { return OptionKind::kBool; }
template <> constexpr OptionKind KindOf<std::string>() { return OptionKind::kString; }
template <> constexpr OptionKind KindOf<std::vector<int>>() { return OptionKind::kIntList; }
template <> constexpr OptionKind KindOf<std::vector<std::string>>() { return OptionKind::kStringList; }

const char* KindName(OptionKind kind) {
  switch (kind) {
    case OptionKind::kInt: return "an integer";
    case OptionKind::kUint64: return "a non-negative integer";
    case OptionKind::kDouble: return "a number";
    case OptionKind::kBool: return "true or false";
    case OptionKind::kString: return "a string";
    case OptionKind::kIntList: return "comma-separated integers";
    case OptionKind::kStringList: return "comma-separated names";
  }
  return "a value";
}

// The struct of `setup` that holds fields of S.
template <typename S, typename Setup>
auto& PartOf(Setup& setup) {
  if constexpr (std::is_same_v<S, ArchitectureOptions>) {
    return setup.architecture;
  } else if constexpr (std::is_same_v<S, TrainOptions>) {
    return setup.train;
  } else {
    static_assert(std::is_same_v<S, InferenceOptions>);
    return setup.inference;
  }
}

// The option that sets field `member` of one of the three structs.
template <typename S, typename V>
TrainOption Field(const char* name, V S::*member, const char* help) {
  TrainOption o;
  o.name = o.flag = name;
  o.kind = KindOf<V>();
  o.help = help;
  o.set = [member, name](absl::string_view text, TrainSetup* setup) -> absl::Status {
    V value{};
    if (!ParseValue(text, &value)) {
      return Invalid(absl::StrCat(name, " must be ", KindName(KindOf<V>()), ", not '",
                                  QuoteForMessage(text), "'"));
    }
    PartOf<S>(*setup).*member = std::move(value);
    return absl::OkStatus();
  };
  o.get = [member](const TrainSetup& setup) { return FormatValue(PartOf<S>(setup).*member); };
  return o;
}

// `option` under the older `reds train` flag name `flag`.
TrainOption Flag(const char* flag, TrainOption option) {
  option.flag = flag;
  return option;
}

// `option`, a file or folder of the machine that trains.
TrainOption LocalPath(TrainOption option) {
  option.local_path = true;
  return option;
}

// `option`, then `also` on the setup it set.
TrainOption Then(TrainOption option, void (*also)(TrainSetup*)) {
  auto set = option.set;
  option.set = [set, also](absl::string_view text, TrainSetup* setup) -> absl::Status {
    absl::Status status = set(text, setup);
    if (status.ok()) also(setup);
    return status;
  };
  return option;
}

// An option that applies a named rule (ApplyCalibrationRule, ApplyMethod).
TrainOption Rule(const char* name, const char* help,
                 absl::Status (*apply)(const std::string& value, TrainSetup* setup),
                 std::string (*get)(const TrainSetup& setup)) {
  TrainOption o;
  o.name = o.flag = name;
  o.kind = OptionKind::kString;
  o.help = help;
  o.set = [apply](absl::string_view text, TrainSetup* setup) {
    return apply(std::string(text), setup);
  };
  o.get = get;
  return o;
}

using A = ArchitectureOptions;
using T = TrainOptions;
using I = InferenceOptions;

std::vector<TrainOption> MakeTrainOptionList() {
  std::vector<TrainOption> list = {
      // First: the rule sets several inference options; those given override it.
      Rule("calibration",
           "Cursor calibration: validation (choose percentiles and patience per task on the "
           "validation split), fixed (use the percentile and patience options), or paper (fixed "
           "75/75/1); options given explicitly override what the rule sets.",
           [](const std::string& v, TrainSetup* s) { return ApplyCalibrationRule(v, &s->inference); },
           [](const TrainSetup& s) { return s.inference.calibration; }),

      // The architecture.
      [] {
        TrainOption o = Field("cameras", &A::cameras, "Cameras to use, comma-separated (default: the data's).");
        o.get = [](const TrainSetup&) { return std::string(); };  // the data's
        return o;
      }(),
      Field("window", &A::window, "Frames per state K."),
      Field("encoder", &A::encoder, "Frame encoder: conv (trained end to end) or torchscript."),
      LocalPath(Field("encoder_path", &A::encoder_path, "TorchScript frame encoder file (encoder=torchscript).")),
      Field("encoder_input_size", &A::encoder_input_size, "Input size of the TorchScript encoder."),
      Field("encoder_normalisation", &A::encoder_normalisation,
            "Normalisation of the TorchScript encoder's input: clip or none."),
      Field("encoder_pooling", &A::encoder_pooling, "Token encoder output: tokens, cls or mean."),
      Field("conv_channels", &A::conv_channels, "Channels of the stride-2 conv layers."),
      // The hash text encoder's width follows (text_dim).
      Then(Field("embed_dim", &A::embed_dim, "Width of the temporal model and subtask embeddings."),
           [](TrainSetup* s) { s->architecture.text_dim = s->architecture.embed_dim; }),
      Field("layers", &A::layers, "Transformer layers."),
      Field("heads", &A::heads, "Attention heads."),
      Field("dropout", &A::dropout, "Dropout."),
      Field("use_transformer", &A::use_transformer, "Ablation: false replaces the transformer by an MLP."),
      Field("use_subtask_embedding", &A::use_subtask_embedding, "Ablation: false drops the subtask embedding."),
      Field("failure_head", &A::failure_head,
            "A failure head beside the reward head (one logit: is the window in a failure phase of "
            "its subtask?), trained on the labelled failure phases; read by failure_signal head."),

      // Optimisation.
      Field("steps", &T::steps, "Training steps."),
      Flag("batch", Field("batch_size", &T::batch_size, "Batch size.")),
      Field("lr", &T::lr, "Peak learning rate."),
      Field("beta2", &T::beta2, "AdamW beta2."),
      Field("weight_decay", &T::weight_decay, "AdamW weight decay."),
      // Steps given replace a preset's warm-up fraction.
      Flag("warmup", Then(Field("warmup_steps", &T::warmup_steps, "Linear warm-up steps."),
                          [](TrainSetup* s) { s->train.warmup_fraction = 0; })),
      Field("warmup_fraction", &T::warmup_fraction, "Warm-up as a fraction of steps (overrides warmup)."),
      Field("grad_clip", &T::grad_clip, "Clip the global gradient norm to this (0 = no clipping)."),
      // Losses.
      Field("reward_loss", &T::reward_loss,
            "epic, regression (ablation), discriminator, ranking or rank2reward (baselines; see method)."),
      Field("epic_samples", &T::epic_samples, "Canonical samples per batch element."),
      Field("canonical_pool", &T::canonical_pool, "0: fresh canonical windows per element; N: a shared pool of N."),
      Field("anchor_sampling", &T::anchor_sampling,
            "Anchor windows drawn by frames (each labelled step alike) or by subtask (each "
            "subtask and failure state of a task alike, then a step of it)."),
      Field("train_precision", &T::train_precision,
            "fp32, or bf16: the network's convolutions and matrix products in bfloat16 during "
            "training (weights, optimizer, heads and losses fp32; pays on CPUs with AVX-512 BF16)."),
      Flag("progressive", Field("use_progressive", &T::use_progressive, "Progressive (L_reg) hinge on expert episodes.")),
      Flag("epsilon", Field("progressive_epsilon", &T::progressive_epsilon, "Progressive margin.")),
      Flag("contrastive", Field("use_contrastive", &T::use_contrastive, "Supervised contrastive term.")),
      Field("temperature", &T::temperature, "Contrastive temperature."),
      Field("schedule", &T::schedule, "sum (paper) or alternate (reference)."),
      Flag("failures", Field("use_failures", &T::use_failures, "Train on failure phases when the data has them.")),
      Field("failure_reward", &T::failure_reward,
            "Target reward in a failure phase: minus_one (-1, the reference) or honest (label + 1)."),
      Field("failure_ranking", &T::failure_ranking,
            "Weight of the failure ranking term (a failed window, with every subtask, below a window "
            "before its failure); 0 = off."),
      Field("failure_contrastive", &T::failure_contrastive,
            "Failed windows in the contrastive loss: separate (classes of their own, away from every "
            "subtask's text) or off (reward loss only)."),
      Field("failure_head_weight", &T::failure_head_weight, "Weight of the failure head's logistic loss."),
      // Augmentation and the frozen encoder's features.
      Field("shift_pad", &T::shift_pad, "Random-shift augmentation in pixels (0 = off)."),
      Field("color_jitter", &T::color_jitter, "Colour jitter strength (0 = off)."),
      Flag("tube", Field("tube_augmentation", &T::tube_augmentation, "Same augmentation for all frames of a window.")),
      Field("frozen_feature_cache_mb", &T::frozen_feature_cache_mb,
            "A frozen TorchScript encoder's features are computed once per frame and kept in this "
            "much memory (MiB; 0 = off, encode every step with augmentation)."),
      LocalPath(Field("frozen_feature_cache_dir", &T::frozen_feature_cache_dir,
                      "Also keep a frozen encoder's frame features in this folder (shared by runs, "
                      "keyed by the encoder file's digest and the pixels): later runs encode no "
                      "frame twice.")),
      // Validation, the run.
      Field("val_fraction", &T::val_fraction, "Fraction of episodes held out for validation."),
      Field("eval_every", &T::eval_every, "Validate every N steps."),
      Field("patience", &T::patience, "Early stopping after N validations without gain (0 = off)."),
      Field("seed", &T::seed, "Random seed."),
      Field("threads", &T::threads, "Intra-op threads for LibTorch (0 = all cores)."),
      Field("log_every", &T::log_every, "Progress line every N steps."),
      LocalPath(Field("init_model", &T::init_model, "Fine-tune from this model folder.")),
      Field("checkpoint_every", &T::checkpoint_every,
            "Write the run's whole state every N steps (0 = never) to checkpoint_dir, atomically; "
            "removed once the model is written."),
      LocalPath(Field("checkpoint_dir", &T::checkpoint_dir,
                      "Checkpoint folder (reds train: default the --out folder's name + "
                      "\".checkpoint\").")),
      Field("resume", &T::resume,
            "Continue from the checkpoint in checkpoint_dir if it holds one of this run (same data, "
            "architecture and options; another run's is an error); start afresh if it holds none."),

      // Inference (the cursor; calibrated after training).
      Field("eta", &I::eta, "Inference margin favouring earlier subtasks."),
      Field("advance_percentile", &I::advance_percentile,
            "Cursor advance threshold T_k: this percentile of s_k over expert frames labelled k."),
      Field("failure_percentile", &I::failure_percentile,
            "Cursor failure threshold F_k: this percentile of s_k over expert frames labelled k."),
      Field("failure_patience", &I::failure_patience, "Consecutive steps below F_k before a cursor fails."),
      Field("failure_signal", &I::failure_signal,
            "What the cursor watches for failure: similarity (the current subtask's score s_k, the "
            "paper's rule), reward (the raw reward f(v, z_k) of the current subtask), head (the "
            "failure head's logit; needs failure_head), or auto (the validation calibration "
            "chooses per task)."),
      Field("failure_onset", &I::failure_onset,
            "How a detected failure is dated: run_start (the first step of the run of low values, "
            "the paper's rule), peak (the step after the signal's highest value in the subtask), "
            "or auto (the validation calibration chooses per task; ties keep run_start)."),

      // Last: a method fixes the options it implies, whatever else was given.
      Rule("method",
           "reds, or a baseline / ablation on the same data and encoder: regression, "
           "no_progressive, no_transformer, video_only, discriminator (ORIL-style), ranking "
           "(Rank2Reward-style). Fixes the options it implies (docs/TRAINING.md, \"Methods\").",
           [](const std::string& v, TrainSetup* s) { return ApplyMethod(v, &s->architecture, &s->train); },
           [](const TrainSetup& s) { return s.train.method; }),
  };
  return list;
}

const TrainOption* FindBy(std::string TrainOption::*key, absl::string_view value) {
  for (const TrainOption& option : TrainOptionList()) {
    if (option.*key == value) return &option;
  }
  return nullptr;
}

// `text` as JSON of `kind`; a string when it does not parse.
nlohmann::json TypedJson(OptionKind kind, const std::string& text) {
  switch (kind) {
    case OptionKind::kInt: {
      int v;
      if (ParseValue(text, &v)) return v;
      break;
    }
    case OptionKind::kUint64: {
      uint64_t v;
      if (ParseValue(text, &v)) return v;
      break;
    }
    case OptionKind::kDouble: {
      double v;
      if (ParseValue(text, &v) && std::isfinite(v)) return v;
      break;
    }
    case OptionKind::kBool: {
      bool v;
      if (ParseValue(text, &v)) return v;
      break;
    }
    case OptionKind::kIntList: {
      std::vector<int> v;
      if (ParseValue(text, &v)) return v;
      break;
    }
    case OptionKind::kStringList: {
      std::vector<std::string> v;
      ParseValue(text, &v);
      return v;
    }
    case OptionKind::kString:
      break;
  }
  return text;
}

// A JSON scalar as an override's text; false for null, an object or an array.
bool JsonScalarText(const nlohmann::json& value, std::string* text) {
  if (value.is_string()) {
    *text = value.get<std::string>();
  } else if (value.is_number() || value.is_boolean()) {
    *text = value.dump();
  } else {
    return false;
  }
  return true;
}

}  // namespace

const std::vector<TrainOption>& TrainOptionList() {
  static const auto* list = new std::vector<TrainOption>(MakeTrainOptionList());
  return *list;
}

const TrainOption* FindTrainOption(absl::string_view name) { return FindBy(&TrainOption::name, name); }

absl::StatusOr<TrainSetup> ApplyTrainOverrides(const std::string& preset,
                                               const TrainOverrides& overrides) {
  TrainSetup setup;
  RETURN_IF_ERROR(ApplyPreset(preset, &setup.architecture, &setup.train));
  for (const auto& [name, text] : overrides) {
    if (FindTrainOption(name) == nullptr) {
      return Invalid(absl::StrCat("unknown training option '", QuoteForMessage(name), "'"));
    }
  }
  for (const TrainOption& option : TrainOptionList()) {
    auto given = overrides.find(option.name);
    if (given != overrides.end()) RETURN_IF_ERROR(option.set(given->second, &setup));
  }
  return setup;
}

absl::StatusOr<TrainOverrides> TakeTrainFlags(std::vector<std::string>* args) {
  TrainOverrides overrides;
  std::vector<std::string> rest;
  for (size_t i = 0; i < args->size(); ++i) {
    const std::string& arg = (*args)[i];
    if (arg == "--") {
      rest.insert(rest.end(), args->begin() + static_cast<std::ptrdiff_t>(i), args->end());
      break;
    }
    absl::string_view body = arg;
    if (!absl::ConsumePrefix(&body, "--") && !absl::ConsumePrefix(&body, "-")) {
      rest.push_back(arg);
      continue;
    }
    const size_t equals = body.find('=');
    const absl::string_view flag = body.substr(0, equals);
    const TrainOption* option = FindBy(&TrainOption::flag, flag);
    bool negated = false;
    if (option == nullptr && equals == absl::string_view::npos && absl::StartsWith(flag, "no")) {
      option = FindBy(&TrainOption::flag, flag.substr(2));
      negated = option != nullptr && option->kind == OptionKind::kBool;
      if (!negated) option = nullptr;
    }
    if (option == nullptr) {
      rest.push_back(arg);
      continue;
    }
    if (negated) {
      overrides[option->name] = "false";
    } else if (equals != absl::string_view::npos) {
      overrides[option->name] = std::string(body.substr(equals + 1));
    } else if (option->kind == OptionKind::kBool) {
      overrides[option->name] = "true";
    } else if (i + 1 < args->size()) {
      overrides[option->name] = (*args)[++i];
    } else {
      return absl::InvalidArgumentError(absl::StrCat("--", option->flag, " needs a value"));
    }
  }
  *args = std::move(rest);
  return overrides;
}

nlohmann::json TrainOverridesToJson(const TrainOverrides& overrides) {
  nlohmann::json json = nlohmann::json::object();
  for (const auto& [name, text] : overrides) {
    const TrainOption* option = FindTrainOption(name);
    json[name] = TypedJson(option != nullptr ? option->kind : OptionKind::kString, text);
  }
  return json;
}

absl::StatusOr<TrainOverrides> TrainOverridesFromJson(const nlohmann::json& json) {
  if (!json.is_object()) return Invalid("training options must be a JSON object");
  TrainOverrides overrides;
  for (auto it = json.begin(); it != json.end(); ++it) {
    std::string text;
    if (it.value().is_array()) {
      std::vector<std::string> parts;
      for (const nlohmann::json& element : it.value()) {
        if (!JsonScalarText(element, &text)) return Invalid(absl::StrCat(it.key(), ": not a list of values"));
        parts.push_back(text);
      }
      text = absl::StrJoin(parts, ",");
    } else if (!JsonScalarText(it.value(), &text)) {
      return Invalid(absl::StrCat(it.key(), ": not a value"));
    }
    overrides[it.key()] = text;
  }
  return overrides;
}

}  // namespace reds
