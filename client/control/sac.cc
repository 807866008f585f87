// Soft Actor-Critic on LibTorch (see sac.h). The only translation unit of
// client/control that includes torch.
//
// One Update, as in Haarnoja et al. 2018 (Algorithm 1, with the automatic
// temperature of Section 5), batch B, state S, action A:
//   a' ~ pi(.|s'), y = r + gamma (1 - d) (min_j Qt_j(s', a') - alpha log pi(a'|s'))
//   critic loss   = sum_j mean (Q_j(s, a) - y)^2
//   actor loss    = mean (alpha log pi(a~|s) - min_j Q_j(s, a~)),  a~ ~ pi(.|s)
//   alpha loss    = -mean log alpha (log pi(a~|s) + target_entropy)
//   Qt <- tau Q + (1 - tau) Qt
// The actor outputs mean and log std of a Gaussian over u; a = tanh(u), and
// log pi(a|s) = log N(u) - sum log(1 - tanh(u)^2), the last term computed as
// 2 (log 2 - u - softplus(-2u)) for stability.
#include "client/control/sac.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <sstream>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "glog/logging.h"
#include "model/file_util.h"
#include "model/status_macros.h"
#include "nlohmann/json.hpp"

namespace reds::control {
namespace fs = std::filesystem;

namespace {

constexpr char kAgentTensors[] = "sac.pt";
constexpr char kAgentJson[] = "sac.json";
constexpr char kReplayFile[] = "replay.bin";
constexpr int kFormat = 1;
constexpr char kReplayMagic[8] = {'R', 'E', 'D', 'S', 'R', 'B', '1', '\n'};
constexpr double kNormClip = 10.0;
constexpr double kNormEps = 1e-8;

absl::Status CheckVector(absl::Span<const double> v, int dim, const char* what) {
  if (static_cast<int>(v.size()) != dim) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, " has ", v.size(), " values, expected ", dim));
  }
  for (double x : v) {
    if (!std::isfinite(x)) return absl::InvalidArgumentError(absl::StrCat(what, " is not finite"));
  }
  return absl::OkStatus();
}

torch::nn::Sequential Mlp(int in, const std::vector<int>& hidden, int out) {
  torch::nn::Sequential net;
  int width = in;
  for (int h : hidden) {
    net->push_back(torch::nn::Linear(width, h));
    net->push_back(torch::nn::ReLU());
    width = h;
  }
  net->push_back(torch::nn::Linear(width, out));
  return net;
}

struct ActorImpl : torch::nn::Module {
  ActorImpl(int state_dim, int action_dim, const std::vector<int>& hidden, double log_std_min,
            double log_std_max)
      : action_dim(action_dim), log_std_min(log_std_min), log_std_max(log_std_max) {
    net = register_module("net", Mlp(state_dim, hidden, 2 * action_dim));
  }
  // (B, S) -> mean (B, A), log_std (B, A) in [log_std_min, log_std_max].
  std::pair<torch::Tensor, torch::Tensor> Forward(const torch::Tensor& s) {
    torch::Tensor out = net->forward(s);
    torch::Tensor mean = out.narrow(1, 0, action_dim);
    torch::Tensor log_std = torch::tanh(out.narrow(1, action_dim, action_dim));
    log_std = log_std_min + 0.5 * (log_std_max - log_std_min) * (log_std + 1.0);
    return {mean, log_std};
  }
  // (B, S) -> action (B, A) in (-1, 1), log pi (B, 1).
  std::pair<torch::Tensor, torch::Tensor> Sample(const torch::Tensor& s, at::Generator& gen) {
    auto [mean, log_std] = Forward(s);
    torch::Tensor std = log_std.exp();
    torch::Tensor eps = torch::randn(mean.sizes(), gen, mean.options());
    torch::Tensor u = mean + std * eps;
    torch::Tensor log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * std::log(2.0 * M_PI)).sum(1, true);
    torch::Tensor squash =
        (2.0 * (std::log(2.0) - u - torch::nn::functional::softplus(-2.0 * u))).sum(1, true);
    return {torch::tanh(u), log_prob - squash};
  }
  int action_dim;
  double log_std_min, log_std_max;
  torch::nn::Sequential net{nullptr};
};
TORCH_MODULE(Actor);

struct TwinCriticImpl : torch::nn::Module {
  TwinCriticImpl(int state_dim, int action_dim, const std::vector<int>& hidden) {
    q1 = register_module("q1", Mlp(state_dim + action_dim, hidden, 1));
    q2 = register_module("q2", Mlp(state_dim + action_dim, hidden, 1));
  }
  // (B, S), (B, A) -> Q1 (B, 1), Q2 (B, 1).
  std::pair<torch::Tensor, torch::Tensor> Forward(const torch::Tensor& s, const torch::Tensor& a) {
    torch::Tensor x = torch::cat({s, a}, 1);
    return {q1->forward(x), q2->forward(x)};
  }
  torch::nn::Sequential q1{nullptr}, q2{nullptr};
};
TORCH_MODULE(TwinCritic);

// Parameters that need no gradient for the scope's lifetime.
class FrozenParameters {
 public:
  explicit FrozenParameters(std::vector<torch::Tensor> parameters)
      : parameters_(std::move(parameters)) {
    for (torch::Tensor& p : parameters_) p.requires_grad_(false);
  }
  ~FrozenParameters() {
    for (torch::Tensor& p : parameters_) p.requires_grad_(true);
  }
  FrozenParameters(const FrozenParameters&) = delete;
  FrozenParameters& operator=(const FrozenParameters&) = delete;

 private:
  std::vector<torch::Tensor> parameters_;
};

// (rows x cols) floats -> a tensor owning a copy.
torch::Tensor FromRows(const float* data, int64_t rows, int64_t cols) {
  return torch::from_blob(const_cast<float*>(data), {rows, cols}, torch::kFloat32).clone();
}

torch::Tensor FromSpan(absl::Span<const double> v) {
  std::vector<float> f(v.begin(), v.end());
  return FromRows(f.data(), 1, static_cast<int64_t>(f.size()));
}

std::string SerializeArchive(const std::function<void(torch::serialize::OutputArchive&)>& fill) {
  torch::serialize::OutputArchive archive;
  fill(archive);
  std::ostringstream out;
  archive.save_to(out);
  return out.str();
}

template <typename T>
void AppendPod(std::string* out, const T& v) {
  out->append(reinterpret_cast<const char*>(&v), sizeof(T));
}
template <typename T>
bool ReadPod(const std::string& in, size_t* pos, T* v) {
  if (*pos + sizeof(T) > in.size()) return false;
  std::memcpy(v, in.data() + *pos, sizeof(T));
  *pos += sizeof(T);
  return true;
}
void AppendFloats(std::string* out, const std::vector<float>& v) {
  out->append(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(float));
}
bool ReadFloats(const std::string& in, size_t* pos, size_t n, std::vector<float>* v) {
  if (n > (in.size() - *pos) / sizeof(float)) return false;
  v->resize(n);
  std::memcpy(v->data(), in.data() + *pos, n * sizeof(float));
  *pos += n * sizeof(float);
  return true;
}

}  // namespace

// ---------------------------------------------------------------------------
// ReplayBuffer

ReplayBuffer::ReplayBuffer(int64_t capacity, int state_dim, int action_dim)
    : capacity_(std::max<int64_t>(capacity, 1)), state_dim_(state_dim), action_dim_(action_dim) {}

absl::Status ReplayBuffer::Add(absl::Span<const double> state, absl::Span<const double> action,
                               double reward, absl::Span<const double> next_state, bool terminal) {
  RETURN_IF_ERROR(CheckVector(state, state_dim_, "the state"));
  RETURN_IF_ERROR(CheckVector(action, action_dim_, "the action"));
  RETURN_IF_ERROR(CheckVector(next_state, state_dim_, "the next state"));
  if (!std::isfinite(reward)) return absl::InvalidArgumentError("the reward is not finite");
  if (size_ < capacity_) {  // growing: append
    states_.insert(states_.end(), state.begin(), state.end());
    actions_.insert(actions_.end(), action.begin(), action.end());
    rewards_.push_back(static_cast<float>(reward));
    next_states_.insert(next_states_.end(), next_state.begin(), next_state.end());
    terminals_.push_back(terminal ? 1.0f : 0.0f);
    ++size_;
  } else {  // full: overwrite the oldest
    std::copy(state.begin(), state.end(), states_.begin() + next_ * state_dim_);
    std::copy(action.begin(), action.end(), actions_.begin() + next_ * action_dim_);
    rewards_[next_] = static_cast<float>(reward);
    std::copy(next_state.begin(), next_state.end(), next_states_.begin() + next_ * state_dim_);
    terminals_[next_] = terminal ? 1.0f : 0.0f;
  }
  next_ = (next_ + 1) % capacity_;
  ++total_added_;
  return absl::OkStatus();
}

Transition ReplayBuffer::Get(int64_t i) const {
  CHECK(i >= 0 && i < size_) << "transition " << i << " of " << size_;
  const int64_t slot = size_ < capacity_ ? i : (next_ + i) % capacity_;
  Transition t;
  t.state.assign(states_.begin() + slot * state_dim_, states_.begin() + (slot + 1) * state_dim_);
  t.action.assign(actions_.begin() + slot * action_dim_,
                  actions_.begin() + (slot + 1) * action_dim_);
  t.reward = rewards_[slot];
  t.next_state.assign(next_states_.begin() + slot * state_dim_,
                      next_states_.begin() + (slot + 1) * state_dim_);
  t.terminal = terminals_[slot] != 0.0f;
  return t;
}

void ReplayBuffer::Gather(const std::vector<int64_t>& slots, float* states, float* actions,
                          float* rewards, float* next_states, float* terminals) const {
  for (size_t row = 0; row < slots.size(); ++row) {
    const int64_t slot = slots[row];
    CHECK(slot >= 0 && slot < size_) << "slot " << slot << " of " << size_;
    std::memcpy(states + row * state_dim_, states_.data() + slot * state_dim_,
                sizeof(float) * state_dim_);
    std::memcpy(actions + row * action_dim_, actions_.data() + slot * action_dim_,
                sizeof(float) * action_dim_);
    rewards[row] = rewards_[slot];
    std::memcpy(next_states + row * state_dim_, next_states_.data() + slot * state_dim_,
                sizeof(float) * state_dim_);
    terminals[row] = terminals_[slot];
  }
}

std::string ReplayBuffer::Serialize() const {
  std::string out(kReplayMagic, sizeof(kReplayMagic));
  AppendPod(&out, capacity_);
  AppendPod(&out, static_cast<int32_t>(state_dim_));
  AppendPod(&out, static_cast<int32_t>(action_dim_));
  AppendPod(&out, size_);
  AppendPod(&out, next_);
  AppendPod(&out, total_added_);
  AppendFloats(&out, states_);
  AppendFloats(&out, actions_);
  AppendFloats(&out, rewards_);
  AppendFloats(&out, next_states_);
  AppendFloats(&out, terminals_);
  return out;
}

absl::Status ReplayBuffer::Deserialize(const std::string& bytes) {
  if (bytes.size() < sizeof(kReplayMagic) ||
      std::memcmp(bytes.data(), kReplayMagic, sizeof(kReplayMagic)) != 0) {
    return absl::DataLossError("not a replay buffer image");
  }
  size_t pos = sizeof(kReplayMagic);
  int64_t capacity = 0, size = 0, next = 0, total = 0;
  int32_t state_dim = 0, action_dim = 0;
  if (!ReadPod(bytes, &pos, &capacity) || !ReadPod(bytes, &pos, &state_dim) ||
      !ReadPod(bytes, &pos, &action_dim) || !ReadPod(bytes, &pos, &size) ||
      !ReadPod(bytes, &pos, &next) || !ReadPod(bytes, &pos, &total)) {
    return absl::DataLossError("truncated replay buffer image");
  }
  if (state_dim != state_dim_ || action_dim != action_dim_) {
    return absl::FailedPreconditionError(absl::StrCat(
        "the replay buffer image holds states of ", state_dim, " and actions of ", action_dim,
        " values, this buffer ", state_dim_, " and ", action_dim_));
  }
  if (capacity < 1 || size < 0 || size > capacity || next < 0 || next >= capacity ||
      total < size) {
    return absl::DataLossError("inconsistent replay buffer image");
  }
  ReplayBuffer image(capacity, state_dim, action_dim);
  image.size_ = size;
  image.next_ = next;
  image.total_added_ = total;
  if (!ReadFloats(bytes, &pos, size * state_dim, &image.states_) ||
      !ReadFloats(bytes, &pos, size * action_dim, &image.actions_) ||
      !ReadFloats(bytes, &pos, size, &image.rewards_) ||
      !ReadFloats(bytes, &pos, size * state_dim, &image.next_states_) ||
      !ReadFloats(bytes, &pos, size, &image.terminals_) || pos != bytes.size()) {
    return absl::DataLossError("truncated replay buffer image");
  }
  if (capacity == capacity_) {
    *this = std::move(image);
    return absl::OkStatus();
  }
  if (size > capacity_) {
    return absl::FailedPreconditionError(absl::StrCat("the replay buffer image holds ", size,
                                                      " transitions, more than the capacity ",
                                                      capacity_));
  }
  // Another capacity: re-add oldest first.
  ReplayBuffer out(capacity_, state_dim_, action_dim_);
  for (int64_t i = 0; i < size; ++i) {
    const Transition t = image.Get(i);
    std::vector<double> s(t.state.begin(), t.state.end()), a(t.action.begin(), t.action.end()),
        s2(t.next_state.begin(), t.next_state.end());
    RETURN_IF_ERROR(out.Add(s, a, t.reward, s2, t.terminal));
  }
  out.total_added_ = total;
  *this = std::move(out);
  return absl::OkStatus();
}

// ---------------------------------------------------------------------------
// Options

absl::Status ValidateSacOptions(const SacOptions& o) {
  auto bad = [](const std::string& what) { return absl::InvalidArgumentError(what); };
  if (o.state_dim <= 0) return bad(absl::StrCat("state_dim must be > 0, got ", o.state_dim));
  if (o.action_dim <= 0) return bad(absl::StrCat("action_dim must be > 0, got ", o.action_dim));
  for (const auto* hidden : {&o.actor_hidden, &o.critic_hidden}) {
    for (int h : *hidden) {
      if (h <= 0) return bad(absl::StrCat("hidden layer widths must be > 0, got ", h));
    }
  }
  for (auto [value, name] : {std::pair{o.actor_lr, "actor_lr"}, std::pair{o.critic_lr, "critic_lr"},
                             std::pair{o.alpha_lr, "alpha_lr"},
                             std::pair{o.initial_alpha, "initial_alpha"}}) {
    if (!(value > 0) || !std::isfinite(value)) {
      return bad(absl::StrCat(name, " must be > 0, got ", value));
    }
  }
  if (!(o.gamma >= 0 && o.gamma < 1)) return bad(absl::StrCat("gamma must be in [0, 1), got ", o.gamma));
  if (!(o.tau > 0 && o.tau <= 1)) return bad(absl::StrCat("tau must be in (0, 1], got ", o.tau));
  if (o.batch_size <= 0) return bad(absl::StrCat("batch_size must be > 0, got ", o.batch_size));
  if (o.replay_capacity < o.batch_size) {
    return bad(absl::StrCat("replay_capacity (", o.replay_capacity, ") must be >= batch_size (",
                            o.batch_size, ")"));
  }
  if (std::isinf(o.target_entropy)) return bad("target_entropy must be finite (or NaN: -action_dim)");
  if (o.torch_threads < 0) return bad(absl::StrCat("torch_threads must be >= 0, got ", o.torch_threads));
  if (!(o.log_std_min < o.log_std_max) || !std::isfinite(o.log_std_min) ||
      !std::isfinite(o.log_std_max)) {
    return bad(absl::StrCat("log_std_min (", o.log_std_min, ") must be below log_std_max (",
                            o.log_std_max, ")"));
  }
  return absl::OkStatus();
}

// ---------------------------------------------------------------------------
// Sac::Impl: networks, optimisers, generator and normaliser.

class Sac::Impl {
 public:
  explicit Impl(const SacOptions& o)
      : actor(o.state_dim, o.action_dim, o.actor_hidden, o.log_std_min, o.log_std_max),
        critic(o.state_dim, o.action_dim, o.critic_hidden),
        target(o.state_dim, o.action_dim, o.critic_hidden),
        log_alpha(torch::full({1}, std::log(o.initial_alpha)).requires_grad_(true)),
        actor_opt(actor->parameters(), torch::optim::AdamOptions(o.actor_lr)),
        critic_opt(critic->parameters(), torch::optim::AdamOptions(o.critic_lr)),
        alpha_opt({log_alpha}, torch::optim::AdamOptions(o.alpha_lr)),
        generator(at::detail::createCPUGenerator(o.seed ^ 0x5ac5ac5ac5ac5acULL)),
        norm_mean(o.state_dim, 0.0),
        norm_m2(o.state_dim, 0.0) {
    torch::NoGradGuard no_grad;
    auto src = critic->parameters();
    auto dst = target->parameters();
    for (size_t i = 0; i < src.size(); ++i) {
      dst[i].copy_(src[i]);
      dst[i].requires_grad_(false);
    }
  }

  // (B, S) raw -> normalised as the options say.
  torch::Tensor Normalize(const torch::Tensor& s, bool enabled) const {
    if (!enabled || norm_count < 2) return s;
    std::vector<float> mean(norm_mean.begin(), norm_mean.end()), inv_std(norm_mean.size());
    for (size_t i = 0; i < inv_std.size(); ++i) {
      inv_std[i] =
          static_cast<float>(1.0 / std::sqrt(norm_m2[i] / static_cast<double>(norm_count) + kNormEps));
    }
    const int64_t d = static_cast<int64_t>(mean.size());
    torch::Tensor m = FromRows(mean.data(), 1, d), is = FromRows(inv_std.data(), 1, d);
    return ((s - m) * is).clamp(-kNormClip, kNormClip);
  }

  void UpdateNormalizer(absl::Span<const double> s) {  // Welford
    ++norm_count;
    for (size_t i = 0; i < s.size(); ++i) {
      const double delta = s[i] - norm_mean[i];
      norm_mean[i] += delta / static_cast<double>(norm_count);
      norm_m2[i] += delta * (s[i] - norm_mean[i]);
    }
  }

  void PolyakUpdate(double tau) {
    torch::NoGradGuard no_grad;
    std::vector<torch::Tensor> src = critic->parameters();
    std::vector<torch::Tensor> dst = target->parameters();
    at::_foreach_mul_(dst, 1.0 - tau);
    at::_foreach_add_(dst, src, tau);
  }

  Actor actor;
  TwinCritic critic;
  TwinCritic target;
  torch::Tensor log_alpha;  // (1)
  torch::optim::Adam actor_opt, critic_opt, alpha_opt;
  at::Generator generator;  // actor samples
  int64_t norm_count = 0;
  std::vector<double> norm_mean, norm_m2;
};

namespace {

SacOptions Resolved(SacOptions o) {
  if (std::isnan(o.target_entropy)) o.target_entropy = -static_cast<double>(o.action_dim);
  return o;
}

// What must match between a saved agent and the one loading it.
nlohmann::json Fingerprint(const SacOptions& o) {
  return {{"state_dim", o.state_dim},
          {"action_dim", o.action_dim},
          {"actor_hidden", o.actor_hidden},
          {"critic_hidden", o.critic_hidden}};
}

}  // namespace

Sac::Sac(const SacOptions& options, std::unique_ptr<Impl> impl)
    : options_(options),
      impl_(std::move(impl)),
      replay_(options.replay_capacity, options.state_dim, options.action_dim),
      sampler_(options.seed) {}

Sac::~Sac() = default;

absl::StatusOr<std::unique_ptr<Sac>> Sac::Create(const SacOptions& options) {
  RETURN_IF_ERROR(ValidateSacOptions(options));
  const SacOptions resolved = Resolved(options);
  try {
    if (resolved.torch_threads > 0) torch::set_num_threads(resolved.torch_threads);
    torch::manual_seed(resolved.seed);
    auto impl = std::make_unique<Impl>(resolved);
    return std::unique_ptr<Sac>(new Sac(resolved, std::move(impl)));
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("cannot build the SAC networks: ", e.what_without_backtrace()));
  }
}

double Sac::alpha() const { return std::exp(impl_->log_alpha.item<double>()); }

absl::StatusOr<std::vector<double>> Sac::Act(absl::Span<const double> state, bool deterministic) {
  RETURN_IF_ERROR(CheckVector(state, options_.state_dim, "the state"));
  try {
    torch::NoGradGuard no_grad;
    const torch::Tensor s = impl_->Normalize(FromSpan(state), options_.normalize_observations);
    torch::Tensor a;
    if (deterministic) {
      a = torch::tanh(impl_->actor->Forward(s).first);
    } else {
      a = impl_->actor->Sample(s, impl_->generator).first;
    }
    a = a.contiguous();
    const float* p = a.data_ptr<float>();
    return std::vector<double>(p, p + options_.action_dim);
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("SAC act: ", e.what_without_backtrace()));
  }
}

absl::Status Sac::Observe(absl::Span<const double> state, absl::Span<const double> action,
                          double reward, absl::Span<const double> next_state, bool terminal) {
  RETURN_IF_ERROR(replay_.Add(state, action, reward, next_state, terminal));
  if (options_.normalize_observations) impl_->UpdateNormalizer(state);
  return absl::OkStatus();
}

absl::StatusOr<SacLosses> Sac::Update() {
  const int64_t b = options_.batch_size;
  if (replay_.size() < b) {
    return absl::FailedPreconditionError(absl::StrCat("the replay buffer holds ", replay_.size(),
                                                      " transitions, fewer than a batch (", b, ")"));
  }
  const int sd = options_.state_dim, ad = options_.action_dim;
  std::vector<int64_t> slots(static_cast<size_t>(b));
  std::uniform_int_distribution<int64_t> pick(0, replay_.size() - 1);
  for (int64_t& slot : slots) slot = pick(sampler_);
  std::vector<float> s(b * sd), a(b * ad), r(b), s2(b * sd), d(b);
  replay_.Gather(slots, s.data(), a.data(), r.data(), s2.data(), d.data());

  SacLosses losses;
  try {
    Impl& m = *impl_;
    const bool norm = options_.normalize_observations;
    const torch::Tensor states = m.Normalize(FromRows(s.data(), b, sd), norm);    // (B, S)
    const torch::Tensor actions = FromRows(a.data(), b, ad);                     // (B, A)
    const torch::Tensor rewards = FromRows(r.data(), b, 1);                      // (B, 1)
    const torch::Tensor next = m.Normalize(FromRows(s2.data(), b, sd), norm);    // (B, S)
    const torch::Tensor terminals = FromRows(d.data(), b, 1);                    // (B, 1)
    torch::Tensor alpha = m.log_alpha.exp().detach();                            // (1)

    // Critics.
    torch::Tensor y;  // (B, 1)
    {
      torch::NoGradGuard no_grad;
      auto [next_a, next_logp] = m.actor->Sample(next, m.generator);
      auto [tq1, tq2] = m.target->Forward(next, next_a);
      const torch::Tensor soft_v = torch::min(tq1, tq2) - alpha * next_logp;
      y = rewards + options_.gamma * (1.0 - terminals) * soft_v;
    }
    auto [q1, q2] = m.critic->Forward(states, actions);
    const torch::Tensor critic_loss =
        torch::mse_loss(q1, y) + torch::mse_loss(q2, y);
    m.critic_opt.zero_grad();
    critic_loss.backward();
    m.critic_opt.step();

    // Actor, through critics frozen for this step (no weight gradients).
    torch::Tensor logp;  // (B, 1)
    torch::Tensor actor_loss;
    {
      FrozenParameters frozen(m.critic->parameters());
      auto [pi_a, pi_logp] = m.actor->Sample(states, m.generator);
      auto [pq1, pq2] = m.critic->Forward(states, pi_a);
      logp = pi_logp;
      actor_loss = (alpha * logp - torch::min(pq1, pq2)).mean();
      m.actor_opt.zero_grad();
      actor_loss.backward();
      m.actor_opt.step();
    }

    // Temperature.
    double alpha_loss_value = 0;
    if (options_.auto_alpha) {
      const torch::Tensor alpha_loss =
          -(m.log_alpha * (logp.detach() + options_.target_entropy)).mean();
      m.alpha_opt.zero_grad();
      alpha_loss.backward();
      m.alpha_opt.step();
      alpha_loss_value = alpha_loss.item<double>();
    }

    m.PolyakUpdate(options_.tau);

    losses.critic = critic_loss.item<double>();
    losses.actor = actor_loss.item<double>();
    losses.alpha_loss = alpha_loss_value;
    losses.alpha = m.log_alpha.exp().item<double>();
    losses.mean_q = q1.mean().item<double>();
    losses.entropy = -logp.mean().item<double>();
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("SAC update: ", e.what_without_backtrace()));
  }
  ++updates_;
  if (!std::isfinite(losses.critic) || !std::isfinite(losses.actor) ||
      !std::isfinite(losses.alpha)) {
    return absl::InternalError(absl::StrCat("SAC update ", updates_, " diverged: critic loss ",
                                            losses.critic, ", actor loss ", losses.actor,
                                            ", alpha ", losses.alpha));
  }
  return losses;
}

absl::StatusOr<double> Sac::QValue(absl::Span<const double> state, absl::Span<const double> action) {
  RETURN_IF_ERROR(CheckVector(state, options_.state_dim, "the state"));
  RETURN_IF_ERROR(CheckVector(action, options_.action_dim, "the action"));
  try {
    torch::NoGradGuard no_grad;
    const torch::Tensor s = impl_->Normalize(FromSpan(state), options_.normalize_observations);
    auto [q1, q2] = impl_->critic->Forward(s, FromSpan(action));
    return torch::min(q1, q2).item<double>();
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("SAC Q value: ", e.what_without_backtrace()));
  }
}

// ---------------------------------------------------------------------------
// Save / Load

bool Sac::HasSaved(const std::string& dir) {
  std::error_code ec;
  return fs::is_regular_file(fs::path(dir) / kAgentJson, ec) &&
         fs::is_regular_file(fs::path(dir) / kAgentTensors, ec);
}

absl::Status Sac::Save(const std::string& dir, bool with_replay,
                         const std::string& user_state) const {
  const Impl& m = *impl_;
  std::string tensors;
  try {
    tensors = SerializeArchive([&](torch::serialize::OutputArchive& archive) {
      auto module = [&](const char* key, const torch::nn::Module& mod) {
        torch::serialize::OutputArchive sub;
        mod.save(sub);
        archive.write(key, sub);
      };
      auto optimizer = [&](const char* key, const torch::optim::Optimizer& opt) {
        torch::serialize::OutputArchive sub;
        opt.save(sub);
        archive.write(key, sub);
      };
      module("actor", *m.actor);
      module("critic", *m.critic);
      module("target", *m.target);
      archive.write("log_alpha", m.log_alpha.detach().clone());
      optimizer("actor_opt", m.actor_opt);
      optimizer("critic_opt", m.critic_opt);
      optimizer("alpha_opt", m.alpha_opt);
      archive.write("generator", m.generator.get_state());
    });
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("cannot serialise the agent: ", e.what_without_backtrace()));
  }
  std::ostringstream sampler;
  sampler << sampler_;
  const nlohmann::json state = {{"format", kFormat},
                                {"fingerprint", Fingerprint(options_)},
                                {"updates", updates_},
                                {"sampler", sampler.str()},
                                {"norm_count", m.norm_count},
                                {"norm_mean", m.norm_mean},
                                {"norm_m2", m.norm_m2},
                                {"replay", with_replay},
                                {"user_state", user_state}};

  ASSIGN_OR_RETURN(std::string staging, MakeStagingDir(dir));
  absl::Status status = WriteFile((fs::path(staging) / kAgentTensors).string(), tensors);
  if (status.ok() && with_replay) {
    status = WriteFile((fs::path(staging) / kReplayFile).string(), replay_.Serialize());
  }
  if (status.ok()) status = WriteFile((fs::path(staging) / kAgentJson).string(), state.dump(1) + "\n");
  if (status.ok()) status = CommitStagingDir(staging, dir);
  if (!status.ok()) {
    std::error_code ec;
    fs::remove_all(staging, ec);
    return absl::Status(status.code(),
                        absl::StrCat("cannot save the agent to ", dir, ": ", status.message()));
  }
  return absl::OkStatus();
}

absl::Status Sac::Load(const std::string& dir, std::string* user_state) {
  if (!HasSaved(dir)) return absl::NotFoundError(absl::StrCat("no saved agent in ", dir));
  ASSIGN_OR_RETURN(std::string text, ReadFile((fs::path(dir) / kAgentJson).string()));
  const nlohmann::json state = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (state.is_discarded() || !state.is_object()) {
    return absl::DataLossError(absl::StrCat(dir, "/", kAgentJson, " is not JSON"));
  }
  // Build aside, swap in at the end; building modules draws from the
  // process-wide generator, whose state is put back.
  at::Generator global = at::detail::getDefaultCPUGenerator();
  const torch::Tensor global_state = global.get_state();
  std::unique_ptr<Impl> impl;
  ReplayBuffer replay = replay_;
  std::mt19937_64 sampler;
  int64_t updates = 0;
  std::string saved_user_state;
  try {
    if (state.at("format").get<int>() != kFormat) {
      return absl::FailedPreconditionError(absl::StrCat("the agent in ", dir, " has format ",
                                                        state.at("format").dump(),
                                                        ", this build reads ", kFormat));
    }
    if (state.at("fingerprint") != Fingerprint(options_)) {
      return absl::FailedPreconditionError(
          absl::StrCat("the agent in ", dir, " has other dimensions: ", state.at("fingerprint").dump(),
                       ", this agent ", Fingerprint(options_).dump()));
    }
    updates = state.at("updates").get<int64_t>();
    saved_user_state = state.at("user_state").get<std::string>();
    std::istringstream sampler_text(state.at("sampler").get<std::string>());
    sampler_text >> sampler;
    if (sampler_text.fail()) return absl::DataLossError(absl::StrCat("bad sampler state in ", dir));

    impl = std::make_unique<Impl>(options_);
    global.set_state(global_state);
    impl->norm_count = state.at("norm_count").get<int64_t>();
    impl->norm_mean = state.at("norm_mean").get<std::vector<double>>();
    impl->norm_m2 = state.at("norm_m2").get<std::vector<double>>();
    if (impl->norm_mean.size() != static_cast<size_t>(options_.state_dim) ||
        impl->norm_m2.size() != static_cast<size_t>(options_.state_dim)) {
      return absl::DataLossError(absl::StrCat("bad normaliser in ", dir));
    }

    torch::serialize::InputArchive archive;
    archive.load_from((fs::path(dir) / kAgentTensors).string());
    auto module = [&](const char* key, torch::nn::Module& mod) {
      torch::serialize::InputArchive sub;
      archive.read(key, sub);
      mod.load(sub);
    };
    auto optimizer = [&](const char* key, torch::optim::Optimizer& opt) {
      torch::serialize::InputArchive sub;
      archive.read(key, sub);
      opt.load(sub);
    };
    module("actor", *impl->actor);
    module("critic", *impl->critic);
    module("target", *impl->target);
    for (torch::Tensor& p : impl->target->parameters()) p.requires_grad_(false);
    torch::Tensor log_alpha;
    archive.read("log_alpha", log_alpha);
    {
      torch::NoGradGuard no_grad;
      impl->log_alpha.copy_(log_alpha);
    }
    optimizer("actor_opt", impl->actor_opt);
    optimizer("critic_opt", impl->critic_opt);
    optimizer("alpha_opt", impl->alpha_opt);
    torch::Tensor generator;
    archive.read("generator", generator);
    impl->generator.set_state(generator);

    if (state.at("replay").get<bool>()) {
      ASSIGN_OR_RETURN(std::string bytes, ReadFile((fs::path(dir) / kReplayFile).string()));
      absl::Status status = replay.Deserialize(bytes);
      if (!status.ok()) {
        return absl::Status(status.code(), absl::StrCat("the replay buffer in ", dir, ": ",
                                                        status.message()));
      }
    }
  } catch (const nlohmann::json::exception& e) {
    global.set_state(global_state);
    return absl::DataLossError(absl::StrCat("cannot read the agent in ", dir, ": ", e.what()));
  } catch (const c10::Error& e) {
    global.set_state(global_state);
    return absl::DataLossError(
        absl::StrCat("cannot read the agent in ", dir, ": ", e.what_without_backtrace()));
  }
  impl_ = std::move(impl);
  replay_ = std::move(replay);
  sampler_ = sampler;
  updates_ = updates;
  if (user_state != nullptr) *user_state = std::move(saved_user_state);
  return absl::OkStatus();
}

}  // namespace reds::control
