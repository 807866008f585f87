// FastForward (model/internal/fast_forward.h): weights packed once, a forward
// of plain loops around the packed kernels (model/internal/fast_kernels.h).
#include "model/internal/fast_forward.h"

#include <ATen/Parallel.h>

#include <sys/mman.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/internal/fast_kernels.h"
#include "model/internal/forward_team.h"

namespace reds {

using fast::kPanel;

struct FastForward::Linear {
  int in = 0, out = 0, panels = 0;
  bool bf16 = false;
  KernelIsa isa = KernelIsa::kAvx512;  // the kernel set that runs it
  std::vector<float> w32;     // (panels, in, 32) until placed in the arena
  std::vector<uint16_t> w16;  // (panels, in, 32), bf16, until placed
  const void* weights = nullptr;  // the packed panels, in the arena
  std::vector<float> bias;    // (panels * 32), zero beyond `out`

  int64_t weight_bytes() const { return static_cast<int64_t>(panels) * in * kPanel * (bf16 ? 2 : 4); }
  int64_t bytes() const { return weight_bytes() + static_cast<int64_t>(bias.size()) * 4; }
};

// All packed weights of a model in one block, in the order a forward reads
// them, on 2 MiB pages where the kernel allows (transparent huge pages on
// request): a step streams tens of MB, and with 4 KiB pages the hardware
// prefetcher stops at every page boundary and the TLB misses (measured up
// to 2x slower).
class FastForward::Arena {
 public:
  explicit Arena(size_t bytes) : bytes_(RoundUp(std::max<size_t>(bytes, 1), kHuge)) {
    data_ = static_cast<char*>(std::aligned_alloc(kHuge, bytes_));
    CHECK(data_ != nullptr) << "cannot allocate " << bytes_ << " bytes of packed weights";
#ifdef MADV_HUGEPAGE
    madvise(data_, bytes_, MADV_HUGEPAGE);  // a hint: fine if refused
#endif
  }
  ~Arena() { std::free(data_); }
  Arena(const Arena&) = delete;
  Arena& operator=(const Arena&) = delete;

  // Moves `lin`'s packed weights into the arena.
  void Place(FastForward::Linear* lin) {
    const size_t n = static_cast<size_t>(lin->weight_bytes());
    CHECK_LE(used_ + n, bytes_);
    char* dst = data_ + used_;
    if (lin->bf16) {
      std::memcpy(dst, lin->w16.data(), n);
      lin->w16 = {};
    } else {
      std::memcpy(dst, lin->w32.data(), n);
      lin->w32 = {};
    }
    lin->weights = dst;
    used_ += RoundUp(n, 64);
  }

  static size_t RoundUp(size_t n, size_t to) { return (n + to - 1) / to * to; }

 private:
  static constexpr size_t kHuge = size_t{2} << 20;
  size_t bytes_;
  size_t used_ = 0;
  char* data_ = nullptr;
};

namespace {

uint16_t ToBFloat16(float v) {  // round to nearest even
  uint32_t bits;
  std::memcpy(&bits, &v, sizeof(bits));
  if ((bits & 0x7f800000u) == 0x7f800000u) return static_cast<uint16_t>(bits >> 16);  // inf/nan
  bits += 0x7fffu + ((bits >> 16) & 1u);
  return static_cast<uint16_t>(bits >> 16);
}

std::vector<float> ToVector(const torch::Tensor& t) {
  torch::Tensor c = t.detach().to(torch::kFloat32).contiguous();
  return std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel());
}

std::unique_ptr<FastForward::Linear> Pack(const torch::Tensor& weight, const torch::Tensor& bias,
                                          WeightPrecision precision, KernelIsa isa) {
  auto lin = std::make_unique<FastForward::Linear>();
  lin->isa = isa;
  torch::Tensor w = weight.detach().to(torch::kFloat32).contiguous();  // (out, in)
  lin->out = static_cast<int>(w.size(0));
  lin->in = static_cast<int>(w.size(1));
  lin->panels = (lin->out + kPanel - 1) / kPanel;
  lin->bf16 = precision == WeightPrecision::kBFloat16;
  lin->bias.assign(static_cast<size_t>(lin->panels) * kPanel, 0.0f);
  if (bias.defined()) {
    std::vector<float> b = ToVector(bias);
    std::copy(b.begin(), b.end(), lin->bias.begin());
  }
  const size_t total = static_cast<size_t>(lin->panels) * lin->in * kPanel;
  std::vector<float> packed(total, 0.0f);
  const float* src = w.data_ptr<float>();
  for (int o = 0; o < lin->out; ++o) {
    const int p = o / kPanel, j = o % kPanel;
    for (int k = 0; k < lin->in; ++k) {
      packed[(static_cast<size_t>(p) * lin->in + k) * kPanel + j] =
          src[static_cast<size_t>(o) * lin->in + k];
    }
  }
  if (lin->bf16) {
    lin->w16.resize(total);
    for (size_t i = 0; i < total; ++i) lin->w16[i] = ToBFloat16(packed[i]);
  } else {
    lin->w32 = std::move(packed);
  }
  return lin;
}

const fast::KernelSet& Kernels(KernelIsa isa) {
  return isa == KernelIsa::kAvx2 ? fast::kAvx2Kernels : fast::kAvx512Kernels;
}

// y (rows, out) = x (rows, in) W^T + b [ReLU], panels split over the intra-op
// threads when the call is large enough to pay for the hand-off.
void Apply(const FastForward::Linear& lin, const float* x, int64_t x_stride, int rows, bool relu,
           float* y, int64_t y_stride) {
  auto run = [&](int64_t panel_begin, int64_t panel_end, int64_t row_begin, int64_t row_end) {
    const float* xr = x + row_begin * x_stride;
    float* yr = y + row_begin * y_stride;
    const int n = static_cast<int>(row_end - row_begin);
    const int pb = static_cast<int>(panel_begin), pe = static_cast<int>(panel_end);
    const fast::KernelSet& kernels = Kernels(lin.isa);
    if (lin.bf16) {
      kernels.bf16(xr, x_stride, n, static_cast<const uint16_t*>(lin.weights), lin.bias.data(),
                   lin.in, lin.out, pb, pe, relu, yr, y_stride);
    } else {
      kernels.f32(xr, x_stride, n, static_cast<const float*>(lin.weights), lin.bias.data(), lin.in,
                  lin.out, pb, pe, relu, yr, y_stride);
    }
  };
  // About 64 K multiply-adds per task before work is handed to another
  // thread; split the panels (weights read once) unless there are too few of
  // them for the threads, as in the convolutions (many rows, 1-2 panels).
  const int64_t work = static_cast<int64_t>(lin.in) * kPanel * lin.panels * rows;
  ForwardTeam* team = ForwardTeam::Current();
  const int threads = team != nullptr ? team->threads() : at::get_num_threads();
  // The calling thread's team where this packed call holds one (one wake-up
  // per call), LibTorch's threads otherwise; `fn` is passed on without a copy.
  auto parallel_for = [team](int64_t n, int64_t grain, const auto& fn) {
    if (team != nullptr) {
      team->ParallelFor(n, grain, fn);
    } else {
      at::parallel_for(0, n, grain, fn);
    }
  };
  if (threads == 1 || work < (int64_t{1} << 17)) {
    run(0, lin.panels, 0, rows);
  } else if (lin.panels >= 2 * threads) {
    const int64_t per_panel = work / lin.panels;
    parallel_for(lin.panels, std::max<int64_t>(1, (int64_t{1} << 16) / per_panel),
                 [&](int64_t b, int64_t e) { run(b, e, 0, rows); });
  } else {
    const int block = Kernels(lin.isa).row_block;
    const int64_t blocks = (rows + block - 1) / block;
    parallel_for(blocks, 1, [&](int64_t b, int64_t e) {
      run(0, lin.panels, b * block, std::min<int64_t>(rows, e * block));
    });
  }
}

// LayerNorm over the last dimension (eps 1e-5, biased variance, as torch).
void LayerNorm(const float* x, int rows, int dim, const std::vector<float>& w,
               const std::vector<float>& b, float* y) {
  for (int r = 0; r < rows; ++r) {
    const float* xr = x + static_cast<int64_t>(r) * dim;
    float* yr = y + static_cast<int64_t>(r) * dim;
    float mean = 0;
    for (int i = 0; i < dim; ++i) mean += xr[i];
    mean /= static_cast<float>(dim);
    float var = 0;
    for (int i = 0; i < dim; ++i) var += (xr[i] - mean) * (xr[i] - mean);
    var /= static_cast<float>(dim);
    const float inv = 1.0f / std::sqrt(var + 1e-5f);
    for (int i = 0; i < dim; ++i) yr[i] = (xr[i] - mean) * inv * w[static_cast<size_t>(i)] + b[static_cast<size_t>(i)];
  }
}

torch::Tensor Floats(const torch::Tensor& t) { return t.to(torch::kFloat32).contiguous(); }

// im2col of a 3x3, stride-2, padding-1 convolution on one NHWC image:
// rows = output positions (oy * out + ox), columns = (ky * 3 + kx) * c + ci,
// zero outside the image; `offset` is added to every pixel (the encoder's
// -0.5 on its input).
void Im2Col(const float* in, int size, int c, float offset, float* cols) {
  const int out = (size + 1) / 2;
  for (int oy = 0; oy < out; ++oy) {
    for (int ox = 0; ox < out; ++ox) {
      float* row = cols + (static_cast<int64_t>(oy) * out + ox) * 9 * c;
      for (int ky = 0; ky < 3; ++ky) {
        const int iy = oy * 2 - 1 + ky;
        for (int kx = 0; kx < 3; ++kx) {
          const int ix = ox * 2 - 1 + kx;
          float* dst = row + (ky * 3 + kx) * c;
          if (iy < 0 || iy >= size || ix < 0 || ix >= size) {
            std::fill(dst, dst + c, 0.0f);
          } else {
            const float* src = in + (static_cast<int64_t>(iy) * size + ix) * c;
            for (int ci = 0; ci < c; ++ci) dst[ci] = src[ci] + offset;
          }
        }
      }
    }
  }
}

}  // namespace

absl::StatusOr<WeightPrecision> ParseWeightPrecision(const std::string& name) {
  if (name == "fp32") return WeightPrecision::kFloat32;
  if (name == "bf16") return WeightPrecision::kBFloat16;
  return absl::InvalidArgumentError(
      absl::StrCat("weight precision '", name, "' is not one of fp32, bf16"));
}

const char* WeightPrecisionName(WeightPrecision precision) {
  return precision == WeightPrecision::kBFloat16 ? "bf16" : "fp32";
}

const char* KernelIsaName(KernelIsa isa) { return isa == KernelIsa::kAvx2 ? "avx2" : "avx512"; }

namespace {
std::atomic<bool> g_forced_unsupported{false};
std::atomic<bool> g_avx2_only{false};
}  // namespace

std::optional<KernelIsa> FastForwardIsa() {
  if (g_forced_unsupported.load(std::memory_order_relaxed)) return std::nullopt;
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx512f") && !g_avx2_only.load(std::memory_order_relaxed)) {
    return KernelIsa::kAvx512;
  }
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return KernelIsa::kAvx2;
  return std::nullopt;
}

bool FastForwardSupported() { return FastForwardIsa().has_value(); }

void SetFastForwardSupportedForTesting(bool supported) {
  g_forced_unsupported.store(!supported, std::memory_order_relaxed);
}

void SetFastForwardAvx2OnlyForTesting(bool avx2_only) {
  g_avx2_only.store(avx2_only, std::memory_order_relaxed);
}

FastForward::~FastForward() = default;

absl::StatusOr<std::unique_ptr<FastForward>> FastForward::Create(RedsNetImpl& net,
                                                                 WeightPrecision precision) {
  const std::optional<KernelIsa> isa = FastForwardIsa();
  if (!isa) {
    return absl::FailedPreconditionError(
        "the packed forward needs a CPU with AVX-512F or AVX2 and FMA; this one has neither");
  }
  const ArchitectureOptions& a = net.options();
  if (a.ff_mult < 1 || a.embed_dim % a.heads != 0) {
    return absl::UnimplementedError("architecture not covered by the packed forward");
  }
  std::unique_ptr<FastForward> f(new FastForward());
  f->precision_ = precision;
  f->isa_ = *isa;
  f->dim_ = a.embed_dim;
  f->heads_ = a.heads;
  f->window_ = a.window;
  f->cameras_ = static_cast<int>(a.cameras.size());
  f->transformer_ = a.use_transformer;
  torch::NoGradGuard no_grad;
  auto params = net.named_parameters(/*recurse=*/true);
  auto buffers = net.named_buffers(/*recurse=*/true);
  auto get = [&](const std::string& name) -> torch::Tensor {
    if (const torch::Tensor* p = params.find(name)) return *p;
    if (const torch::Tensor* b = buffers.find(name)) return *b;
    return torch::Tensor();
  };
  auto linear = [&](const std::string& prefix) {
    return Pack(get(prefix + ".weight"), get(prefix + ".bias"), precision, *isa);
  };
  for (const char* name : {"project.weight", "camera_emb", "time_pos", "ln_f.weight",
                           "head.0.weight", "head.2.weight"}) {
    if (!get(name).defined()) {
      return absl::UnimplementedError(absl::StrCat("the packed forward misses '", name, "'"));
    }
  }
  // The embedded conv encoder: each 3x3 stride-2 convolution as a Linear
  // over im2col rows (weights kept fp32: they are small), and the projection
  // with its columns reordered from torch's (C, H, W) flattening to the
  // (H, W, C) order the packed convolutions produce.
  if (a.encoder == "conv") {
    int size = a.frame_size, in_channels = 3;
    for (size_t i = 0; i < a.conv_channels.size(); ++i) {
      const std::string p = absl::StrCat("encoder.net.", 2 * i, ".");
      torch::Tensor w = get(p + "weight");  // (out, in, 3, 3)
      if (!w.defined() || w.size(1) != in_channels || w.size(2) != 3 || w.size(3) != 3) {
        return absl::UnimplementedError("the packed forward does not cover this encoder");
      }
      ConvLayer layer;
      layer.size = size;
      layer.in_channels = in_channels;
      layer.lin = Pack(w.permute({0, 2, 3, 1}).reshape({w.size(0), -1}), get(p + "bias"),
                       WeightPrecision::kFloat32, *isa);
      f->conv_.push_back(std::move(layer));
      in_channels = static_cast<int>(w.size(0));
      size = (size + 1) / 2;
    }
    torch::Tensor pw = get("project.weight");  // (D, C * s * s)
    if (pw.size(1) != static_cast<int64_t>(in_channels) * size * size) {
      return absl::UnimplementedError("the packed forward does not cover this encoder");
    }
    f->project_hwc_ = Pack(pw.view({pw.size(0), in_channels, size, size}).permute({0, 2, 3, 1})
                               .reshape({pw.size(0), -1}),
                           get("project.bias"), precision, *isa);
  }
  f->project_ = linear("project");
  f->camera_emb_ = ToVector(get("camera_emb"));
  f->time_pos_ = ToVector(get("time_pos"));
  if (a.use_transformer) {
    for (int i = 0; i < a.layers; ++i) {
      const std::string p = absl::StrCat("blocks.", i, ".");
      Block block;
      block.ln1_w = ToVector(get(p + "ln1.weight"));
      block.ln1_b = ToVector(get(p + "ln1.bias"));
      block.ln2_w = ToVector(get(p + "ln2.weight"));
      block.ln2_b = ToVector(get(p + "ln2.bias"));
      block.qkv = linear(p + "qkv");
      block.proj = linear(p + "proj");
      block.fc1 = linear(p + "fc1");
      block.fc2 = linear(p + "fc2");
      f->blocks_.push_back(std::move(block));
    }
  } else {
    f->mlp1_ = linear("frame_mlp.0");
    f->mlp2_ = linear("frame_mlp.2");
  }
  f->lnf_w_ = ToVector(get("ln_f.weight"));
  f->lnf_b_ = ToVector(get("ln_f.bias"));
  f->head1_ = linear("head.0");
  f->head2_ = linear("head.2");
  if (a.failure_head) {
    if (!get("failure_head.0.weight").defined()) {
      return absl::UnimplementedError("the packed forward misses 'failure_head.0.weight'");
    }
    f->fail1_ = linear("failure_head.0");
    f->fail2_ = linear("failure_head.2");
  }
  // Into one arena, in the order of use.
  std::vector<Linear*> order;
  for (ConvLayer& layer : f->conv_) order.push_back(layer.lin.get());
  if (f->project_hwc_) order.push_back(f->project_hwc_.get());
  order.push_back(f->project_.get());
  for (Block& b : f->blocks_) {
    for (Linear* lin : {b.qkv.get(), b.proj.get(), b.fc1.get(), b.fc2.get()}) order.push_back(lin);
  }
  if (f->mlp1_) order.insert(order.end(), {f->mlp1_.get(), f->mlp2_.get()});
  order.insert(order.end(), {f->head1_.get(), f->head2_.get()});
  if (f->fail1_) order.insert(order.end(), {f->fail1_.get(), f->fail2_.get()});
  size_t total = 0;
  for (const Linear* lin : order) total += Arena::RoundUp(static_cast<size_t>(lin->weight_bytes()), 64);
  f->arena_ = std::make_unique<Arena>(total);
  for (Linear* lin : order) f->arena_->Place(lin);
  return f;
}

int64_t FastForward::weight_bytes() const {
  int64_t bytes = 0;
  for (const Block& b : blocks_) {
    bytes += b.qkv->bytes() + b.proj->bytes() + b.fc1->bytes() + b.fc2->bytes();
  }
  if (mlp1_) bytes += mlp1_->bytes() + mlp2_->bytes();
  return bytes + head1_->bytes() + head2_->bytes();
}

torch::Tensor FastForward::EncodeFrames(const torch::Tensor& frames) const {
  ForwardTeam::Scope team(at::get_num_threads());
  // (N, 3, S, S) -> NHWC floats (no copy for the channels-last tensors of
  // FramesToTensor).
  torch::Tensor nhwc = frames.to(torch::kFloat32).permute({0, 2, 3, 1}).contiguous();
  const int n = static_cast<int>(nhwc.size(0));
  torch::Tensor out = torch::empty({n, dim_});
  const int64_t frame_floats = nhwc.size(1) * nhwc.size(2) * nhwc.size(3);
  std::vector<float> cols, act, features(static_cast<size_t>(n) * project_hwc_->in);
  for (int i = 0; i < n; ++i) {
    const float* in = nhwc.data_ptr<float>() + i * frame_floats;
    float offset = -0.5f;
    std::vector<float> prev;
    for (size_t l = 0; l < conv_.size(); ++l) {
      const ConvLayer& layer = conv_[l];
      const int out_size = (layer.size + 1) / 2;
      const int rows = out_size * out_size;
      cols.resize(static_cast<size_t>(rows) * layer.lin->in);
      Im2Col(in, layer.size, layer.in_channels, offset, cols.data());
      const bool last = l + 1 == conv_.size();
      // The last layer writes this frame's (H, W, C) features in place.
      if (!last) act.resize(static_cast<size_t>(rows) * layer.lin->out);
      float* dst = last ? features.data() + static_cast<int64_t>(i) * project_hwc_->in : act.data();
      Apply(*layer.lin, cols.data(), layer.lin->in, rows, true, dst, layer.lin->out);
      if (!last) {
        prev.swap(act);  // the next layer reads this one's output
        in = prev.data();
      }
      offset = 0.0f;
    }
  }
  Apply(*project_hwc_, features.data(), project_hwc_->in, n, false, out.data_ptr<float>(), dim_);
  return out;
}

torch::Tensor FastForward::Project(const torch::Tensor& features) const {
  ForwardTeam::Scope team(at::get_num_threads());
  torch::Tensor x = Floats(features);
  const int rows = static_cast<int>(x.size(0));
  torch::Tensor y = torch::empty({rows, dim_});
  Apply(*project_, x.data_ptr<float>(), x.size(1), rows, false, y.data_ptr<float>(), dim_);
  return y;
}

torch::Tensor FastForward::Temporal(const torch::Tensor& tokens_in, const torch::Tensor& pad_in) const {
  ForwardTeam::Scope team(at::get_num_threads());
  torch::Tensor tokens = Floats(tokens_in);                  // (B, K, C, D)
  torch::Tensor pad = pad_in.to(torch::kBool).contiguous();  // (B, K)
  const int b = static_cast<int>(tokens.size(0)), k = static_cast<int>(tokens.size(1));
  const int c = cameras_, d = dim_, l = k * c, rows = b * l;
  const float* src = tokens.data_ptr<float>();
  const bool* pad_p = pad.data_ptr<bool>();
  torch::Tensor out = torch::empty({b, l, d});
  float* x = out.data_ptr<float>();  // the residual stream, (B*L, D)
  // Camera tokens and time positions.
  for (int i = 0; i < b; ++i) {
    for (int t = 0; t < k; ++t) {
      for (int cam = 0; cam < c; ++cam) {
        const int64_t row = (static_cast<int64_t>(i) * k + t) * c + cam;
        const float* s = src + row * d;
        const float* ce = camera_emb_.data() + static_cast<int64_t>(cam) * d;
        const float* tp = time_pos_.data() + static_cast<int64_t>(t) * d;
        float* xr = x + row * d;
        for (int j = 0; j < d; ++j) xr[j] = s[j] + ce[j] + tp[j];
      }
    }
  }
  std::vector<float> h(static_cast<size_t>(rows) * d), tmp(static_cast<size_t>(rows) * d);
  if (transformer_) {
    const int dh = d / heads_;
    const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
    const int ff = blocks_.empty() ? 0 : blocks_[0].fc1->out;
    std::vector<float> qkv(static_cast<size_t>(rows) * 3 * d), att(static_cast<size_t>(rows) * d),
        hidden(static_cast<size_t>(rows) * ff), scores(static_cast<size_t>(l));
    for (const Block& block : blocks_) {
      LayerNorm(x, rows, d, block.ln1_w, block.ln1_b, h.data());
      Apply(*block.qkv, h.data(), d, rows, false, qkv.data(), 3 * d);
      // Causal attention within each window; padding steps are never keys
      // (except to themselves).
      for (int i = 0; i < b; ++i) {
        for (int head = 0; head < heads_; ++head) {
          for (int q = 0; q < l; ++q) {
            const float* qv = qkv.data() + (static_cast<int64_t>(i) * l + q) * 3 * d + head * dh;
            float max_score = -std::numeric_limits<float>::infinity();
            for (int key = 0; key < l; ++key) {
              const bool allowed = key == q || (key < q && !pad_p[i * k + key / c]);
              if (!allowed) {
                scores[static_cast<size_t>(key)] = -std::numeric_limits<float>::infinity();
                continue;
              }
              const float* kv = qkv.data() + (static_cast<int64_t>(i) * l + key) * 3 * d + d + head * dh;
              float dot = 0;
              for (int j = 0; j < dh; ++j) dot += qv[j] * kv[j];
              scores[static_cast<size_t>(key)] = dot * scale;
              max_score = std::max(max_score, scores[static_cast<size_t>(key)]);
            }
            float total = 0;
            for (int key = 0; key < l; ++key) {
              float& s = scores[static_cast<size_t>(key)];
              s = std::isinf(s) ? 0.0f : std::exp(s - max_score);
              total += s;
            }
            float* y = att.data() + (static_cast<int64_t>(i) * l + q) * d + head * dh;
            std::fill(y, y + dh, 0.0f);
            for (int key = 0; key < l; ++key) {
              const float wgt = scores[static_cast<size_t>(key)] / total;
              if (wgt == 0.0f) continue;
              const float* vv = qkv.data() + (static_cast<int64_t>(i) * l + key) * 3 * d + 2 * d + head * dh;
              for (int j = 0; j < dh; ++j) y[j] += wgt * vv[j];
            }
          }
        }
      }
      Apply(*block.proj, att.data(), d, rows, false, tmp.data(), d);
      for (size_t j = 0; j < tmp.size(); ++j) x[j] += tmp[j];
      LayerNorm(x, rows, d, block.ln2_w, block.ln2_b, h.data());
      Apply(*block.fc1, h.data(), d, rows, true, hidden.data(), ff);
      Apply(*block.fc2, hidden.data(), ff, rows, false, tmp.data(), d);
      for (size_t j = 0; j < tmp.size(); ++j) x[j] += tmp[j];
    }
  } else {
    std::vector<float> hidden(static_cast<size_t>(rows) * mlp1_->out);
    Apply(*mlp1_, x, d, rows, true, hidden.data(), mlp1_->out);
    Apply(*mlp2_, hidden.data(), mlp1_->out, rows, false, tmp.data(), d);
    for (size_t j = 0; j < tmp.size(); ++j) x[j] += tmp[j];
  }
  std::memcpy(h.data(), x, h.size() * sizeof(float));
  LayerNorm(h.data(), rows, d, lnf_w_, lnf_b_, x);
  return out;
}

torch::Tensor FastForward::Reward(const torch::Tensor& temporal, const torch::Tensor& z) const {
  return Head(*head1_, *head2_, temporal, z);
}

torch::Tensor FastForward::FailureLogit(const torch::Tensor& temporal, const torch::Tensor& z) const {
  TORCH_CHECK(fail1_ != nullptr, "this network has no failure head");
  return Head(*fail1_, *fail2_, temporal, z);
}

torch::Tensor FastForward::Head(const Linear& first, const Linear& second,
                                const torch::Tensor& temporal_in, const torch::Tensor& z_in) const {
  ForwardTeam::Scope team(at::get_num_threads());
  torch::Tensor temporal = Floats(temporal_in);  // (B, L, D)
  torch::Tensor z = Floats(z_in);                // (B, D)
  const int b = static_cast<int>(temporal.size(0));
  const int64_t flat = temporal.size(1) * temporal.size(2);
  const int64_t width = flat + z.size(1);
  std::vector<float> input(static_cast<size_t>(b * width));
  for (int i = 0; i < b; ++i) {
    std::memcpy(input.data() + i * width, temporal.data_ptr<float>() + i * flat, flat * sizeof(float));
    std::memcpy(input.data() + i * width + flat, z.data_ptr<float>() + i * z.size(1),
                z.size(1) * sizeof(float));
  }
  std::vector<float> hidden(static_cast<size_t>(b) * first.out);
  Apply(first, input.data(), width, b, true, hidden.data(), first.out);
  torch::Tensor out = torch::empty({b});
  Apply(second, hidden.data(), first.out, b, false, out.data_ptr<float>(), 1);
  return out;
}

}  // namespace reds
