// Internal: the REDS networks in LibTorch (REDS_SPEC.md "Architecture").
// Only model/*.cc and tests include this header (it pulls in torch).
//
// RedsNet = frame encoder E_v (+ projection and camera tokens), causal
// transformer over the window, subtask adapter on hashed text embeddings and
// the reward head. Not thread-safe for training; forward in eval mode under
// torch::InferenceMode may run concurrently.
#ifndef REDS_MODEL_INTERNAL_NETWORKS_H_
#define REDS_MODEL_INTERNAL_NETWORKS_H_

#include <torch/torch.h>

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "model/internal/feature_cache.h"
#include "model/options.h"
#include "opencv2/core.hpp"

namespace reds {

// Offline text encoder: signed feature hashing of word unigrams, word bigrams
// and character trigrams, L2-normalised. Any instruction gets an embedding;
// instructions sharing words get similar ones. Deterministic across runs and
// machines (FNV-1a). Returns (dim).
std::vector<float> HashTextEmbedding(const std::string& text, int dim);
// (m, dim) for m instructions.
torch::Tensor HashTextEmbeddings(const std::vector<std::string>& texts, int dim);

// Instruction encoder: m instructions -> (m, width) features. Frozen (no
// trainable parameters); thread-safe once built.
class TextEncoder {
 public:
  virtual ~TextEncoder() = default;
  virtual torch::Tensor Embed(const std::vector<std::string>& texts) const = 0;
  virtual int width() const = 0;
};
// The hashed n-gram encoder (HashTextEmbeddings) of width `dim`.
std::shared_ptr<const TextEncoder> MakeHashTextEncoder(int dim);
// A frozen pre-trained text tower exported to TorchScript (e.g. CLIP's
// encode_text) with CLIP's byte-pair tokenizer over the merges file at
// `vocab_path` (model/clip_tokenizer.h): ids (m, 77) int64 in, (m, W) or
// (m, 77, W) out (then the row of each text's end token, where CLIP pools).
// Probed once at load. INVALID_ARGUMENT (naming the file) for a missing or
// unloadable module or vocabulary, or an output of another shape.
absl::StatusOr<std::shared_ptr<const TextEncoder>> LoadTorchScriptTextEncoder(
    const std::string& path, const std::string& vocab_path);

// Sets this thread's LibTorch CPU autocast for its lifetime and restores what
// was there after. `enabled`: convolutions and matrix products run in `dtype`
// (TrainOptions::train_precision), their weight casts cached until the
// outermost enabling scope ends; not `enabled`: an enclosing autocast is off
// inside (a frozen tower stays fp32 in a bf16 training step).
class CpuAutocast {
 public:
  explicit CpuAutocast(bool enabled, at::ScalarType dtype = at::kBFloat16);
  ~CpuAutocast();
  CpuAutocast(const CpuAutocast&) = delete;
  CpuAutocast& operator=(const CpuAutocast&) = delete;

 private:
  bool enabled_;
  bool was_enabled_;
  at::ScalarType was_dtype_;
};

// Frame encoder interface: (N, 3, S, S) floats in [0, 1] -> (N, tokens, width).
class FrameEncoderImpl : public torch::nn::Module {
 public:
  virtual torch::Tensor forward(const torch::Tensor& frames) = 0;
  virtual int tokens() const = 0;
  virtual int width() const = 0;
  // A frozen encoder has no trainable parameters (a pre-trained one).
  virtual bool frozen() const = 0;
};

// The embedded default: stride-2 3x3 convolutions with ReLU, flattened.
class ConvEncoderImpl : public FrameEncoderImpl {
 public:
  ConvEncoderImpl(int frame_size, const std::vector<int>& channels);
  torch::Tensor forward(const torch::Tensor& frames) override;
  int tokens() const override { return 1; }
  int width() const override { return width_; }
  bool frozen() const override { return false; }

 private:
  torch::nn::Sequential net_{nullptr};
  int width_ = 0;
};

// A frozen pre-trained encoder exported to TorchScript (e.g. a CLIP ViT-B/16
// image tower). Frames are resized (bicubic) to `input_size` and normalised
// (CLIP mean/std) before the call. Its output (N, D) or (N, tokens, D) is
// probed once at load with a dummy batch.
class TorchScriptEncoderImpl : public FrameEncoderImpl {
 public:
  static absl::StatusOr<std::shared_ptr<TorchScriptEncoderImpl>> Load(const std::string& path,
                                                                      int input_size,
                                                                      const std::string& norm);
  torch::Tensor forward(const torch::Tensor& frames) override;
  int tokens() const override { return tokens_; }
  int width() const override { return width_; }
  bool frozen() const override { return true; }
  // Frames this process's TorchScript encoders have encoded (for tests).
  static int64_t FramesEncodedForTesting();

 private:
  TorchScriptEncoderImpl() = default;
  std::shared_ptr<torch::jit::Module> module_;
  int input_size_ = 224;
  bool clip_norm_ = true;
  int tokens_ = 1;
  int width_ = 0;
};

// Fixed sin-cos position embeddings. 1-D: (length, dim). 2-D on a g x g grid:
// (g*g, dim), half the channels for rows, half for columns.
torch::Tensor SinCos1D(int length, int dim);
torch::Tensor SinCos2D(int grid, int dim);

// Pre-LayerNorm GPT block with an explicit attention mask.
class CausalBlockImpl : public torch::nn::Module {
 public:
  CausalBlockImpl(int dim, int heads, int ff_mult, double dropout);
  // x: (B, L, D); allowed: (B, L, L) bool, true where query i may attend key j.
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& allowed);

 private:
  int heads_;
  torch::nn::LayerNorm ln1_{nullptr}, ln2_{nullptr};
  torch::nn::Linear qkv_{nullptr}, proj_{nullptr}, fc1_{nullptr}, fc2_{nullptr};
  torch::nn::Dropout drop_{nullptr};
};
TORCH_MODULE(CausalBlock);

// The whole reward model.
class RedsNetImpl : public torch::nn::Module {
 public:
  // `text`: the instruction encoder; null = the hashed one of options.text_dim.
  RedsNetImpl(const ArchitectureOptions& options, std::shared_ptr<FrameEncoderImpl> encoder,
              std::shared_ptr<const TextEncoder> text = nullptr);

  const ArchitectureOptions& options() const { return options_; }
  FrameEncoderImpl& encoder() { return *encoder_; }

  // Frames -> per-frame tokens for the temporal model, before camera and
  // position embeddings: (N, 3, S, S) in [0, 1] -> (N, D).
  torch::Tensor EncodeFrames(const torch::Tensor& frames);
  // EncodeFrames before the projection: (N, 3, S, S) -> (N, in), `in` being
  // project's input width (pooled or flattened encoder tokens).
  // With a feature cache (frozen encoders only) each distinct frame runs
  // through the encoder once.
  torch::Tensor EncoderFeatures(const torch::Tensor& frames);
  // Attaches (or, with null, detaches) a cache of EncoderFeatures' rows;
  // ignored for an encoder that trains.
  void SetFeatureCache(std::shared_ptr<FrameFeatureCache> cache) { feature_cache_ = std::move(cache); }
  // EncoderFeatures' width (`in`).
  int64_t feature_width() const { return project_->options.in_features(); }

  // Temporal model over windows of frame tokens.
  // tokens: (B, K, C, D) frame tokens of K steps x C cameras;
  // pad: (B, K) bool, true for left-padding steps.
  // Returns (B, K*C, D), the output at every position.
  torch::Tensor Temporal(const torch::Tensor& tokens, const torch::Tensor& pad);

  // Text features e of instructions from the network's text encoder:
  // (M) strings -> (M, text_dim), no gradient.
  torch::Tensor TextFeatures(const std::vector<std::string>& instructions) const;
  // Subtask embeddings z from text features: (M, text_dim) -> (M, D).
  torch::Tensor SubtaskEmbeddings(const torch::Tensor& text);

  // Video representation v_t = last position: (B, L, D) -> (B, D).
  static torch::Tensor LastStep(const torch::Tensor& temporal) {
    return temporal.select(1, temporal.size(1) - 1);
  }
  // Reward head: temporal (B, L, D), z (B, D) -> (B).
  torch::Tensor Reward(const torch::Tensor& temporal, const torch::Tensor& z);
  // Failure head (options().failure_head only): the same input -> (B) logits
  // that the window is in a failure phase of subtask z.
  torch::Tensor FailureLogit(const torch::Tensor& temporal, const torch::Tensor& z);
  // Similarity (cos + 1) / 2: v (B, D), z (M, D) -> (B, M).
  static torch::Tensor Similarity(const torch::Tensor& v, const torch::Tensor& z);

  // Trainable parameters (excludes a frozen encoder's).
  std::vector<torch::Tensor> TrainableParameters();

 private:
  torch::Tensor ComputeEncoderFeatures(const torch::Tensor& frames);

  ArchitectureOptions options_;
  std::shared_ptr<FrameEncoderImpl> encoder_;
  torch::nn::Linear project_{nullptr};
  torch::Tensor patch_pos_;   // (tokens-1, width) 2-D positions, or undefined
  torch::Tensor camera_emb_;  // (C, D) learned
  torch::Tensor time_pos_;    // (K, D) fixed
  torch::nn::ModuleList blocks_{nullptr};
  torch::nn::Sequential frame_mlp_{nullptr};  // ablation: no transformer
  torch::nn::LayerNorm ln_f_{nullptr};
  std::shared_ptr<const TextEncoder> text_;
  std::shared_ptr<FrameFeatureCache> feature_cache_;
  torch::nn::Linear text_proj_{nullptr};  // text_dim -> D when they differ
  torch::Tensor adapter_w_;   // () scalar, a = sigmoid(w)
  torch::nn::Sequential adapter_mlp_{nullptr};
  torch::nn::Sequential head_{nullptr};
  torch::nn::Sequential failure_head_{nullptr};  // or null
};
TORCH_MODULE(RedsNet);

// Builds the network for `options` (loading a TorchScript encoder from
// `encoder_path_override` if non-empty, else options.encoder_path; a
// TorchScript text tower from options.text_encoder_path, whose width then
// sets the network's text_dim: read it back from net->options()).
absl::StatusOr<RedsNet> BuildRedsNet(const ArchitectureOptions& options,
                                     const std::string& encoder_path_override = "");

// `options` with its relative file paths (encoder, text encoder, vocabulary)
// made relative to `dir` (a model folder, where an artefact keeps them).
ArchitectureOptions WithFilesIn(ArchitectureOptions options, const std::string& dir);

// RGB uint8 frames (CV_8UC3, size S x S) -> (N, 3, S, S) float in [0, 1], in
// channels-last memory (a permuted view; call .contiguous() for NCHW).
torch::Tensor FramesToTensor(const std::vector<cv::Mat>& frames);

// Saves / loads the trainable state (parameters and buffers, excluding a
// TorchScript encoder, which is stored as its own file).
absl::Status SaveWeights(RedsNet& net, const std::string& path);
absl::Status LoadWeights(RedsNet& net, const std::string& path);

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_NETWORKS_H_
