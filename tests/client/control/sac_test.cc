// Tests of the SAC agent (client/control/sac.h) and the learner loop
// (client/control/learner.h): the replay ring, learning on problems whose
// answer is known, determinism, save / load, and short learner runs on a
// suite task with the dense reward and no rendering.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "client/control/learner.h"
#include "client/control/report.h"
#include "client/control/reward_source.h"
#include "client/control/sac.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "opencv2/imgcodecs.hpp"
#include "tests/scratch_dir.h"

namespace reds::control {
namespace {

namespace fs = std::filesystem;
using ::reds::testing_dirs::ScratchDir;
using ::testing::HasSubstr;

// ---------------------------------------------------------------------------
// Replay buffer

TEST(ReplayBufferTest, WrapsAroundKeepingTheNewest) {
  ReplayBuffer buffer(3, /*state_dim=*/2, /*action_dim=*/1);
  for (int i = 0; i < 5; ++i) {
    ASSERT_TRUE(buffer.Add({1.0 * i, -1.0 * i}, {0.1 * i}, 10.0 * i, {i + 0.5, 0}, i == 4).ok());
  }
  EXPECT_EQ(buffer.size(), 3);
  EXPECT_EQ(buffer.capacity(), 3);
  EXPECT_EQ(buffer.total_added(), 5);
  for (int k = 0; k < 3; ++k) {  // oldest first: transitions 2, 3, 4
    const int i = k + 2;
    const Transition t = buffer.Get(k);
    EXPECT_FLOAT_EQ(t.state[0], 1.0f * i);
    EXPECT_FLOAT_EQ(t.state[1], -1.0f * i);
    EXPECT_FLOAT_EQ(t.action[0], 0.1f * i);
    EXPECT_FLOAT_EQ(t.reward, 10.0f * i);
    EXPECT_FLOAT_EQ(t.next_state[0], i + 0.5f);
    EXPECT_EQ(t.terminal, i == 4);
  }
  // Storage slots: 3 overwrote slot 0, 4 slot 1, 2 still in slot 2.
  float s[6], a[3], r[3], s2[6], d[3];
  buffer.Gather({0, 1, 2}, s, a, r, s2, d);
  EXPECT_FLOAT_EQ(r[0], 30);
  EXPECT_FLOAT_EQ(r[1], 40);
  EXPECT_FLOAT_EQ(r[2], 20);
  EXPECT_FLOAT_EQ(d[1], 1);
  EXPECT_FLOAT_EQ(d[0], 0);
  EXPECT_FLOAT_EQ(s[2], 4);   // row 1 = transition 4
  EXPECT_FLOAT_EQ(s2[4], 2.5);  // row 2 = transition 2
}

TEST(ReplayBufferTest, RejectsBadTransitionsAndStoresNothing) {
  ReplayBuffer buffer(4, 2, 1);
  EXPECT_EQ(buffer.Add({1.0}, {0.0}, 0, {1, 2}, false).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(buffer.Add({1, 2}, {0, 0}, 0, {1, 2}, false).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(buffer.Add({1, NAN}, {0}, 0, {1, 2}, false).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(buffer.Add({1, 2}, {0}, INFINITY, {1, 2}, false).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(buffer.size(), 0);
  EXPECT_EQ(buffer.total_added(), 0);
}

TEST(ReplayBufferTest, SerializeRoundTripsAWrappedRing) {
  ReplayBuffer buffer(4, 1, 1);
  for (int i = 0; i < 6; ++i) ASSERT_TRUE(buffer.Add({1.0 * i}, {0}, i, {i + 1.0}, false).ok());
  const std::string image = buffer.Serialize();

  ReplayBuffer same(4, 1, 1);
  ASSERT_TRUE(same.Deserialize(image).ok());
  ASSERT_EQ(same.size(), 4);
  EXPECT_EQ(same.total_added(), 6);
  for (int k = 0; k < 4; ++k) EXPECT_FLOAT_EQ(same.Get(k).reward, k + 2);
  // The next Add replaces the oldest (2), as in the original.
  ASSERT_TRUE(same.Add({9}, {0}, 9, {9}, false).ok());
  EXPECT_FLOAT_EQ(same.Get(0).reward, 3);
  EXPECT_FLOAT_EQ(same.Get(3).reward, 9);

  ReplayBuffer larger(10, 1, 1);  // another capacity: same order, oldest first
  ASSERT_TRUE(larger.Deserialize(image).ok());
  ASSERT_EQ(larger.size(), 4);
  for (int k = 0; k < 4; ++k) EXPECT_FLOAT_EQ(larger.Get(k).reward, k + 2);

  ReplayBuffer smaller(3, 1, 1);
  EXPECT_EQ(smaller.Deserialize(image).code(), absl::StatusCode::kFailedPrecondition);
  ReplayBuffer other_dims(4, 2, 1);
  EXPECT_EQ(other_dims.Deserialize(image).code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(same.Deserialize(image.substr(0, image.size() - 3)).code(),
            absl::StatusCode::kDataLoss);
  EXPECT_EQ(same.Deserialize("not a buffer").code(), absl::StatusCode::kDataLoss);
  EXPECT_EQ(same.size(), 4);  // unchanged by the failures
}

// ---------------------------------------------------------------------------
// SAC

SacOptions SmallOptions(int state_dim, int action_dim) {
  SacOptions o;
  o.state_dim = state_dim;
  o.action_dim = action_dim;
  o.actor_hidden = {64, 64};
  o.critic_hidden = {64, 64};
  o.batch_size = 64;
  o.actor_lr = 1e-3;
  o.critic_lr = 1e-3;
  o.alpha_lr = 1e-3;
  o.replay_capacity = 10'000;
  o.seed = 7;
  return o;
}

TEST(SacTest, RejectsBadOptions) {
  SacOptions o = SmallOptions(0, 1);
  EXPECT_EQ(Sac::Create(o).status().code(), absl::StatusCode::kInvalidArgument);
  o = SmallOptions(2, 1);
  o.gamma = 1.0;
  EXPECT_THAT(std::string(Sac::Create(o).status().message()), HasSubstr("gamma"));
  o = SmallOptions(2, 1);
  o.critic_hidden = {64, 0};
  EXPECT_EQ(Sac::Create(o).status().code(), absl::StatusCode::kInvalidArgument);
  o = SmallOptions(2, 1);
  o.replay_capacity = 10;
  EXPECT_EQ(Sac::Create(o).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(SacTest, ActsInTheBoxAndUpdateNeedsABatch) {
  auto agent = Sac::Create(SmallOptions(3, 2));
  ASSERT_TRUE(agent.ok()) << agent.status();
  for (bool deterministic : {false, true}) {
    auto a = (*agent)->Act({0.1, -2.0, 5.0}, deterministic);
    ASSERT_TRUE(a.ok());
    ASSERT_EQ(a->size(), 2u);
    for (double x : *a) {
      EXPECT_GE(x, -1.0);
      EXPECT_LE(x, 1.0);
    }
  }
  EXPECT_EQ((*agent)->Act({0.1, 0.2}, true).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ((*agent)->Update().status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NEAR((*agent)->alpha(), 0.1, 1e-6);  // log alpha is a float
  EXPECT_DOUBLE_EQ((*agent)->options().target_entropy, -2.0);
}

// A contextual bandit: state s in [-1, 1], reward -(a - 0.6 s)^2 summed over
// two action dimensions (the second wants -0.3), every step terminal, so
// Q(s, a) is the reward itself and the best action is known.
struct Bandit {
  static std::vector<double> Best(double s) { return {0.6 * s, -0.3}; }
  static double Reward(double s, const std::vector<double>& a) {
    const std::vector<double> best = Best(s);
    return -(a[0] - best[0]) * (a[0] - best[0]) - (a[1] - best[1]) * (a[1] - best[1]);
  }
};

TEST(SacTest, LearnsTheBestActionAndItsValueOnABandit) {
  SacOptions o = SmallOptions(1, 2);
  o.gamma = 0.0;
  auto created = Sac::Create(o);
  ASSERT_TRUE(created.ok()) << created.status();
  Sac& agent = **created;
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> uniform(-1, 1);
  for (int i = 0; i < 200; ++i) {  // random exploration first
    const double s = uniform(rng);
    const std::vector<double> a = {uniform(rng), uniform(rng)};
    ASSERT_TRUE(agent.Observe({s}, a, Bandit::Reward(s, a), {uniform(rng)}, true).ok());
  }
  SacLosses last;
  for (int i = 0; i < 2500; ++i) {
    const double s = uniform(rng);
    auto a = agent.Act({s}, /*deterministic=*/false);
    ASSERT_TRUE(a.ok());
    ASSERT_TRUE(agent.Observe({s}, *a, Bandit::Reward(s, *a), {uniform(rng)}, true).ok());
    auto losses = agent.Update();
    ASSERT_TRUE(losses.ok()) << losses.status();
    last = *losses;
  }
  EXPECT_EQ(agent.updates(), 2500);
  for (double s : {-0.8, -0.3, 0.0, 0.5, 0.9}) {
    auto a = agent.Act({s}, /*deterministic=*/true);
    ASSERT_TRUE(a.ok());
    const std::vector<double> best = Bandit::Best(s);
    EXPECT_NEAR((*a)[0], best[0], 0.1) << "s = " << s;
    EXPECT_NEAR((*a)[1], best[1], 0.1) << "s = " << s;
    // Q approaches the true value, at the best action and away from it.
    auto q_best = agent.QValue({s}, best);
    ASSERT_TRUE(q_best.ok());
    EXPECT_NEAR(*q_best, 0.0, 0.05) << "s = " << s;
    const std::vector<double> off = {best[0] - 0.5, best[1] + 0.4};
    auto q_off = agent.QValue({s}, off);
    ASSERT_TRUE(q_off.ok());
    EXPECT_NEAR(*q_off, Bandit::Reward(s, off), 0.1) << "s = " << s;
  }
  // The temperature was tuned towards the target entropy (-2): it fell.
  EXPECT_LT(last.alpha, 0.1);
}

// Reward 1 at every step and never terminal: Q = 1 / (1 - gamma) = 10,
// reached only through bootstrapping from the target critics; the same
// transitions marked terminal give Q = 1.
TEST(SacTest, BootstrapsThroughNonTerminalStepsOnly) {
  for (bool terminal : {false, true}) {
    SacOptions o = SmallOptions(1, 1);
    o.gamma = 0.9;
    o.tau = 0.05;
    o.auto_alpha = false;
    o.initial_alpha = 1e-4;  // the entropy bonus is negligible
    auto created = Sac::Create(o);
    ASSERT_TRUE(created.ok());
    Sac& agent = **created;
    std::mt19937_64 rng(2);
    std::uniform_real_distribution<double> uniform(-1, 1);
    for (int i = 0; i < 1000; ++i) {
      ASSERT_TRUE(agent.Observe({uniform(rng)}, {uniform(rng)}, 1.0, {uniform(rng)}, terminal).ok());
    }
    for (int i = 0; i < 1500; ++i) ASSERT_TRUE(agent.Update().ok());
    const double truth = terminal ? 1.0 : 10.0;
    for (double s : {-0.5, 0.0, 0.7}) {
      auto q = agent.QValue({s}, {0.2});
      ASSERT_TRUE(q.ok());
      EXPECT_NEAR(*q, truth, 0.05 * truth) << "terminal " << terminal << ", s = " << s;
    }
  }
}

// Fills a buffer and runs a few updates.
void Train(Sac& agent, int transitions, int updates, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> uniform(-1, 1);
  const int sd = agent.options().state_dim, ad = agent.options().action_dim;
  for (int i = 0; i < transitions; ++i) {
    std::vector<double> s(sd), a(ad), s2(sd);
    for (double& x : s) x = uniform(rng);
    for (double& x : a) x = uniform(rng);
    for (double& x : s2) x = uniform(rng);
    ASSERT_TRUE(agent.Observe(s, a, uniform(rng), s2, false).ok());
  }
  for (int i = 0; i < updates; ++i) ASSERT_TRUE(agent.Update().ok());
}

TEST(SacTest, SameSeedSameAgent) {
  SacOptions o = SmallOptions(3, 2);
  o.normalize_observations = true;
  auto a = Sac::Create(o);
  auto b = Sac::Create(o);
  ASSERT_TRUE(a.ok() && b.ok());
  Train(**a, 300, 20, 3);
  Train(**b, 300, 20, 3);
  for (bool deterministic : {true, false, false}) {
    auto x = (*a)->Act({0.3, -0.2, 0.9}, deterministic);
    auto y = (*b)->Act({0.3, -0.2, 0.9}, deterministic);
    ASSERT_TRUE(x.ok() && y.ok());
    EXPECT_EQ(*x, *y);
  }
  o.seed = 8;
  auto c = Sac::Create(o);
  ASSERT_TRUE(c.ok());
  Train(**c, 300, 20, 3);
  EXPECT_NE(*(*a)->Act({0.3, -0.2, 0.9}, true), *(*c)->Act({0.3, -0.2, 0.9}, true));
}

TEST(SacTest, SaveLoadRoundTripsTheAgentAndItsFuture) {
  const std::string dir = (fs::path(ScratchDir("sac_save")) / "agent").string();
  SacOptions o = SmallOptions(3, 2);
  o.normalize_observations = true;
  auto saved = Sac::Create(o);
  ASSERT_TRUE(saved.ok());
  Train(**saved, 400, 30, 4);
  ASSERT_TRUE((*saved)->Save(dir, /*with_replay=*/true, "progress 17").ok());
  EXPECT_TRUE(Sac::HasSaved(dir));

  o.seed = 99;  // other initial weights, which Load replaces
  auto loaded = Sac::Create(o);
  ASSERT_TRUE(loaded.ok());
  const std::vector<double> s = {0.4, 0.1, -0.7};
  ASSERT_NE(*(*saved)->Act(s, true), *(*loaded)->Act(s, true));
  std::string user_state;
  ASSERT_TRUE((*loaded)->Load(dir, &user_state).ok());
  EXPECT_EQ(user_state, "progress 17");
  EXPECT_EQ((*loaded)->updates(), 30);
  EXPECT_EQ((*loaded)->replay().size(), 400);
  EXPECT_DOUBLE_EQ((*loaded)->alpha(), (*saved)->alpha());
  EXPECT_EQ(*(*saved)->Act(s, true), *(*loaded)->Act(s, true));
  auto q1 = (*saved)->QValue(s, {0.1, 0.2});
  auto q2 = (*loaded)->QValue(s, {0.1, 0.2});
  EXPECT_DOUBLE_EQ(*q1, *q2);
  // The future is the same too: exploration draws, batches, optimiser moments.
  EXPECT_EQ(*(*saved)->Act(s, false), *(*loaded)->Act(s, false));
  for (int i = 0; i < 3; ++i) {
    auto l1 = (*saved)->Update();
    auto l2 = (*loaded)->Update();
    ASSERT_TRUE(l1.ok() && l2.ok());
    EXPECT_DOUBLE_EQ(l1->critic, l2->critic);
    EXPECT_DOUBLE_EQ(l1->actor, l2->actor);
    EXPECT_DOUBLE_EQ(l1->alpha, l2->alpha);
  }
  EXPECT_EQ(*(*saved)->Act(s, true), *(*loaded)->Act(s, true));

  // Without the replay buffer: the loading agent keeps its own.
  const std::string light = (fs::path(ScratchDir("sac_save")) / "light").string();
  ASSERT_TRUE((*saved)->Save(light, /*with_replay=*/false).ok());
  auto fresh = Sac::Create(o);
  ASSERT_TRUE(fresh.ok());
  ASSERT_TRUE((*fresh)->Load(light).ok());
  EXPECT_EQ((*fresh)->replay().size(), 0);
  EXPECT_EQ(*(*saved)->Act(s, true), *(*fresh)->Act(s, true));
}

TEST(SacTest, LoadRefusesMissingForeignAndDamagedAgents) {
  const std::string root = ScratchDir("sac_load");
  auto agent = Sac::Create(SmallOptions(3, 2));
  ASSERT_TRUE(agent.ok());
  EXPECT_EQ((*agent)->Load((fs::path(root) / "none").string()).code(), absl::StatusCode::kNotFound);

  const std::string dir = (fs::path(root) / "agent").string();
  ASSERT_TRUE((*agent)->Save(dir).ok());
  auto other = Sac::Create(SmallOptions(4, 2));
  ASSERT_TRUE(other.ok());
  EXPECT_EQ((*other)->Load(dir).code(), absl::StatusCode::kFailedPrecondition);
  SacOptions wider = SmallOptions(3, 2);
  wider.actor_hidden = {128, 64};
  auto wide = Sac::Create(wider);
  ASSERT_TRUE(wide.ok());
  EXPECT_EQ((*wide)->Load(dir).code(), absl::StatusCode::kFailedPrecondition);

  // A damaged tensor file leaves the loading agent as it was.
  Train(**other, 100, 0, 5);
  const std::vector<double> s = {0.1, 0.2, 0.3, 0.4};
  const std::vector<double> before = *(*other)->Act(s, true);
  const std::string other_dir = (fs::path(root) / "other").string();
  auto donor = Sac::Create(SmallOptions(4, 2));
  ASSERT_TRUE(donor.ok());
  ASSERT_TRUE((*donor)->Save(other_dir).ok());
  {
    std::ofstream out(fs::path(other_dir) / "sac.pt", std::ios::binary | std::ios::trunc);
    out << "garbage";
  }
  EXPECT_EQ((*other)->Load(other_dir).code(), absl::StatusCode::kDataLoss);
  EXPECT_EQ(*(*other)->Act(s, true), before);
  EXPECT_EQ((*other)->replay().size(), 100);
}

// ---------------------------------------------------------------------------
// Learner

// Counts the calls of the learner and checks that no frames were rendered;
// rewards are the dense reward, or a constant.
class CountingSource : public RewardSource {
 public:
  struct Counts {
    int begins = 0;
    int steps = 0;
    int steps_with_frames = 0;
  };
  CountingSource(Counts* counts, double constant) : counts_(counts), constant_(constant) {}
  std::string name() const override { return "counting"; }
  std::vector<std::string> cameras() const override { return {}; }
  int frame_size() const override { return 0; }
  absl::Status BeginEpisode(const SimObservation& first) override {
    ++counts_->begins;
    if (first.step != 0) return absl::InternalError("BeginEpisode after a step");
    return absl::OkStatus();
  }
  absl::StatusOr<StepReward> Step(const SimObservation& observation) override {
    ++counts_->steps;
    if (!observation.frames.empty()) ++counts_->steps_with_frames;
    StepReward r;
    r.reward = std::isnan(constant_) ? observation.dense_reward : constant_;
    return r;
  }
  absl::StatusOr<std::vector<std::vector<StepReward>>> ScoreCandidates(
      const std::vector<std::vector<SimObservation>>&) override {
    return absl::UnimplementedError("not used by the learner");
  }

 private:
  Counts* counts_;
  double constant_;
};

LearnerOptions ShortRun(const std::string& out_dir) {
  LearnerOptions o;
  o.task = "button_press";
  o.sim.max_steps = 50;
  o.sac = SmallOptions(1, 4);  // dimensions come from the task
  o.total_steps = 300;
  o.random_steps = 100;
  o.eval_every = 100;
  o.eval_episodes = 2;
  o.progress_every = 50;
  o.out_dir = out_dir;
  return o;
}

RewardSourceFactory Dense() {
  return [] { return absl::StatusOr<std::unique_ptr<RewardSource>>(MakeDenseReward()); };
}

std::vector<std::string> Lines(const std::string& path) {
  std::ifstream in(path);
  std::vector<std::string> lines;
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

TEST(LearnerTest, RunsEndToEndWithTheDenseRewardAndWritesTheCurve) {
  const std::string dir = ScratchDir("learner_dense");
  std::vector<LearnerProgress> reports;
  auto result = RunLearner(ShortRun(dir), Dense(),
                           [&](const LearnerProgress& p) { reports.push_back(p); });
  ASSERT_TRUE(result.ok()) << result.status();
  ASSERT_EQ(result->curve.size(), 4u);
  for (size_t i = 0; i < 4; ++i) {
    const LearningCurvePoint& p = result->curve[i];
    EXPECT_EQ(p.env_steps, 100 * static_cast<int64_t>(i));
    EXPECT_EQ(p.episodes, 2 * static_cast<int64_t>(i));
    EXPECT_EQ(p.updates, std::max<int64_t>(0, p.env_steps - 100));
    EXPECT_GE(p.success_rate, 0.0);
    EXPECT_LE(p.success_rate, 1.0);
    // The dense reward is the training reward: both columns agree.
    EXPECT_DOUBLE_EQ(p.mean_return, p.mean_dense_return);
    EXPECT_GT(p.mean_dense_return, 0.0);
    EXPECT_GE(p.mean_subtasks, 0.0);
    EXPECT_LE(p.mean_subtasks, 2.0);
    EXPECT_EQ(std::isnan(p.train_return), i == 0);
  }
  EXPECT_EQ(result->resumed_from, 0);

  const std::vector<std::string> csv = Lines(result->csv_path);
  ASSERT_EQ(csv.size(), 5u);
  EXPECT_THAT(csv[0], HasSubstr("env_steps,updates,episodes,success_rate,mean_return"));
  EXPECT_THAT(csv[3], ::testing::StartsWith("200,100,4,"));
  const cv::Mat png = cv::imread(result->png_path);
  ASSERT_FALSE(png.empty());
  EXPECT_EQ(png.cols, 900);
  EXPECT_EQ(png.rows, 640);

  // Progress: every 50 steps and at each evaluation, with losses once the
  // updates have begun, and an ETA.
  ASSERT_GE(reports.size(), 7u);
  EXPECT_EQ(reports.back().env_steps, 300);
  EXPECT_TRUE(reports.back().evaluated);
  EXPECT_TRUE(reports.back().has_losses);
  EXPECT_TRUE(std::isfinite(reports.back().losses.critic));
  EXPECT_FALSE(reports.front().has_losses);
  EXPECT_EQ(reports.back().latest_eval.env_steps, 300);
  EXPECT_GE(reports[2].eta_seconds, 0.0);
}

TEST(LearnerTest, OneSourceStepPerEnvironmentStepAndNoRendering) {
  CountingSource::Counts train, eval;
  int made = 0;
  RewardSourceFactory factory = [&]() -> absl::StatusOr<std::unique_ptr<RewardSource>> {
    ++made;
    return std::make_unique<CountingSource>(made == 1 ? &train : &eval, 0.5);
  };
  LearnerOptions o = ShortRun("");
  o.sim.cameras = {"front", "wrist"};  // asked for, but the source reads no frames
  auto result = RunLearner(o, factory, nullptr);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(made, 2);
  EXPECT_EQ(train.begins, 6);   // 300 steps of 50-step episodes
  EXPECT_EQ(train.steps, 300);
  EXPECT_EQ(eval.begins, 4 * 2);  // 4 evaluations of 2 episodes
  EXPECT_EQ(eval.steps, 4 * 2 * 50);
  EXPECT_EQ(train.steps_with_frames + eval.steps_with_frames, 0);
  // Returns are the source's, not the dense reward.
  for (const LearningCurvePoint& p : result->curve) {
    EXPECT_DOUBLE_EQ(p.mean_return, 25.0);
    if (p.env_steps > 0) {
      EXPECT_DOUBLE_EQ(p.train_return, 25.0);
    }
  }
  EXPECT_TRUE(result->csv_path.empty());
}

TEST(LearnerTest, ResumesFromItsCheckpointExactly) {
  LearnerOptions straight = ShortRun(ScratchDir("learner_straight"));
  straight.total_steps = 400;
  auto whole = RunLearner(straight, Dense(), nullptr);
  ASSERT_TRUE(whole.ok()) << whole.status();

  LearnerOptions cut = ShortRun(ScratchDir("learner_cut"));
  cut.checkpoint_every = 100;
  cut.total_steps = 200;  // "killed" after 200 steps, at an episode's end
  auto first = RunLearner(cut, Dense(), nullptr);
  ASSERT_TRUE(first.ok()) << first.status();
  ASSERT_EQ(first->curve.size(), 3u);
  cut.total_steps = 400;
  auto second = RunLearner(cut, Dense(), nullptr);
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_EQ(second->resumed_from, 200);

  ASSERT_EQ(second->curve.size(), whole->curve.size());
  for (size_t i = 0; i < whole->curve.size(); ++i) {
    const LearningCurvePoint& a = whole->curve[i];
    const LearningCurvePoint& b = second->curve[i];
    EXPECT_EQ(a.env_steps, b.env_steps);
    EXPECT_EQ(a.updates, b.updates);
    EXPECT_EQ(a.episodes, b.episodes);
    EXPECT_DOUBLE_EQ(a.mean_return, b.mean_return) << "point " << i;
    EXPECT_DOUBLE_EQ(a.success_rate, b.success_rate) << "point " << i;
    if (i > 0) {
      EXPECT_DOUBLE_EQ(a.train_return, b.train_return) << "point " << i;
    }
  }
  EXPECT_EQ(Lines(second->csv_path).size(), 6u);

  // The same folder at another render detail is another run.
  LearnerOptions fast = cut;
  fast.sim.render_detail = SimRenderDetail::kFast;
  EXPECT_EQ(RunLearner(fast, Dense(), nullptr).status().code(),
            absl::StatusCode::kFailedPrecondition);
  // The same folder with another seed is another run.
  cut.sac.seed = 8;
  EXPECT_EQ(RunLearner(cut, Dense(), nullptr).status().code(),
            absl::StatusCode::kFailedPrecondition);
  cut.resume = false;  // unless told to start over
  cut.total_steps = 100;
  auto over = RunLearner(cut, Dense(), nullptr);
  ASSERT_TRUE(over.ok()) << over.status();
  EXPECT_EQ(over->resumed_from, 0);
  EXPECT_EQ(over->curve.size(), 2u);
}

TEST(LearnerTest, ARunExtendedFromATotalThatEndedMidEpisodeIsTheUninterruptedRun) {
  LearnerOptions straight = ShortRun(ScratchDir("learner_straight_mid"));
  straight.total_steps = 400;
  auto whole = RunLearner(straight, Dense(), nullptr);
  ASSERT_TRUE(whole.ok()) << whole.status();

  LearnerOptions cut = ShortRun(ScratchDir("learner_cut_mid"));
  cut.checkpoint_every = 100;
  cut.total_steps = 230;  // 4 episodes of 50 steps, then 30 steps into the fifth
  auto first = RunLearner(cut, Dense(), nullptr);
  ASSERT_TRUE(first.ok()) << first.status();
  ASSERT_EQ(first->curve.back().env_steps, 230);
  ASSERT_EQ(first->curve.back().episodes, 5);
  cut.total_steps = 400;
  auto second = RunLearner(cut, Dense(), nullptr);
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_EQ(second->resumed_from, 230);

  // Every evaluation of the straight run, at the same step of the extended one
  // (which also evaluated at 230, where the first part ended).
  std::map<int64_t, LearningCurvePoint> extended;
  for (const LearningCurvePoint& p : second->curve) extended[p.env_steps] = p;
  ASSERT_EQ(extended.size(), whole->curve.size() + 1);
  for (const LearningCurvePoint& a : whole->curve) {
    ASSERT_TRUE(extended.count(a.env_steps)) << "step " << a.env_steps;
    const LearningCurvePoint& b = extended.at(a.env_steps);
    EXPECT_EQ(a.updates, b.updates) << "step " << a.env_steps;
    EXPECT_EQ(a.episodes, b.episodes) << "step " << a.env_steps;
    EXPECT_DOUBLE_EQ(a.mean_return, b.mean_return) << "step " << a.env_steps;
    EXPECT_DOUBLE_EQ(a.mean_dense_return, b.mean_dense_return) << "step " << a.env_steps;
    if (a.env_steps > 0) {
      // The training returns include the episode the first part stopped in.
      EXPECT_DOUBLE_EQ(a.train_return, b.train_return) << "step " << a.env_steps;
    }
  }
}

// ---------------------------------------------------------------------------
// The campaign's learner tables

std::vector<LearningCurvePoint> Curve(std::vector<std::pair<int64_t, double>> points) {
  std::vector<LearningCurvePoint> curve;
  for (auto [step, success] : points) {
    LearningCurvePoint p;
    p.env_steps = step;
    p.success_rate = success;
    p.train_return = std::numeric_limits<double>::quiet_NaN();
    curve.push_back(p);
  }
  return curve;
}

void WriteRun(const std::string& dir, const std::string& task, const std::string& reward,
              int seed, const std::vector<LearningCurvePoint>& curve) {
  const fs::path run = fs::path(dir) / "learn" / task / reward / ("seed-" + std::to_string(seed));
  fs::create_directories(run);
  std::ofstream(run / "learning_curve.csv") << LearningCurveCsv(curve);
}

TEST(LearnerSummaryTest, CsvRoundTripsAndDamageIsDataLoss) {
  std::vector<LearningCurvePoint> curve = Curve({{0, 0.0}, {500, 0.25}});
  curve[1].mean_return = 12.5;
  curve[1].train_return = 3.0;
  auto parsed = ParseLearningCurveCsv(LearningCurveCsv(curve));
  ASSERT_TRUE(parsed.ok()) << parsed.status();
  ASSERT_EQ(parsed->size(), 2u);
  EXPECT_EQ((*parsed)[1].env_steps, 500);
  EXPECT_DOUBLE_EQ((*parsed)[1].success_rate, 0.25);
  EXPECT_DOUBLE_EQ((*parsed)[1].mean_return, 12.5);
  EXPECT_TRUE(std::isnan((*parsed)[0].train_return));  // written empty
  EXPECT_EQ(ParseLearningCurveCsv("steps,success\n1,2\n").status().code(), absl::StatusCode::kDataLoss);
  EXPECT_EQ(ParseLearningCurveCsv(LearningCurveCsv(curve) + "7,x\n").status().code(),
            absl::StatusCode::kDataLoss);
}

TEST(LearnerSummaryTest, MeansOverSeedsOnlyWhereEverySeedHasAPoint) {
  const std::string dir = ScratchDir("learner_summary");
  WriteRun(dir, "push", "dense", 0, Curve({{0, 0}, {100, 0.5}, {200, 1.0}, {300, 1.0}, {400, 1.0}}));
  WriteRun(dir, "push", "dense", 1, Curve({{0, 0}, {100, 0.0}, {200, 0.5}, {300, 0.5}, {400, 0.6}}));
  // Seed 1 of the served reward stopped early: its mean ends at 200.
  WriteRun(dir, "push", "served-push-1", 0, Curve({{0, 0}, {100, 0.2}, {200, 0.4}, {300, 0.8}}));
  WriteRun(dir, "push", "served-push-1", 1, Curve({{0, 0}, {100, 0.0}, {200, 0.2}}));
  WriteRun(dir, "push", "sparse", 0, Curve({{0, 0}, {100, 0}, {200, 0}, {300, 0}, {400, 0}}));
  fs::create_directories(fs::path(dir) / "learn" / "push" / "dense" / "not-a-seed");
  auto runs = ReadLearnerRuns(dir);
  ASSERT_TRUE(runs.ok()) << runs.status();
  ASSERT_EQ(runs->size(), 5u);
  EXPECT_EQ((*runs)[0].reward, "dense");
  EXPECT_EQ((*runs)[1].seed, 1u);

  const std::vector<MeanCurve> curves = MeanCurves(*runs, "push");
  ASSERT_EQ(curves.size(), 3u);
  EXPECT_EQ(curves[0].reward, "dense");
  EXPECT_EQ(curves[0].seeds, 2);
  EXPECT_EQ(curves[0].env_steps, (std::vector<int64_t>{0, 100, 200, 300, 400}));
  EXPECT_DOUBLE_EQ(curves[0].success_rate[4], 0.8);
  EXPECT_EQ(curves[1].env_steps, (std::vector<int64_t>{0, 100, 200}));
  EXPECT_DOUBLE_EQ(curves[1].success_rate[2], 0.3);

  // Columns at quarters of 200 (the steps every reward's mean reached):
  // 50, 100, 150, 200, each the last evaluation at or before it.
  const std::string md = LearnerSummaryMarkdown(*runs);
  EXPECT_THAT(md, HasSubstr("### Learner (SAC): push"));
  EXPECT_THAT(md, HasSubstr("| reward | seeds | 50 | 100 | 150 | 200 | vs dense at 200 |"));
  EXPECT_THAT(md, HasSubstr("| dense | 2 | 0 % | 25 % | 25 % | 75 % | - |"));
  EXPECT_THAT(md, HasSubstr("| served-push-1 | 2 | 0 % | 10 % | 10 % | 30 % | 0.40 |"));
  EXPECT_THAT(md, HasSubstr("| sparse | 1 | 0 % | 0 % | 0 % | 0 % | 0.00 |"));

  const std::string png = dir + "/push.png";
  ASSERT_TRUE(WriteLearnerComparisonPlot(curves, "push", png).ok());
  EXPECT_EQ(cv::imread(png).cols, 900);
  EXPECT_EQ(WriteLearnerComparisonPlot({}, "none", png).code(), absl::StatusCode::kInvalidArgument);
  // A damaged curve is named.
  std::ofstream(fs::path(dir) / "learn/push/sparse/seed-0/learning_curve.csv") << "env_steps,x\n1\n";
  auto damaged = ReadLearnerRuns(dir);
  EXPECT_EQ(damaged.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(damaged.status().message()), HasSubstr("sparse/seed-0"));
  fs::remove_all(dir);
}

TEST(LearnerSummaryTest, DenseBelowHalfIsSaidNotDividedBy) {
  const std::string dir = ScratchDir("learner_summary_low");
  WriteRun(dir, "door_open", "dense", 0, Curve({{0, 0}, {100, 0.4}}));
  WriteRun(dir, "door_open", "served-door_open-2", 0, Curve({{0, 0}, {100, 0.3}}));
  auto runs = ReadLearnerRuns(dir);
  ASSERT_TRUE(runs.ok());
  EXPECT_THAT(LearnerSummaryMarkdown(*runs), HasSubstr("| served-door_open-2 | 1 | 0 % | 0 % | 0 % | 30 % | dense 40 % (< 50 %) |"));
  EXPECT_TRUE(ReadLearnerRuns(dir + "/nothing-here")->empty());
  fs::remove_all(dir);
}

TEST(LearnerTest, RejectsBadOptions) {
  LearnerOptions o = ShortRun("");
  o.eval_every = 0;
  EXPECT_EQ(RunLearner(o, Dense(), nullptr).status().code(), absl::StatusCode::kInvalidArgument);
  o = ShortRun("");
  o.checkpoint_every = 100;  // without out_dir
  EXPECT_EQ(RunLearner(o, Dense(), nullptr).status().code(), absl::StatusCode::kInvalidArgument);
  o = ShortRun("");
  o.task = "no_such_task";
  EXPECT_EQ(RunLearner(o, Dense(), nullptr).status().code(), absl::StatusCode::kNotFound);
  o = ShortRun("");
  EXPECT_EQ(RunLearner(o, nullptr, nullptr).status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace reds::control
