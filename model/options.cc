#include "model/options.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <iterator>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

namespace reds {

NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(
    ArchitectureOptions, frame_size, cameras, window, encoder, encoder_path, encoder_input_size,
    encoder_normalisation, encoder_pooling, conv_channels, embed_dim, layers, heads, ff_mult,
    dropout, use_transformer, text_encoder, text_encoder_path, text_vocab_path, text_dim, adapter_hidden, adapter_init, use_subtask_embedding,
    head_hidden, failure_head)

NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE_WITH_DEFAULT(
    TrainOptions, steps, batch_size, lr, beta1, beta2, weight_decay, warmup_steps,
    warmup_fraction, grad_clip, method, reward_loss, epic_samples, canonical_pool, use_progressive,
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
  if (method == "video_only" || method == "discriminator" || method == "ranking") {
    arch->use_subtask_embedding = false;
    train->use_contrastive = false;
  }
  if (method == "discriminator" || method == "ranking") {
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
  if (o.warmup_steps < 0 || o.warmup_fraction < 0 || o.warmup_fraction > 1) {
    return Invalid("warm-up must be >= 0 (fraction <= 1)");
  }
  if (o.reward_loss != "epic" && o.reward_loss != "regression" && o.reward_loss != "discriminator" &&
      o.reward_loss != "ranking") {
    return Invalid("reward_loss must be epic, regression, discriminator or ranking");
  }
  if (std::find(std::begin(kMethods), std::end(kMethods), o.method) == std::end(kMethods)) {
    return Invalid(absl::StrCat("method must be one of ", absl::StrJoin(kMethods, ", ")));
  }
  if (o.epic_samples < 1) return Invalid("epic_samples must be >= 1");
  if (o.canonical_pool < 0) return Invalid("canonical_pool must be >= 0");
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

}  // namespace reds
