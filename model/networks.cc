#include "model/internal/networks.h"

#include <ATen/autocast_mode.h>
#include <torch/script.h>

#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/clip_tokenizer.h"
#include "model/file_util.h"
#include "model/status_macros.h"

namespace reds {
namespace F = torch::nn::functional;

// ---------------------------------------------------------------------------
// Hashed text embeddings.

namespace {

uint64_t Fnv1a(const std::string& s) {
  uint64_t h = 1469598103934665603ULL;
  for (unsigned char c : s) {
    h ^= c;
    h *= 1099511628211ULL;
  }
  return h;
}

void AddFeature(const std::string& feature, float weight, std::vector<float>* out) {
  const uint64_t h = Fnv1a(feature);
  const size_t index = static_cast<size_t>(h % out->size());
  const float sign = (h >> 63) ? -1.0f : 1.0f;
  (*out)[index] += sign * weight;
}

std::vector<std::string> Words(const std::string& text) {
  std::vector<std::string> words;
  std::string current;
  for (unsigned char c : text) {
    if (c >= 0x80 || std::isalnum(c)) {  // UTF-8 bytes are word characters
      current.push_back(static_cast<char>(c >= 0x80 ? c : std::tolower(c)));
    } else if (!current.empty()) {
      words.push_back(current);
      current.clear();
    }
  }
  if (!current.empty()) words.push_back(current);
  return words;
}

}  // namespace

std::vector<float> HashTextEmbedding(const std::string& text, int dim) {
  std::vector<float> out(static_cast<size_t>(dim), 0.0f);
  const std::vector<std::string> words = Words(text);
  for (size_t i = 0; i < words.size(); ++i) {
    AddFeature("w:" + words[i], 1.0f, &out);
    if (i + 1 < words.size()) AddFeature("b:" + words[i] + "_" + words[i + 1], 1.0f, &out);
    const std::string padded = "^" + words[i] + "$";
    for (size_t j = 0; j + 3 <= padded.size(); ++j) {
      AddFeature("c:" + padded.substr(j, 3), 0.5f, &out);
    }
  }
  double norm = 0;
  for (float v : out) norm += static_cast<double>(v) * v;
  if (norm > 0) {
    const float inv = static_cast<float>(1.0 / std::sqrt(norm));
    for (float& v : out) v *= inv;
  }
  return out;
}

torch::Tensor HashTextEmbeddings(const std::vector<std::string>& texts, int dim) {
  torch::Tensor out = torch::zeros({static_cast<int64_t>(texts.size()), dim});
  for (size_t i = 0; i < texts.size(); ++i) {
    std::vector<float> e = HashTextEmbedding(texts[i], dim);
    std::memcpy(out[static_cast<int64_t>(i)].data_ptr<float>(), e.data(), e.size() * sizeof(float));
  }
  return out;
}

namespace {

class HashTextEncoder : public TextEncoder {
 public:
  explicit HashTextEncoder(int dim) : dim_(dim) {}
  torch::Tensor Embed(const std::vector<std::string>& texts) const override {
    return HashTextEmbeddings(texts, dim_);
  }
  int width() const override { return dim_; }

 private:
  int dim_;
};

class TorchScriptTextEncoder : public TextEncoder {
 public:
  TorchScriptTextEncoder(std::shared_ptr<torch::jit::Module> module, ClipTokenizer tokenizer)
      : module_(std::move(module)), tokenizer_(std::move(tokenizer)) {}

  torch::Tensor Embed(const std::vector<std::string>& texts) const override {
    const int64_t m = static_cast<int64_t>(texts.size());
    const int64_t context = ClipTokenizer::kClipContext;
    torch::Tensor ids = torch::zeros({m, context}, torch::kInt64);
    std::vector<int64_t> ends;
    for (int64_t i = 0; i < m; ++i) {
      const ClipTokenizer::Tokens t = tokenizer_.Tokenize(texts[static_cast<size_t>(i)]);
      std::memcpy(ids[i].data_ptr<int64_t>(), t.ids.data(), sizeof(int64_t) * context);
      ends.push_back(t.end_index);
    }
    torch::NoGradGuard no_grad;
    torch::Tensor y = module_->forward({ids}).toTensor().to(torch::kFloat32);
    TORCH_CHECK((y.dim() == 2 || (y.dim() == 3 && y.size(1) == context)) && y.size(0) == m,
                "text encoder output must be (m, W) or (m, 77, W), got ", y.sizes());
    if (y.dim() == 3) {
      torch::Tensor at = torch::tensor(ends, torch::kInt64).view({m, 1, 1}).expand({m, 1, y.size(2)});
      y = y.gather(1, at).squeeze(1);
    }
    return y.detach().contiguous();
  }
  int width() const override { return width_; }
  void set_width(int w) { width_ = w; }

 private:
  std::shared_ptr<torch::jit::Module> module_;
  ClipTokenizer tokenizer_;
  int width_ = 0;
};

}  // namespace

std::shared_ptr<const TextEncoder> MakeHashTextEncoder(int dim) {
  return std::make_shared<HashTextEncoder>(dim);
}

absl::StatusOr<std::shared_ptr<const TextEncoder>> LoadTorchScriptTextEncoder(
    const std::string& path, const std::string& vocab_path) {
  absl::StatusOr<ClipTokenizer> tokenizer = ClipTokenizer::Load(vocab_path);
  if (!tokenizer.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("cannot load the text encoder's vocabulary ",
                                                   vocab_path, ": ", tokenizer.status().message()));
  }
  try {
    auto module = std::make_shared<torch::jit::Module>(torch::jit::load(path));
    module->eval();
    for (const auto& p : module->parameters()) p.set_requires_grad(false);
    auto encoder = std::make_shared<TorchScriptTextEncoder>(std::move(module), std::move(*tokenizer));
    const torch::Tensor probe = encoder->Embed({"a robot arm."});
    encoder->set_width(static_cast<int>(probe.size(1)));
    return std::shared_ptr<const TextEncoder>(std::move(encoder));
  } catch (const c10::Error& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("cannot load TorchScript text encoder ", path, ": ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("cannot load TorchScript text encoder ", path, ": ", e.what()));
  }
}

// ---------------------------------------------------------------------------
// Autocast.

CpuAutocast::CpuAutocast(bool enabled, at::ScalarType dtype)
    : enabled_(enabled),
      was_enabled_(at::autocast::is_cpu_enabled()),
      was_dtype_(at::autocast::get_autocast_cpu_dtype()) {
  at::autocast::set_cpu_enabled(enabled);
  if (!enabled) return;
  at::autocast::set_autocast_cpu_dtype(dtype);
  at::autocast::increment_nesting();
}

CpuAutocast::~CpuAutocast() {
  if (enabled_ && at::autocast::decrement_nesting() == 0) at::autocast::clear_cache();
  at::autocast::set_cpu_enabled(was_enabled_);
  at::autocast::set_autocast_cpu_dtype(was_dtype_);
}

// ---------------------------------------------------------------------------
// Encoders.

ConvEncoderImpl::ConvEncoderImpl(int frame_size, const std::vector<int>& channels) {
  net_ = torch::nn::Sequential();
  int in = 3;
  int size = frame_size;
  for (int c : channels) {
    net_->push_back(torch::nn::Conv2d(torch::nn::Conv2dOptions(in, c, 3).stride(2).padding(1)));
    net_->push_back(torch::nn::ReLU());
    in = c;
    size = (size + 1) / 2;
  }
  width_ = in * size * size;
  register_module("net", net_);
}

torch::Tensor ConvEncoderImpl::forward(const torch::Tensor& frames) {
  // (N, 3, S, S) -> (N, 1, C * s * s). Channels-last activations take
  // oneDNN's fast convolution path on CPU (measured ~1.5-2x here).
  torch::Tensor y = net_->forward((frames - 0.5).contiguous(torch::MemoryFormat::ChannelsLast));
  return y.flatten(1).unsqueeze(1);
}

absl::StatusOr<std::shared_ptr<TorchScriptEncoderImpl>> TorchScriptEncoderImpl::Load(
    const std::string& path, int input_size, const std::string& norm) {
  std::shared_ptr<TorchScriptEncoderImpl> encoder(new TorchScriptEncoderImpl());
  encoder->input_size_ = input_size;
  encoder->clip_norm_ = norm == "clip";
  try {
    encoder->module_ = std::make_shared<torch::jit::Module>(torch::jit::load(path));
    encoder->module_->eval();
    for (const auto& p : encoder->module_->parameters()) p.set_requires_grad(false);
  } catch (const c10::Error& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("cannot load TorchScript encoder: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat("cannot load TorchScript encoder: ", e.what()));
  }
  // One probe frame of the configured size: the output's shape, and a clear
  // error for an input size the tower does not take.
  const std::string probe_failed =
      absl::StrCat("TorchScript encoder ", std::filesystem::path(path).filename().string(),
                   " does not run on a (1, 3, ", input_size, ", ", input_size,
                   ") frame (encoder_input_size ", input_size, "): ");
  try {
    torch::NoGradGuard no_grad;
    torch::Tensor probe = encoder->forward(torch::zeros({1, 3, input_size, input_size}));
    encoder->tokens_ = static_cast<int>(probe.size(1));
    encoder->width_ = static_cast<int>(probe.size(2));
  } catch (const c10::Error& e) {
    return absl::InvalidArgumentError(absl::StrCat(probe_failed, e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(probe_failed, e.what()));
  }
  return encoder;
}

namespace {
std::atomic<int64_t> g_torchscript_frames{0};
}  // namespace

int64_t TorchScriptEncoderImpl::FramesEncodedForTesting() { return g_torchscript_frames.load(); }

torch::Tensor TorchScriptEncoderImpl::forward(const torch::Tensor& frames) {
  g_torchscript_frames += frames.size(0);
  torch::NoGradGuard no_grad;
  torch::Tensor x = frames;
  if (x.size(2) != input_size_ || x.size(3) != input_size_) {
    x = F::interpolate(x, F::InterpolateFuncOptions()
                              .size(std::vector<int64_t>{input_size_, input_size_})
                              .mode(torch::kBicubic)
                              .align_corners(false))
            .clamp(0, 1);
  }
  if (clip_norm_) {
    const torch::Tensor mean = torch::tensor({0.48145466f, 0.4578275f, 0.40821073f}).view({1, 3, 1, 1});
    const torch::Tensor std = torch::tensor({0.26862954f, 0.26130258f, 0.27577711f}).view({1, 3, 1, 1});
    x = (x - mean) / std;
  }
  torch::Tensor y = module_->forward({x}).toTensor();
  if (y.dim() == 2) y = y.unsqueeze(1);
  // c10::Error, like every other LibTorch failure (callers catch
  // std::exception too: the TorchScript interpreter throws std::runtime_error).
  TORCH_CHECK(y.dim() == 3, "encoder output must be (N, D) or (N, T, D), got ", y.dim(),
              " dimensions");
  return y.to(torch::kFloat32).detach();
}

// ---------------------------------------------------------------------------
// Positions.

torch::Tensor SinCos1D(int length, int dim) {
  // (length, dim): [sin(p * w_k), cos(p * w_k)], w_k = 10000^(-k / (dim/2)).
  torch::Tensor pos = torch::arange(length, torch::kFloat32).unsqueeze(1);       // (L, 1)
  torch::Tensor k = torch::arange(dim / 2, torch::kFloat32).unsqueeze(0);        // (1, dim/2)
  torch::Tensor w = torch::pow(10000.0, -k / static_cast<double>(dim / 2));
  torch::Tensor angles = pos * w;                                                 // (L, dim/2)
  return torch::cat({torch::sin(angles), torch::cos(angles)}, 1);
}

torch::Tensor SinCos2D(int grid, int dim) {
  // (grid*grid, dim): half of the channels encode the row, half the column.
  torch::Tensor row = SinCos1D(grid, dim / 2);                                    // (g, dim/2)
  torch::Tensor rows = row.repeat_interleave(grid, 0);                            // (g*g, dim/2)
  torch::Tensor cols = row.repeat({grid, 1});                                     // (g*g, dim/2)
  torch::Tensor out = torch::cat({rows, cols}, 1);
  if (out.size(1) < dim) out = F::pad(out, F::PadFuncOptions({0, dim - out.size(1)}));
  return out;
}

// ---------------------------------------------------------------------------
// Transformer block.

CausalBlockImpl::CausalBlockImpl(int dim, int heads, int ff_mult, double dropout) : heads_(heads) {
  ln1_ = register_module("ln1", torch::nn::LayerNorm(torch::nn::LayerNormOptions({dim})));
  ln2_ = register_module("ln2", torch::nn::LayerNorm(torch::nn::LayerNormOptions({dim})));
  qkv_ = register_module("qkv", torch::nn::Linear(dim, 3 * dim));
  proj_ = register_module("proj", torch::nn::Linear(dim, dim));
  fc1_ = register_module("fc1", torch::nn::Linear(dim, ff_mult * dim));
  fc2_ = register_module("fc2", torch::nn::Linear(ff_mult * dim, dim));
  drop_ = register_module("drop", torch::nn::Dropout(dropout));
}

torch::Tensor CausalBlockImpl::forward(const torch::Tensor& x, const torch::Tensor& allowed) {
  const int64_t b = x.size(0), l = x.size(1), d = x.size(2), dh = d / heads_;
  std::vector<torch::Tensor> qkv = qkv_->forward(ln1_->forward(x)).chunk(3, 2);   // 3 x (B, L, D)
  auto split = [&](const torch::Tensor& t) {
    return t.view({b, l, heads_, dh}).transpose(1, 2);                            // (B, H, L, dh)
  };
  torch::Tensor q = split(qkv[0]), k = split(qkv[1]), v = split(qkv[2]);
  torch::Tensor att = torch::matmul(q, k.transpose(2, 3)) / std::sqrt(static_cast<double>(dh));
  att = att.masked_fill(allowed.unsqueeze(1).logical_not(), -std::numeric_limits<float>::infinity());
  att = torch::softmax(att, -1);                                                  // (B, H, L, L)
  torch::Tensor y = torch::matmul(att, v).transpose(1, 2).reshape({b, l, d});
  torch::Tensor h = x + drop_->forward(proj_->forward(y));
  torch::Tensor ff = fc2_->forward(torch::relu(fc1_->forward(ln2_->forward(h))));
  return h + drop_->forward(ff);
}

// ---------------------------------------------------------------------------
// RedsNet.

RedsNetImpl::RedsNetImpl(const ArchitectureOptions& options,
                         std::shared_ptr<FrameEncoderImpl> encoder,
                         std::shared_ptr<const TextEncoder> text)
    : options_(options),
      encoder_(std::move(encoder)),
      text_(text != nullptr ? std::move(text) : MakeHashTextEncoder(options.text_dim)) {
  options_.text_dim = text_->width();
  const int d = options_.embed_dim;
  const int c = static_cast<int>(options_.cameras.size());
  const int k = options_.window;
  register_module("encoder", encoder_);
  int in = encoder_->width();
  if (encoder_->tokens() > 1 && options_.encoder_pooling == "tokens") {
    const int patches = encoder_->tokens() - 1;
    const int grid = static_cast<int>(std::lround(std::sqrt(static_cast<double>(patches))));
    if (grid * grid == patches) {
      patch_pos_ = register_buffer("patch_pos", SinCos2D(grid, encoder_->width()));
    }
    in = encoder_->tokens() * encoder_->width();
  }
  project_ = register_module("project", torch::nn::Linear(in, d));
  camera_emb_ = register_parameter("camera_emb", torch::randn({c, d}) * 0.02);
  time_pos_ = register_buffer("time_pos", SinCos1D(k, d));
  blocks_ = register_module("blocks", torch::nn::ModuleList());
  if (options_.use_transformer) {
    for (int i = 0; i < options_.layers; ++i) {
      blocks_->push_back(CausalBlock(d, options_.heads, options_.ff_mult, options_.dropout));
    }
  } else {
    frame_mlp_ = register_module(
        "frame_mlp", torch::nn::Sequential(torch::nn::Linear(d, options_.ff_mult * d),
                                           torch::nn::ReLU(),
                                           torch::nn::Linear(options_.ff_mult * d, d)));
  }
  ln_f_ = register_module("ln_f", torch::nn::LayerNorm(torch::nn::LayerNormOptions({d})));
  if (options_.text_dim != d) {
    text_proj_ = register_module("text_proj", torch::nn::Linear(options_.text_dim, d));
  }
  adapter_w_ = register_parameter("adapter_w", torch::full({}, options_.adapter_init));
  adapter_mlp_ = register_module(
      "adapter_mlp",
      torch::nn::Sequential(torch::nn::Linear(options_.text_dim, options_.adapter_hidden),
                            torch::nn::ReLU(), torch::nn::Linear(options_.adapter_hidden, d)));
  // The reward head (and the failure head, of the same shape): a 2-layer MLP
  // on concat(the window's outputs flattened, z) -> one scalar.
  auto two_layer_head = [&] {
    return torch::nn::Sequential(torch::nn::Linear(k * c * d + d, options_.head_hidden),
                                 torch::nn::ReLU(), torch::nn::Linear(options_.head_hidden, 1));
  };
  head_ = register_module("head", two_layer_head());
  if (options_.failure_head) failure_head_ = register_module("failure_head", two_layer_head());
}

torch::Tensor RedsNetImpl::EncodeFrames(const torch::Tensor& frames) {
  return project_->forward(EncoderFeatures(frames));
}

torch::Tensor RedsNetImpl::EncoderFeatures(const torch::Tensor& frames) {
  if (feature_cache_ != nullptr && encoder_->frozen()) {
    return feature_cache_->Features(
        frames, [this](const torch::Tensor& x) { return ComputeEncoderFeatures(x); });
  }
  return ComputeEncoderFeatures(frames);
}

torch::Tensor RedsNetImpl::ComputeEncoderFeatures(const torch::Tensor& frames) {
  torch::Tensor tokens;  // (N, T, W)
  if (encoder_->frozen()) {
    torch::NoGradGuard no_grad;
    // A frozen tower runs in fp32 even inside a bf16 training step
    // (TrainOptions::train_precision): its features are cached and shared.
    CpuAutocast fp32(/*enabled=*/false);
    tokens = encoder_->forward(frames).detach();
  } else {
    tokens = encoder_->forward(frames);
  }
  torch::Tensor flat;  // (N, in)
  if (tokens.size(1) == 1) {
    flat = tokens.squeeze(1);
  } else if (options_.encoder_pooling == "cls") {
    flat = tokens.select(1, 0);
  } else if (options_.encoder_pooling == "mean") {
    flat = tokens.mean(1);
  } else {
    if (patch_pos_.defined()) {
      torch::Tensor cls = tokens.narrow(1, 0, 1);
      torch::Tensor patches = tokens.narrow(1, 1, tokens.size(1) - 1) + patch_pos_;
      tokens = torch::cat({cls, patches}, 1);
    }
    flat = tokens.flatten(1);
  }
  return flat;
}

torch::Tensor RedsNetImpl::Temporal(const torch::Tensor& tokens, const torch::Tensor& pad) {
  const int64_t b = tokens.size(0), k = tokens.size(1), c = tokens.size(2), d = tokens.size(3);
  // Camera tokens and time positions (the cameras of one step share a time).
  torch::Tensor x = tokens + camera_emb_.view({1, 1, c, d}) + time_pos_.narrow(0, 0, k).view({1, k, 1, d});
  x = x.reshape({b, k * c, d});                                                   // (B, L, D)
  const int64_t l = k * c;
  if (options_.use_transformer) {
    torch::Tensor pad_pos = pad.repeat_interleave(c, 1);                          // (B, L)
    torch::Tensor causal = torch::ones({l, l}, torch::kBool).tril();              // (L, L)
    torch::Tensor eye = torch::eye(l, torch::kBool);
    // Query i may attend key j <= i unless j is padding (itself always).
    torch::Tensor allowed = causal.unsqueeze(0).logical_and(pad_pos.unsqueeze(1).logical_not())
                                .logical_or(eye.unsqueeze(0));                   // (B, L, L)
    for (const auto& block : *blocks_) {
      x = block->as<CausalBlock>()->forward(x, allowed);
    }
  } else {
    x = x + frame_mlp_->forward(x);
  }
  return ln_f_->forward(x);
}

torch::Tensor RedsNetImpl::SubtaskEmbeddings(const torch::Tensor& text) {
  if (!options_.use_subtask_embedding) {
    return torch::zeros({text.size(0), options_.embed_dim});
  }
  torch::Tensor a = torch::sigmoid(adapter_w_);
  torch::Tensor e = text_proj_ ? text_proj_->forward(text) : text;
  return a * e + (1 - a) * adapter_mlp_->forward(text);
}

torch::Tensor RedsNetImpl::TextFeatures(const std::vector<std::string>& instructions) const {
  return text_->Embed(instructions);
}

torch::Tensor RedsNetImpl::Reward(const torch::Tensor& temporal, const torch::Tensor& z) {
  torch::Tensor input = torch::cat({temporal.flatten(1), z}, 1);
  return head_->forward(input).squeeze(1);
}

torch::Tensor RedsNetImpl::FailureLogit(const torch::Tensor& temporal, const torch::Tensor& z) {
  TORCH_CHECK(failure_head_, "this network has no failure head");
  return failure_head_->forward(torch::cat({temporal.flatten(1), z}, 1)).squeeze(1);
}

torch::Tensor RedsNetImpl::Similarity(const torch::Tensor& v, const torch::Tensor& z) {
  torch::Tensor vn = F::normalize(v, F::NormalizeFuncOptions().dim(1).eps(1e-8));
  torch::Tensor zn = F::normalize(z, F::NormalizeFuncOptions().dim(1).eps(1e-8));
  return (torch::matmul(vn, zn.t()) + 1) / 2;
}

std::vector<torch::Tensor> RedsNetImpl::TrainableParameters() {
  std::vector<torch::Tensor> out;
  for (auto& p : parameters(/*recurse=*/true)) {
    if (p.requires_grad()) out.push_back(p);
  }
  return out;
}

absl::StatusOr<RedsNet> BuildRedsNet(const ArchitectureOptions& options,
                                     const std::string& encoder_path_override) {
  absl::Status status = Validate(options);
  if (!status.ok()) return status;
  std::shared_ptr<FrameEncoderImpl> encoder;
  if (options.encoder == "conv") {
    encoder = std::make_shared<ConvEncoderImpl>(options.frame_size, options.conv_channels);
  } else {
    const std::string& path =
        encoder_path_override.empty() ? options.encoder_path : encoder_path_override;
    auto loaded = TorchScriptEncoderImpl::Load(path, options.encoder_input_size,
                                               options.encoder_normalisation);
    if (!loaded.ok()) return loaded.status();
    encoder = *loaded;
  }
  std::shared_ptr<const TextEncoder> text;
  if (options.text_encoder == "torchscript") {
    ASSIGN_OR_RETURN(text, LoadTorchScriptTextEncoder(options.text_encoder_path, options.text_vocab_path));
  }
  try {
    return RedsNet(options, encoder, text);
  } catch (const c10::Error& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("cannot build the network: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat("cannot build the network: ", e.what()));
  }
}

ArchitectureOptions WithFilesIn(ArchitectureOptions options, const std::string& dir) {
  for (std::string* path : {&options.encoder_path, &options.text_encoder_path, &options.text_vocab_path}) {
    if (!path->empty() && std::filesystem::path(*path).is_relative()) {
      *path = (std::filesystem::path(dir) / *path).string();
    }
  }
  return options;
}

torch::Tensor FramesToTensor(const std::vector<cv::Mat>& frames) {
  CHECK(!frames.empty());
  const int64_t n = static_cast<int64_t>(frames.size());
  const int64_t h = frames[0].rows, w = frames[0].cols;
  torch::Tensor bytes = torch::empty({n, h, w, 3}, torch::kUInt8);
  const size_t frame_bytes = static_cast<size_t>(h * w * 3);
  uint8_t* dst = bytes.data_ptr<uint8_t>();
  for (int64_t i = 0; i < n; ++i) {
    const cv::Mat& m = frames[static_cast<size_t>(i)];
    CHECK(m.type() == CV_8UC3 && m.rows == h && m.cols == w);
    if (m.isContinuous()) {
      std::memcpy(dst + i * frame_bytes, m.data, frame_bytes);
    } else {
      for (int r = 0; r < m.rows; ++r) {
        std::memcpy(dst + i * frame_bytes + r * w * 3, m.ptr(r), static_cast<size_t>(w * 3));
      }
    }
  }
  // (N, 3, H, W) as a view of the (N, H, W, 3) bytes: channels-last memory,
  // the layout the convolutions run in, so no copy turns it around.
  return bytes.permute({0, 3, 1, 2}).to(torch::kFloat32).div_(255.0f);
}

absl::Status SaveWeights(RedsNet& net, const std::string& path) {
  // Serialised in memory, then written with WriteFileAtomic: a full disk is
  // RESOURCE_EXHAUSTED naming the file (LibTorch's own writer says only
  // "file write failed"), and the bytes are fsynced before the commit.
  std::ostringstream bytes;
  try {
    torch::serialize::OutputArchive archive;
    net->save(archive);
    archive.save_to(bytes);
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("cannot save weights: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("cannot save weights: ", e.what()));
  }
  return WriteFileAtomic(path, bytes.str());
}

absl::Status LoadWeights(RedsNet& net, const std::string& path) {
  // Module::load replaces tensors with whatever the file holds, so a file of
  // another architecture would "load": compare every shape afterwards.
  std::vector<std::pair<std::string, std::vector<int64_t>>> expected;
  for (const auto& p : net->named_parameters()) expected.emplace_back(p.key(), p.value().sizes().vec());
  for (const auto& b : net->named_buffers()) expected.emplace_back(b.key(), b.value().sizes().vec());
  try {
    torch::serialize::InputArchive archive;
    archive.load_from(path);
    net->load(archive);
    size_t i = 0;
    for (const auto& p : net->named_parameters()) {
      if (p.value().sizes().vec() != expected[i++].second) {
        return absl::DataLossError(absl::StrCat("model weights do not fit the architecture (", p.key(), ")"));
      }
    }
    for (const auto& b : net->named_buffers()) {
      if (b.value().sizes().vec() != expected[i++].second) {
        return absl::DataLossError(absl::StrCat("model weights do not fit the architecture (", b.key(), ")"));
      }
    }
  } catch (const c10::Error& e) {
    return absl::DataLossError(
        absl::StrCat("cannot read model weights: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::DataLossError(absl::StrCat("cannot read model weights: ", e.what()));
  }
  return absl::OkStatus();
}

}  // namespace reds
