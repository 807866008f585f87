// Internal: an inference-only forward of RedsNet's projection, temporal model
// and reward head for small batches (stream steps, a few sessions), on weights
// packed once when a model is loaded.
//
// Why: at batch 1 a stream step multiplies 4-12 rows by 12 M weights. Every
// LibTorch Linear then re-packs its weight matrix for the BLAS kernel and pays
// per-op dispatch; the step reads the weights several times over and spends
// most of its time in bookkeeping. Here every Linear's weights are stored once
// in 32-column panels (k-major inside a panel), so one pass streams each weight
// exactly once per call at the memory system's rate, with bias and ReLU fused
// into the store. Attention over <= 12 tokens, LayerNorm and residuals are
// plain loops. The embedded conv encoder runs as im2col rows through the same
// kernel (at batch 1 oneDNN's convolutions cost more in dispatch than in
// arithmetic); a TorchScript encoder stays in LibTorch.
//
// Equal to RedsNetImpl::Temporal / Reward / EncodeFrames' projection to about
// 1e-5 in fp32 (summation order differs); with bf16 weights (activations and
// accumulation stay fp32) to the tolerance stated in docs/BENCHMARKS.md.
// Needs AVX-512F or AVX2 with FMA (the best the CPU has is chosen at Create());
// Create() says why it cannot be used otherwise, and callers then keep the
// LibTorch forward. Immutable after Create(); every method may
// run concurrently from many threads (each uses LibTorch's intra-op pool).
#ifndef REDS_MODEL_INTERNAL_FAST_FORWARD_H_
#define REDS_MODEL_INTERNAL_FAST_FORWARD_H_

#include <torch/torch.h>

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "model/internal/networks.h"

namespace reds {

enum class WeightPrecision { kFloat32, kBFloat16 };

// "fp32" | "bf16"; INVALID_ARGUMENT otherwise.
absl::StatusOr<WeightPrecision> ParseWeightPrecision(const std::string& name);
const char* WeightPrecisionName(WeightPrecision precision);

// The instruction sets the packed kernels are written for.
enum class KernelIsa { kAvx512, kAvx2 };
const char* KernelIsaName(KernelIsa isa);  // "avx512" | "avx2"

// The best kernel set this CPU runs (AVX-512F, else AVX2 with FMA), or none.
std::optional<KernelIsa> FastForwardIsa();
bool FastForwardSupported();  // FastForwardIsa() has a value
// Tests: false makes FastForwardIsa() say none (a CPU without either set);
// true restores the real answer.
void SetFastForwardSupportedForTesting(bool supported);
// Tests: true keeps FastForwardIsa() from choosing AVX-512F, so an AVX-512 CPU
// also runs the AVX2 set; false restores the real answer.
void SetFastForwardAvx2OnlyForTesting(bool avx2_only);

class FastForward {
 public:
  // Packs `net`'s weights (copied: the network may be trained on afterwards
  // without changing this forward) for the kernels of FastForwardIsa().
  // FAILED_PRECONDITION when the CPU has neither kernel set, UNIMPLEMENTED for
  // an architecture it does not cover.
  static absl::StatusOr<std::unique_ptr<FastForward>> Create(RedsNetImpl& net,
                                                             WeightPrecision precision);
  ~FastForward();

  WeightPrecision precision() const { return precision_; }
  KernelIsa isa() const { return isa_; }
  // Bytes of packed weights one Temporal + Reward call reads.
  int64_t weight_bytes() const;

  // Encoder features -> frame tokens: (N, in) -> (N, D).
  torch::Tensor Project(const torch::Tensor& features) const;
  // True for the embedded conv encoder, which EncodeFrames then runs packed.
  bool has_encoder() const { return project_hwc_ != nullptr; }
  // As RedsNetImpl::EncodeFrames: (N, 3, S, S) in [0, 1] -> (N, D). Only when
  // has_encoder().
  torch::Tensor EncodeFrames(const torch::Tensor& frames) const;
  // As RedsNetImpl::Temporal: tokens (B, K, C, D), pad (B, K) -> (B, K*C, D).
  torch::Tensor Temporal(const torch::Tensor& tokens, const torch::Tensor& pad) const;
  // As RedsNetImpl::Reward: temporal (B, L, D), z (B, D) -> (B).
  torch::Tensor Reward(const torch::Tensor& temporal, const torch::Tensor& z) const;
  // As RedsNetImpl::FailureLogit (a network with a failure head only).
  torch::Tensor FailureLogit(const torch::Tensor& temporal, const torch::Tensor& z) const;

  struct Linear;  // packed weights of one torch::nn::Linear (fast_forward.cc)
  class Arena;    // the block holding every Linear's packed weights

 private:
  struct ConvLayer {
    int size = 0, in_channels = 0;  // input: size x size x in_channels
    std::unique_ptr<Linear> lin;    // (out, 9 * in_channels) over im2col rows
  };
  struct Block {
    std::vector<float> ln1_w, ln1_b, ln2_w, ln2_b;  // (D)
    std::unique_ptr<Linear> qkv, proj, fc1, fc2;
  };
  FastForward() = default;
  // A two-layer head (ReLU between) on concat(temporal flattened, z).
  torch::Tensor Head(const Linear& first, const Linear& second, const torch::Tensor& temporal,
                     const torch::Tensor& z) const;

  WeightPrecision precision_ = WeightPrecision::kFloat32;
  KernelIsa isa_ = KernelIsa::kAvx512;
  int dim_ = 0, heads_ = 0, window_ = 0, cameras_ = 0;
  bool transformer_ = true;
  std::vector<float> camera_emb_;  // (C, D)
  std::vector<float> time_pos_;    // (K, D)
  std::unique_ptr<Linear> project_;
  std::vector<ConvLayer> conv_;         // the conv encoder, or empty
  std::unique_ptr<Linear> project_hwc_;  // project_ on (H, W, C)-ordered features
  std::vector<Block> blocks_;
  std::unique_ptr<Linear> mlp1_, mlp2_;  // the no-transformer ablation
  std::vector<float> lnf_w_, lnf_b_;
  std::unique_ptr<Linear> head1_, head2_;
  std::unique_ptr<Linear> fail1_, fail2_;  // the failure head, or null
  std::unique_ptr<Arena> arena_;
};

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_FAST_FORWARD_H_
