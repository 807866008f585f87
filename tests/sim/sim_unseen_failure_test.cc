// The unseen-failure policy (SimPolicyKind::kUnseenFailure) and the
// fingerprints that pin the expert and suboptimal episodes (no rendering).
#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "sim/sim.h"

namespace reds {
namespace {

SimOptions NoCameras() {
  SimOptions options;
  options.cameras.clear();
  return options;
}

// FNV-1a over the bytes of everything an episode records except frames.
class Fingerprint {
 public:
  void Add(const void* data, size_t size) {
    const auto* bytes = static_cast<const unsigned char*>(data);
    for (size_t i = 0; i < size; ++i) hash_ = (hash_ ^ bytes[i]) * 1099511628211ull;
  }
  template <typename T>
  void AddVector(const std::vector<T>& values) {
    Add(values.data(), values.size() * sizeof(T));
  }
  uint64_t value() const { return hash_; }

 private:
  uint64_t hash_ = 1469598103934665603ull;
};

uint64_t EpisodeFingerprint(const SimEpisode& episode) {
  Fingerprint f;
  for (const auto& state : episode.states) f.AddVector(state);
  for (const auto& action : episode.actions) f.Add(action.data(), sizeof(action));
  f.AddVector(episode.info.labels);
  f.AddVector(episode.info.dense_reward);
  f.Add(&episode.info.failed_from, sizeof(episode.info.failed_from));
  const char success = episode.info.success ? 1 : 0;
  f.Add(&success, 1);
  f.Add(episode.mode.data(), episode.mode.size());
  return f.value();
}

struct Golden {
  const char* task;
  SimPolicyKind kind;
  uint64_t seed;
  uint64_t fingerprint;
};

// Recorded with the policies as they were before the unseen-failure kind was
// added (Debian's MuJoCo 2.2.2, x86-64). Existing datasets and results depend
// on these episodes: a policy change must leave them bit-identical. On a
// mismatch the test prints the table as it is now.
const Golden kGolden[] = {
  {"drawer_open", SimPolicyKind::kExpert, 0, 0x7bcb4291e0ae9653ull},  // expert
  {"drawer_open", SimPolicyKind::kExpert, 1, 0xe905349693e9c3dfull},  // expert
  {"drawer_open", SimPolicyKind::kExpert, 2, 0x176616c519633382ull},  // expert
  {"drawer_open", SimPolicyKind::kSuboptimal, 0, 0x1d4651f7e16407ebull},  // wrong_target
  {"drawer_open", SimPolicyKind::kSuboptimal, 1, 0xe15a9944db22fe07ull},  // random
  {"drawer_open", SimPolicyKind::kSuboptimal, 2, 0xb9a4e6b9799daa3cull},  // stop_retreat
  {"drawer_open", SimPolicyKind::kSuboptimal, 3, 0x7d1b2dd97db30379ull},  // random
  {"drawer_open", SimPolicyKind::kSuboptimal, 4, 0x9439cf3ed0f6f7d1ull},  // random
  {"drawer_open", SimPolicyKind::kSuboptimal, 5, 0xcb2aa08be326d4e7ull},  // random
  {"drawer_close", SimPolicyKind::kExpert, 0, 0x981620fa92a966d0ull},  // expert
  {"drawer_close", SimPolicyKind::kExpert, 1, 0x8253d20be670d8dbull},  // expert
  {"drawer_close", SimPolicyKind::kExpert, 2, 0x7facb909ef6a78b6ull},  // expert
  {"drawer_close", SimPolicyKind::kSuboptimal, 0, 0xd94769b41f2a761eull},  // noise
  {"drawer_close", SimPolicyKind::kSuboptimal, 1, 0x293062bd588006bfull},  // wrong_target
  {"drawer_close", SimPolicyKind::kSuboptimal, 2, 0x9410d821bdab438bull},  // noise
  {"drawer_close", SimPolicyKind::kSuboptimal, 3, 0xdd9ea25a83fb039bull},  // random
  {"drawer_close", SimPolicyKind::kSuboptimal, 4, 0x76cba07f61aebc93ull},  // random
  {"drawer_close", SimPolicyKind::kSuboptimal, 5, 0xf12129588d17ffbbull},  // random
  {"door_open", SimPolicyKind::kExpert, 0, 0x1f2542b3d3f13030ull},  // expert
  {"door_open", SimPolicyKind::kExpert, 1, 0x767534d02a944151ull},  // expert
  {"door_open", SimPolicyKind::kExpert, 2, 0xd316e906e33af0efull},  // expert
  {"door_open", SimPolicyKind::kSuboptimal, 0, 0x58a8478bf11df5d6ull},  // stop
  {"door_open", SimPolicyKind::kSuboptimal, 1, 0x1b2aa7cef96de8e6ull},  // back
  {"door_open", SimPolicyKind::kSuboptimal, 2, 0xf749c0f7570b5794ull},  // stop_retreat
  {"door_open", SimPolicyKind::kSuboptimal, 3, 0x97052df242c69a58ull},  // stop_retreat
  {"door_open", SimPolicyKind::kSuboptimal, 4, 0x1525353220cf926aull},  // wrong_target
  {"door_open", SimPolicyKind::kSuboptimal, 5, 0xa278f612012f568bull},  // stop_retreat
  {"door_close", SimPolicyKind::kExpert, 0, 0x058700fdebe52999ull},  // expert
  {"door_close", SimPolicyKind::kExpert, 1, 0xc886a67913850c74ull},  // expert
  {"door_close", SimPolicyKind::kExpert, 2, 0xdf305cfbfc91cbd6ull},  // expert
  {"door_close", SimPolicyKind::kSuboptimal, 0, 0x636988c3b77548d6ull},  // back
  {"door_close", SimPolicyKind::kSuboptimal, 1, 0x0aabdd762de97749ull},  // stop
  {"door_close", SimPolicyKind::kSuboptimal, 2, 0x59e74e484faf23bdull},  // random
  {"door_close", SimPolicyKind::kSuboptimal, 3, 0xd7264a7c395b8186ull},  // noise
  {"door_close", SimPolicyKind::kSuboptimal, 4, 0x69a7f63e85f47315ull},  // stop_retreat
  {"door_close", SimPolicyKind::kSuboptimal, 5, 0x882f6ffb9934a481ull},  // back
  {"window_open", SimPolicyKind::kExpert, 0, 0xd3f2a7e8ebe88bb3ull},  // expert
  {"window_open", SimPolicyKind::kExpert, 1, 0xb8467d31873f739dull},  // expert
  {"window_open", SimPolicyKind::kExpert, 2, 0x539db86724b22d78ull},  // expert
  {"window_open", SimPolicyKind::kSuboptimal, 0, 0xc79124425da65de8ull},  // wrong_target
  {"window_open", SimPolicyKind::kSuboptimal, 1, 0xb1c97e2925455748ull},  // wrong_target
  {"window_open", SimPolicyKind::kSuboptimal, 2, 0x34fdc6ca707e6163ull},  // wrong_target
  {"window_open", SimPolicyKind::kSuboptimal, 3, 0xfa38d53081b74159ull},  // stop
  {"window_open", SimPolicyKind::kSuboptimal, 4, 0x01cfa23817e81725ull},  // random
  {"window_open", SimPolicyKind::kSuboptimal, 5, 0x4b905346b20d1034ull},  // wrong_target
  {"window_close", SimPolicyKind::kExpert, 0, 0x72f76e2c73df0cbbull},  // expert
  {"window_close", SimPolicyKind::kExpert, 1, 0x37200b985044bf6bull},  // expert
  {"window_close", SimPolicyKind::kExpert, 2, 0x7ccb8ef15d98a3f3ull},  // expert
  {"window_close", SimPolicyKind::kSuboptimal, 0, 0xc4effbd5cdcc15d4ull},  // wrong_target
  {"window_close", SimPolicyKind::kSuboptimal, 1, 0x5708e1711ecbaf25ull},  // stop_retreat
  {"window_close", SimPolicyKind::kSuboptimal, 2, 0xdabdeaa6f4ad6361ull},  // back
  {"window_close", SimPolicyKind::kSuboptimal, 3, 0xfdae8c089ba22f6cull},  // stop
  {"window_close", SimPolicyKind::kSuboptimal, 4, 0x64f5ba95d950bf4cull},  // back
  {"window_close", SimPolicyKind::kSuboptimal, 5, 0x4cc848888ee18c23ull},  // noise
  {"button_press", SimPolicyKind::kExpert, 0, 0x88a57711f0d6c79aull},  // expert
  {"button_press", SimPolicyKind::kExpert, 1, 0xc42cd0dcb51a4efcull},  // expert
  {"button_press", SimPolicyKind::kExpert, 2, 0xa0059211c519674full},  // expert
  {"button_press", SimPolicyKind::kSuboptimal, 0, 0x50e7380c2c4f70beull},  // stop
  {"button_press", SimPolicyKind::kSuboptimal, 1, 0x239bd3ca63fa321aull},  // random
  {"button_press", SimPolicyKind::kSuboptimal, 2, 0x49be77dc69b6e317ull},  // stop
  {"button_press", SimPolicyKind::kSuboptimal, 3, 0xd15421ab732f0e17ull},  // back
  {"button_press", SimPolicyKind::kSuboptimal, 4, 0x5d710d74a8e11117ull},  // noise
  {"button_press", SimPolicyKind::kSuboptimal, 5, 0xc4d51618c4a93814ull},  // random
  {"push", SimPolicyKind::kExpert, 0, 0xdf07d308ba838c69ull},  // expert
  {"push", SimPolicyKind::kExpert, 1, 0xb25cd91d9e1c377bull},  // expert
  {"push", SimPolicyKind::kExpert, 2, 0x5d01aa71aa74807full},  // expert
  {"push", SimPolicyKind::kSuboptimal, 0, 0x1593e2f29104f5ecull},  // noise
  {"push", SimPolicyKind::kSuboptimal, 1, 0xd81de35f2094b64eull},  // back
  {"push", SimPolicyKind::kSuboptimal, 2, 0x1653d94fa94a5bb5ull},  // random
  {"push", SimPolicyKind::kSuboptimal, 3, 0xc31cfd4283c6eafcull},  // noise
  {"push", SimPolicyKind::kSuboptimal, 4, 0xd82e6d857bcd9106ull},  // noise
  {"push", SimPolicyKind::kSuboptimal, 5, 0xd39e9295b873c27eull},  // stop_retreat
  {"peg_insert", SimPolicyKind::kExpert, 0, 0xc970baf1a1845125ull},  // expert
  {"peg_insert", SimPolicyKind::kExpert, 1, 0x620b467264dcec49ull},  // expert
  {"peg_insert", SimPolicyKind::kExpert, 2, 0x15222ace6d1f00f3ull},  // expert
  {"peg_insert", SimPolicyKind::kSuboptimal, 0, 0xa09b1bd19d8fe785ull},  // noise
  {"peg_insert", SimPolicyKind::kSuboptimal, 1, 0x764b83cb6c5f6df0ull},  // stop
  {"peg_insert", SimPolicyKind::kSuboptimal, 2, 0xcc5a20b3caca5102ull},  // noise
  {"peg_insert", SimPolicyKind::kSuboptimal, 3, 0x01acbca8e6ace6b0ull},  // wrong_target
  {"peg_insert", SimPolicyKind::kSuboptimal, 4, 0x96e58a2ca2ffae1eull},  // stop_retreat
  {"peg_insert", SimPolicyKind::kSuboptimal, 5, 0x97785d8adeb9088cull},  // random
};

TEST(SimPolicyFingerprintTest, ExpertAndSuboptimalEpisodesAreUnchanged) {
  std::string table;
  int mismatches = 0;
  for (const SimTaskInfo& task : ListSimTasks()) {
    auto env = SimEnvironment::Create(task.name, NoCameras());
    ASSERT_TRUE(env.ok()) << env.status();
    for (SimPolicyKind kind : {SimPolicyKind::kExpert, SimPolicyKind::kSuboptimal}) {
      for (uint64_t seed : {0, 1, 2, 3, 4, 5}) {
        if (kind == SimPolicyKind::kExpert && seed > 2) continue;
        auto episode = RunSimEpisode(**env, kind, seed);
        ASSERT_TRUE(episode.ok()) << episode.status();
        const uint64_t fingerprint = EpisodeFingerprint(*episode);
        char line[160];
        std::snprintf(line, sizeof(line),
                      "    {\"%s\", SimPolicyKind::%s, %d, 0x%016llxull},  // %s\n",
                      task.name.c_str(),
                      kind == SimPolicyKind::kExpert ? "kExpert" : "kSuboptimal",
                      static_cast<int>(seed), static_cast<unsigned long long>(fingerprint),
                      episode->mode.c_str());
        table += line;
        bool found = false;
        for (const Golden& g : kGolden) {
          if (g.task != task.name || g.kind != kind || g.seed != seed) continue;
          found = true;
          if (g.fingerprint != fingerprint) ++mismatches;
        }
        if (!found) ++mismatches;
      }
    }
  }
  EXPECT_EQ(mismatches, 0) << "episodes changed; now:\n" << table;
}


TEST(SimUnseenFailureTest, KindNameRoundTrips) {
  auto kind = ParseSimPolicyKind("unseen");
  ASSERT_TRUE(kind.ok()) << kind.status();
  EXPECT_EQ(*kind, SimPolicyKind::kUnseenFailure);
  EXPECT_STREQ(SimPolicyKindName(SimPolicyKind::kUnseenFailure), "unseen");
  EXPECT_STREQ(SimPolicyKindName(SimPolicyKind::kExpert), "expert");
  EXPECT_STREQ(SimPolicyKindName(SimPolicyKind::kSuboptimal), "suboptimal");
  EXPECT_EQ(ParseSimPolicyKind("unseen_failure").status().code(),
            absl::StatusCode::kInvalidArgument);
}

const std::set<std::string>& UnseenModes() {
  static const auto* modes = new std::set<std::string>{"slip", "drop", "overshoot", "late_stall"};
  return *modes;
}
// SuboptimalPolicy::mode(): what training data uses.
const std::set<std::string>& TrainingModes() {
  static const auto* modes = new std::set<std::string>{
      "noise", "stop", "stop_retreat", "back", "wrong_target", "random", "expert"};
  return *modes;
}

struct PolicyRun {
  SimEpisode episode;
  int perturbed_from = -1;
  std::vector<int> subtasks;  // SimObservation::subtask per frame
};

// Drives the policy step by step (to read perturbed_from) and checks that
// RunSimEpisode records the same episode.
PolicyRun RunStepByStep(SimEnvironment& env, uint64_t seed) {
  PolicyRun run;
  auto recorded = RunSimEpisode(env, SimPolicyKind::kUnseenFailure, seed);
  EXPECT_TRUE(recorded.ok()) << recorded.status();
  if (!recorded.ok()) return run;
  run.episode = *std::move(recorded);
  auto obs = env.Reset(seed);
  EXPECT_TRUE(obs.ok());
  auto policy = MakeSimPolicy(env, SimPolicyKind::kUnseenFailure, seed);
  run.subtasks.push_back(obs->subtask);
  for (int t = 0; t < env.options().max_steps; ++t) {
    const auto action = policy->Act(*obs);
    EXPECT_EQ(action, run.episode.actions[t]) << "seed " << seed << " step " << t;
    obs = env.Step(action);
    EXPECT_TRUE(obs.ok());
    run.subtasks.push_back(obs->subtask);
  }
  EXPECT_EQ(policy->mode(), run.episode.mode);
  run.perturbed_from = policy->perturbed_from();
  return run;
}

class SimUnseenFailureTaskTest : public ::testing::TestWithParam<std::string> {};

// The episodes fail, in the new ways only, labelled honestly as rollouts.
TEST_P(SimUnseenFailureTaskTest, FailsInNewWaysOn10SeedsWithHonestLabels) {
  auto env = SimEnvironment::Create(GetParam(), NoCameras());
  ASSERT_TRUE(env.ok()) << env.status();
  const int m = (*env)->task().num_subtasks();
  int failures = 0;
  std::map<std::string, int> modes;
  for (uint64_t seed = 0; seed < 10; ++seed) {
    SCOPED_TRACE(testing::Message() << "seed " << seed);
    const PolicyRun run = RunStepByStep(**env, seed);
    const SimEpisode& episode = run.episode;
    const EpisodeInfo& info = episode.info;
    ASSERT_EQ(info.num_steps, (*env)->options().max_steps + 1);
    modes[episode.mode]++;
    EXPECT_EQ(UnseenModes().count(episode.mode), 1u) << episode.mode;
    EXPECT_EQ(TrainingModes().count(episode.mode), 0u) << episode.mode;
    EXPECT_EQ(info.source, EpisodeSource::kRollout);
    EXPECT_EQ(info.labels, episode.honest_labels);
    EXPECT_EQ(info.labels, run.subtasks);
    EXPECT_EQ(info.failed_from, SimFailedFrom(info.labels, info.success, run.perturbed_from));
    // The perturbation begins part way, after the expert made progress.
    ASSERT_GT(run.perturbed_from, 0);
    EXPECT_GE(*std::max_element(info.labels.begin(), info.labels.begin() + run.perturbed_from + 1),
              1);
    if (info.success) continue;
    ++failures;
    EXPECT_GE(info.failed_from, run.perturbed_from);
    EXPECT_LT(info.failed_from, info.num_steps);
    // What each mode leaves behind (dense reward: subtasks completed now plus
    // the progress in the ongoing one).
    const double end = info.dense_reward.back();
    const int peak = *std::max_element(info.labels.begin(), info.labels.end());
    if (episode.mode == "slip" || episode.mode == "drop") {
      EXPECT_LT(info.labels.back(), peak) << episode.mode << " loses what it held";
    } else if (episode.mode == "overshoot") {
      EXPECT_EQ(peak, m - 1) << "passes through the goal";
    } else if (episode.mode == "late_stall") {
      EXPECT_GT(end, m - 1.5) << "stops near the last predicate";
      EXPECT_LT(end, m - 1.0) << "but short of it";
    }
  }
  EXPECT_GE(failures, 9) << GetParam();
  // More than one way to fail, except on the button (slip only).
  if (GetParam() != "button_press") EXPECT_GE(modes.size(), 2u) << GetParam();
}

std::vector<std::string> TaskNames() {
  std::vector<std::string> names;
  for (const SimTaskInfo& task : ListSimTasks()) names.push_back(task.name);
  return names;
}

INSTANTIATE_TEST_SUITE_P(AllTasks, SimUnseenFailureTaskTest, ::testing::ValuesIn(TaskNames()),
                         [](const auto& info) { return info.param; });

// Every mode occurs on the four tasks of the control experiments, and before
// the perturbation the policy is the expert: the same actions as the expert
// of the same seed.
TEST(SimUnseenFailureTest, AllModesOccurAndThePolicyIsTheExpertUntilItsPerturbation) {
  std::set<std::string> modes;
  for (const char* task : {"drawer_open", "push", "peg_insert", "door_open"}) {
    auto env = SimEnvironment::Create(task, NoCameras());
    ASSERT_TRUE(env.ok()) << env.status();
    for (uint64_t seed = 0; seed < 10; ++seed) {
      SCOPED_TRACE(testing::Message() << task << " seed " << seed);
      const PolicyRun run = RunStepByStep(**env, seed);
      modes.insert(run.episode.mode);
      auto expert = RunSimEpisode(**env, SimPolicyKind::kExpert, seed);
      ASSERT_TRUE(expert.ok()) << expert.status();
      ASSERT_GT(run.perturbed_from, 0);
      for (int t = 0; t < run.perturbed_from; ++t) {
        ASSERT_EQ(run.episode.actions[t], expert->actions[t]) << "step " << t;
      }
      EXPECT_NE(run.episode.actions[run.perturbed_from], expert->actions[run.perturbed_from]);
    }
  }
  EXPECT_EQ(modes, UnseenModes());
}

TEST(SimUnseenFailureTest, SameSeedSameEpisodeOtherSeedsOtherEpisodes) {
  auto a = SimEnvironment::Create("peg_insert", NoCameras());
  auto b = SimEnvironment::Create("peg_insert", NoCameras());
  ASSERT_TRUE(a.ok() && b.ok());
  std::set<uint64_t> fingerprints;
  for (uint64_t seed = 0; seed < 4; ++seed) {
    auto ea = RunSimEpisode(**a, SimPolicyKind::kUnseenFailure, seed);
    auto eb = RunSimEpisode(**b, SimPolicyKind::kUnseenFailure, seed);
    ASSERT_TRUE(ea.ok() && eb.ok());
    EXPECT_EQ(EpisodeFingerprint(*ea), EpisodeFingerprint(*eb));
    fingerprints.insert(EpisodeFingerprint(*ea));
  }
  EXPECT_EQ(fingerprints.size(), 4u);
}

}  // namespace
}  // namespace reds
