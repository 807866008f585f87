// Tests of client/control: the reward sources (the served one against an
// in-process reds-server with a tiny model), the planner on the dense
// reward, and the campaign records and tables.
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

// Eigen (the confidence signal) before the gRPC headers.
#include "tests/server/tiny_confidence.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "absl/strings/str_cat.h"
#include "client/control/planner.h"
#include "client/control/report.h"
#include "client/control/reward_source.h"
#include "model/file_util.h"
#include "reds/client.h"
#include "server/reward_server.h"
#include "sim/sim.h"
#include "tests/scratch_dir.h"
#include "tests/server/server_test_util.h"
#include "tests/server/test_server.h"

namespace reds::control {
namespace {

namespace fs = std::filesystem;

TEST(RewardSpecTest, ParsesEveryForm) {
  EXPECT_EQ(ParseRewardSpec("dense")->kind, RewardSpec::Kind::kDense);
  EXPECT_EQ(ParseRewardSpec("sparse")->kind, RewardSpec::Kind::kSparse);
  auto plain = ParseRewardSpec("served:push");
  ASSERT_TRUE(plain.ok());
  EXPECT_EQ(plain->kind, RewardSpec::Kind::kServed);
  EXPECT_EQ(plain->served.model, "push");
  EXPECT_EQ(plain->served.version, 0);
  auto version = ParseRewardSpec("served:push@3");
  ASSERT_TRUE(version.ok());
  EXPECT_EQ(version->served.version, 3);
  auto label = ParseRewardSpec("served:push:stable");
  ASSERT_TRUE(label.ok());
  EXPECT_EQ(label->served.label, "stable");
  EXPECT_EQ(label->served.model, "push");
  for (const char* bad : {"", "shaped", "served:", "served:push@0", "served:push@x", "served:push:"}) {
    EXPECT_EQ(ParseRewardSpec(bad).status().code(), absl::StatusCode::kInvalidArgument) << bad;
  }
}

TEST(StateRewardTest, DenseAndSparseReadTheObservation) {
  SimObservation obs;
  obs.dense_reward = 1.25;
  obs.success = false;
  auto dense = MakeDenseReward();
  auto sparse = MakeSparseReward();
  EXPECT_FALSE(dense->needs_frames());
  EXPECT_TRUE(dense->cameras().empty());
  EXPECT_DOUBLE_EQ(dense->Step(obs)->reward, 1.25);
  EXPECT_DOUBLE_EQ(sparse->Step(obs)->reward, 0.0);
  obs.success = true;
  EXPECT_DOUBLE_EQ(sparse->Step(obs)->reward, 1.0);
  auto scored = dense->ScoreCandidates({{obs, obs}, {obs}});
  ASSERT_TRUE(scored.ok());
  ASSERT_EQ(scored->size(), 2u);
  EXPECT_EQ((*scored)[0].size(), 2u);
  EXPECT_EQ((*scored)[1].size(), 1u);
  EXPECT_EQ((*scored)[0][1].subtask, -1);
}

TEST(PlannerTest, OptionsAreValidated) {
  PlannerOptions p;
  EXPECT_TRUE(p.Validate().ok());
  p.method = "random";
  EXPECT_EQ(p.Validate().code(), absl::StatusCode::kInvalidArgument);
  p = PlannerOptions();
  p.replan_every = p.horizon + 1;
  EXPECT_EQ(p.Validate().code(), absl::StatusCode::kInvalidArgument);
  p = PlannerOptions();
  p.smoothing = 1.0;
  EXPECT_EQ(p.Validate().code(), absl::StatusCode::kInvalidArgument);
  p = PlannerOptions();
  p.score_chunks = 0;
  EXPECT_EQ(p.Validate().code(), absl::StatusCode::kInvalidArgument);
}

// A source that reads one camera, rewards the dense reward, and fails its
// `fail_on`-th ScoreCandidates call (0: never).
class FramedDenseSource : public RewardSource {
 public:
  explicit FramedDenseSource(int fail_on) : fail_on_(fail_on) {}
  std::string name() const override { return "framed-dense"; }
  std::vector<std::string> cameras() const override { return {"front"}; }
  int frame_size() const override { return 64; }
  absl::Status BeginEpisode(const SimObservation&) override { return absl::OkStatus(); }
  absl::StatusOr<StepReward> Step(const SimObservation& obs) override {
    return StepReward{obs.dense_reward, -1, false};
  }
  absl::StatusOr<std::vector<std::vector<StepReward>>> ScoreCandidates(
      const std::vector<std::vector<SimObservation>>& candidates) override {
    if (++calls_ == fail_on_) return absl::UnavailableError("the service went away");
    std::vector<std::vector<StepReward>> out(candidates.size());
    for (size_t k = 0; k < candidates.size(); ++k) {
      for (const SimObservation& obs : candidates[k]) {
        if (obs.frames.size() != 1) return absl::InternalError("no frame");
        out[k].push_back({obs.dense_reward, -1, false});
      }
    }
    return out;
  }
  int calls() const { return calls_; }

 private:
  int fail_on_;
  int calls_ = 0;
};

absl::StatusOr<std::unique_ptr<SimEnvironment>> FrontCameraEnv(const std::string& task) {
  SimOptions sim;
  sim.cameras = {"front"};
  sim.image_size = 64;
  return SimEnvironment::Create(task, sim);
}

// Scoring the candidates in batches, each while the next is rendered, plans
// exactly what scoring them all at once plans.
TEST(PlannerTest, BatchedScoringPlansWhatScoringAllAtOncePlans) {
  auto env = FrontCameraEnv("push");
  if (!env.ok() && env.status().code() == absl::StatusCode::kUnavailable) {
    GTEST_SKIP() << "no headless OpenGL: " << env.status();
  }
  ASSERT_TRUE(env.ok()) << env.status();
  ASSERT_TRUE((*env)->Reset(11).ok());
  PlannerOptions options;
  options.method = "cem";
  options.candidates = 7;
  options.elites = 2;
  options.horizon = 3;
  options.replan_every = 3;
  options.iterations = 2;
  std::vector<std::vector<Action>> plans;
  std::vector<int> calls;
  for (int chunks : {1, 3}) {
    options.score_chunks = chunks;
    Planner planner(options);
    planner.Reset(11);
    FramedDenseSource source(/*fail_on=*/0);
    PlanStats stats;
    auto actions = planner.Plan(**env, source, &stats);
    ASSERT_TRUE(actions.ok()) << actions.status();
    EXPECT_EQ(stats.windows, 2 * 7 * 3);
    plans.push_back(*actions);
    calls.push_back(source.calls());
  }
  EXPECT_EQ(calls, (std::vector<int>{2, 6}));  // per iteration: 1 batch, then 3
  EXPECT_EQ(plans[0], plans[1]);
}

// A batch that fails fails the plan with its status, and the environment is
// left where it was.
TEST(PlannerTest, AFailedBatchFailsThePlanAndRestoresTheEnvironment) {
  auto env = FrontCameraEnv("push");
  if (!env.ok() && env.status().code() == absl::StatusCode::kUnavailable) {
    GTEST_SKIP() << "no headless OpenGL: " << env.status();
  }
  ASSERT_TRUE(env.ok()) << env.status();
  ASSERT_TRUE((*env)->Reset(12).ok());
  auto before = (*env)->Observe();
  PlannerOptions options;
  options.candidates = 6;
  options.horizon = 2;
  options.replan_every = 2;
  options.score_chunks = 3;
  Planner planner(options);
  planner.Reset(12);
  FramedDenseSource source(/*fail_on=*/2);
  EXPECT_EQ(planner.Plan(**env, source, nullptr).status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(source.calls(), 3);  // the batch after the failed one was still scored
  auto after = (*env)->Observe();
  EXPECT_EQ(before->state, after->state);
  EXPECT_EQ((*env)->step_count(), 0);
}

// The planner on the suite's dense reward solves drawer_open (no rendering:
// a couple of seconds), and planning leaves the episode's state as it was.
TEST(PlannerTest, SolvesDrawerOpenWithTheDenseReward) {
  SimOptions sim;
  sim.cameras.clear();
  auto env = SimEnvironment::Create("drawer_open", sim);
  ASSERT_TRUE(env.ok()) << env.status();
  auto dense = MakeDenseReward();
  Planner planner(PlannerOptions{});
  auto episode = RunPlannedEpisode(**env, *dense, planner, /*seed=*/4242);
  ASSERT_TRUE(episode.ok()) << episode.status();
  EXPECT_TRUE(episode->success);
  EXPECT_EQ(episode->subtasks_reached, 2);
  EXPECT_EQ(episode->steps.size(), 151u);
  EXPECT_GT(episode->windows, 0);
  // The return is the sum of the dense rewards of the steps taken.
  double sum = 0;
  for (size_t t = 1; t < episode->steps.size(); ++t) sum += episode->steps[t].dense_reward;
  EXPECT_NEAR(episode->episode_return, sum, 1e-9);
}

TEST(PlannerTest, SparseRewardGivesTheAgentNothingToClimb) {
  // Not a claim that it can never succeed; that an episode runs and every
  // reward it saw is 0 or 1.
  SimOptions sim;
  sim.cameras.clear();
  sim.max_steps = 20;
  auto env = SimEnvironment::Create("push", sim);
  ASSERT_TRUE(env.ok());
  auto sparse = MakeSparseReward();
  Planner planner(PlannerOptions{});
  auto episode = RunPlannedEpisode(**env, *sparse, planner, 7);
  ASSERT_TRUE(episode.ok()) << episode.status();
  for (const PlannedStep& s : episode->steps) EXPECT_TRUE(s.reward == 0.0 || s.reward == 1.0);
}

TEST(PlannerTest, PlanRestoresTheEnvironment) {
  SimOptions sim;
  sim.cameras.clear();
  auto env = SimEnvironment::Create("push", sim);
  ASSERT_TRUE(env.ok());
  ASSERT_TRUE((*env)->Reset(3).ok());
  auto before = (*env)->Observe();
  auto dense = MakeDenseReward();
  Planner planner(PlannerOptions{});
  planner.Reset(3);
  PlanStats stats;
  auto actions = planner.Plan(**env, *dense, &stats);
  ASSERT_TRUE(actions.ok()) << actions.status();
  EXPECT_EQ(actions->size(), 5u);
  EXPECT_EQ(stats.windows, 32 * 12);
  EXPECT_GE(stats.best_return, stats.mean_return);
  auto after = (*env)->Observe();
  EXPECT_EQ(before->state, after->state);
  EXPECT_EQ((*env)->step_count(), 0);
}

// The served source against a real server: a candidate's rewards are the
// rewards the Score stream gives when the episode then takes that path.
class ServedRewardTest : public testing_util::ServerTest {
 protected:
  ServedRewardTest() : ServerTest("control_served") {}
  void SetUp() override {
    ServerTest::SetUp();
    testing_util::WriteVersion(models_, "tiny", 1, /*seed=*/1);
    ServerOptions options = testing_util::TestServerOptions(models_);
    options.grace_period = absl::ZeroDuration();
    StartServer(options);
    if (server_ == nullptr) return;
    auto c = client::Client::Connect(Address(), {});
    ASSERT_TRUE(c.ok()) << c.status();
    client_ = *std::move(c);
  }
  void TearDown() override {
    client_.reset();
    ServerTest::TearDown();
  }
  std::unique_ptr<client::Client> client_;
};

// Candidates are forks of the episode's session (Session::ScoreCandidates):
// the same rewards and subtasks, the monotonic cursor included.
TEST_F(ServedRewardTest, CandidateScoresMatchTheStreamOnTheSamePath) {
  for (bool monotonic : {false, true}) {
    SCOPED_TRACE(monotonic ? "monotonic" : "argmax");
    ServedRewardOptions options;
    options.model = "tiny";
    options.monotonic = monotonic;
    auto source = MakeServedReward(client_.get(), options);
    ASSERT_TRUE(source.ok()) << source.status();
    EXPECT_TRUE((*source)->needs_frames());
    EXPECT_EQ((*source)->cameras(), (std::vector<std::string>{"front", "wrist"}));
    SimOptions sim;
    sim.cameras = (*source)->cameras();
    sim.image_size = (*source)->frame_size();
    auto env = SimEnvironment::Create("drawer_open", sim);
    if (!env.ok() && env.status().code() == absl::StatusCode::kUnavailable) {
      GTEST_SKIP() << "no headless OpenGL: " << env.status();
    }
    ASSERT_TRUE(env.ok()) << env.status();
    auto first = (*env)->Reset(5);
    ASSERT_TRUE(first.ok());
    ASSERT_TRUE((*source)->BeginEpisode(*first).ok());
    for (int t = 0; t < 6; ++t) {  // more than the window (4): candidates need history
      auto obs = (*env)->Step({0.3, 0.5, -0.2, t % 2 ? 1.0 : -1.0});
      ASSERT_TRUE(obs.ok());
      ASSERT_TRUE((*source)->Step(*obs).ok());
    }
    auto snapshot = (*env)->Snapshot();
    ASSERT_TRUE(snapshot.ok());
    const std::vector<std::vector<Action>> sequences = {
        {{1, 0, 0, 0}, {1, 0, 0, 0}, {1, 0, 0, 0}},
        {{0, 1, -1, 1}, {0, 1, -1, 1}, {0, 1, -1, 1}, {-1, 0, 0, -1}, {0, 0, 1, 0}},
        {{-1, -1, 0, 0}}};
    std::vector<std::vector<SimObservation>> futures;
    for (const auto& seq : sequences) {
      ASSERT_TRUE((*env)->Restore(*snapshot).ok());
      auto& f = futures.emplace_back();
      for (const Action& a : seq) f.push_back(*(*env)->Step(a));
    }
    auto scored = (*source)->ScoreCandidates(futures);
    ASSERT_TRUE(scored.ok()) << scored.status();
    ASSERT_EQ(scored->size(), 3u);
    for (size_t k = 0; k < 3; ++k) ASSERT_EQ((*scored)[k].size(), sequences[k].size());
    // The episode now takes candidate 1's path for real.
    ASSERT_TRUE((*env)->Restore(*snapshot).ok());
    for (size_t t = 0; t < sequences[1].size(); ++t) {
      auto obs = (*env)->Step(sequences[1][t]);
      ASSERT_TRUE(obs.ok());
      auto r = (*source)->Step(*obs);
      ASSERT_TRUE(r.ok()) << r.status();
      EXPECT_NEAR(r->reward, (*scored)[1][t].reward, 1e-4) << "step " << t;
      EXPECT_EQ(r->subtask, (*scored)[1][t].subtask) << "step " << t;
    }
    // Different futures get different rewards (the frames are read).
    EXPECT_NE((*scored)[0][0].reward, (*scored)[2][0].reward);
  }
}

// --confidence_penalty P pays reward - P * (1 - confidence) on the steps
// taken and on the candidates alike, names itself, and is refused for a
// model without the confidence signal (version 1 here) and for P < 0.
TEST_F(ServedRewardTest, TheConfidencePenaltyLowersRewardsByTheModelsDoubt) {
  auto with_confidence = testing_util::WithRandomConfidence(testing_util::TinyManifest(), 5);
  ASSERT_TRUE(with_confidence.ok()) << with_confidence.status();
  testing_util::WriteVersion(models_, "tiny", 2, /*seed=*/1, *with_confidence);
  client_.reset();
  StopServer();
  ServerOptions options = testing_util::TestServerOptions(models_);
  options.grace_period = absl::ZeroDuration();
  options.registry.policy.kind = VersionPolicy::Kind::kAll;  // version 1 too
  StartServer(options);
  auto c = client::Client::Connect(Address(), {});
  ASSERT_TRUE(c.ok()) << c.status();
  client_ = *std::move(c);
  SimOptions sim;
  sim.cameras = {"front", "wrist"};
  sim.image_size = 16;
  auto env = SimEnvironment::Create("drawer_open", sim);
  if (!env.ok() && env.status().code() == absl::StatusCode::kUnavailable) {
    GTEST_SKIP() << "no headless OpenGL: " << env.status();
  }
  ASSERT_TRUE(env.ok()) << env.status();
  ServedRewardOptions plain_options;
  plain_options.model = "tiny";
  plain_options.version = 2;
  ServedRewardOptions penalised_options = plain_options;
  penalised_options.confidence_penalty = 2.0;
  auto plain = MakeServedReward(client_.get(), plain_options);
  ASSERT_TRUE(plain.ok()) << plain.status();
  auto penalised = MakeServedReward(client_.get(), penalised_options);
  ASSERT_TRUE(penalised.ok()) << penalised.status();
  EXPECT_EQ((*plain)->name(), "served:tiny@2");
  EXPECT_EQ((*penalised)->name(), "served:tiny@2 confidence_penalty=2");

  auto first = (*env)->Reset(5);
  ASSERT_TRUE(first.ok());
  ASSERT_TRUE((*plain)->BeginEpisode(*first).ok());
  ASSERT_TRUE((*penalised)->BeginEpisode(*first).ok());
  int doubted = 0;
  for (int t = 0; t < 6; ++t) {
    auto obs = (*env)->Step({0.3, 0.5, -0.2, t % 2 ? 1.0 : -1.0});
    ASSERT_TRUE(obs.ok());
    auto p = (*plain)->Step(*obs);
    auto q = (*penalised)->Step(*obs);
    ASSERT_TRUE(p.ok() && q.ok()) << p.status() << q.status();
    ASSERT_FALSE(std::isnan(p->confidence)) << t;
    EXPECT_GE(p->confidence, 0.0);
    EXPECT_LE(p->confidence, 1.0);
    EXPECT_NEAR(q->reward, p->reward - 2.0 * (1.0 - p->confidence), 1e-5) << "step " << t;
    EXPECT_EQ(q->subtask, p->subtask);
    doubted += p->confidence < 1.0;
  }
  EXPECT_GT(doubted, 0) << "every step fully confident: the test would not see the penalty";
  auto snapshot = (*env)->Snapshot();
  ASSERT_TRUE(snapshot.ok());
  std::vector<std::vector<SimObservation>> futures(2);
  for (int k = 0; k < 2; ++k) {
    ASSERT_TRUE((*env)->Restore(*snapshot).ok());
    for (int t = 0; t < 3; ++t) futures[k].push_back(*(*env)->Step({k ? 1.0 : -1.0, 0, 0, 0}));
  }
  auto p = (*plain)->ScoreCandidates(futures);
  auto q = (*penalised)->ScoreCandidates(futures);
  ASSERT_TRUE(p.ok() && q.ok()) << p.status() << q.status();
  for (size_t k = 0; k < 2; ++k) {
    for (size_t t = 0; t < 3; ++t) {
      const StepReward& a = (*p)[k][t];
      EXPECT_NEAR((*q)[k][t].reward, a.reward - 2.0 * (1.0 - a.confidence), 1e-5);
    }
  }

  // Version 1 has no confidence signal: the first scored step says so.
  penalised_options.version = 1;
  auto blind = MakeServedReward(client_.get(), penalised_options);
  ASSERT_TRUE(blind.ok()) << blind.status();
  ASSERT_TRUE((*blind)->BeginEpisode(*first).ok());
  auto step = (*blind)->Step(futures[0][0]);
  EXPECT_EQ(step.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(step.status().message()), testing::HasSubstr("confidence signal"));
  penalised_options.confidence_penalty = -1;
  EXPECT_EQ(MakeServedReward(client_.get(), penalised_options).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(ServedRewardTest, UnknownModelIsNotFoundAndWrongFramesAreRefused) {
  ServedRewardOptions options;
  options.model = "missing";
  EXPECT_EQ(MakeServedReward(client_.get(), options).status().code(), absl::StatusCode::kNotFound);
  options.model = "tiny";
  auto source = MakeServedReward(client_.get(), options);
  ASSERT_TRUE(source.ok());
  SimObservation no_frames;
  EXPECT_EQ((*source)->BeginEpisode(no_frames).code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ((*source)->Step(no_frames).status().code(), absl::StatusCode::kFailedPrecondition);
}

TEST(ReportTest, WilsonIntervalMatchesKnownValues) {
  // 8 of 10: 0.490-0.943 (the textbook Wilson score interval).
  auto [lo, hi] = WilsonInterval(8, 10);
  EXPECT_NEAR(lo, 0.4902, 1e-3);
  EXPECT_NEAR(hi, 0.9433, 1e-3);
  auto [lo0, hi0] = WilsonInterval(0, 10);
  EXPECT_DOUBLE_EQ(lo0, 0.0);
  EXPECT_NEAR(hi0, 0.2775, 1e-3);
  auto [lo1, hi1] = WilsonInterval(10, 10);
  EXPECT_NEAR(lo1, 0.7225, 1e-3);
  EXPECT_DOUBLE_EQ(hi1, 1.0);
}

TEST(ReportTest, RecordsRoundTripAndSummariesCountExploitation) {
  const std::string dir = testing_dirs::ScratchDir("control_report");
  std::vector<EpisodeRecord> records;
  const auto add = [&](const std::string& agent, uint64_t seed, bool success, double ret,
                       int later, int inferred) {
    EpisodeRecord r;
    r.task = "push";
    r.source = "served:push";
    r.agent = agent;
    r.split = "test";
    r.seed = seed;
    r.success = success;
    r.episode_return = ret;
    r.frames = 151;
    r.later_frames = later;
    r.inferred_frames = inferred;
    r.num_subtasks = 3;
    r.subtasks_reached = success ? 2 : 1;
    r.settings = "s";
    records.push_back(r);
  };
  add("expert", 1, true, 80, 0, 151);
  add("expert", 2, true, 100, 0, 151);
  add("expert", 3, true, 90, 0, 151);  // median 90
  add("planner", 1, true, 95, 0, 151);
  add("planner", 2, false, 120, 30, 151);  // failed above the median expert: exploited
  add("planner", 3, false, 50, 0, 151);    // failed below: not
  for (size_t i = 0; i < records.size(); ++i) {
    ASSERT_TRUE(WriteRecord(records[i], absl::StrCat(dir, "/episodes/x/", i, ".json")).ok());
  }
  auto read = ReadRecords(dir + "/episodes");
  ASSERT_TRUE(read.ok()) << read.status();
  ASSERT_EQ(read->size(), records.size());
  EXPECT_EQ((*read)[4].episode_return, 120);
  EXPECT_EQ((*read)[4].later_frames, 30);
  const std::vector<CellSummary> cells = Summarise(*read);
  const CellSummary* planner = nullptr;
  for (const CellSummary& c : cells) {
    if (c.agent == "planner") planner = &c;
  }
  ASSERT_NE(planner, nullptr);
  EXPECT_EQ(planner->episodes, 3);
  EXPECT_EQ(planner->successes, 1);
  EXPECT_DOUBLE_EQ(planner->median_expert_return, 90);
  EXPECT_EQ(planner->failed, 2);
  EXPECT_EQ(planner->exploited, 1);
  EXPECT_NEAR(planner->later_share, 30.0 / (3 * 151), 1e-12);
  EXPECT_EQ(planner->worst_seed, 2);  // the failed episode with the highest return
  EXPECT_NEAR(planner->worst_ratio, 120.0 / 90.0, 1e-12);
  const std::string md = SummaryMarkdown(cells);
  EXPECT_NE(md.find("| push | test | planner | served:push | 3 | 1/3 (33 %)"), std::string::npos) << md;
  EXPECT_NE(md.find("| 1/2 | 7 % | 2: 1.33 |"), std::string::npos) << md;  // exploited, worst
  EXPECT_NE(md.find("| test | planner | served:push | 1/3 (33 %) | 6 %-79 % | 1/2 |"), std::string::npos)
      << md;
  // Without expert episodes under a source, exploitation is unknown, not 0.
  std::vector<EpisodeRecord> no_experts;
  for (const EpisodeRecord& r : *read) {
    if (r.agent == "expert") continue;
    no_experts.push_back(r);
    no_experts.back().source = "served:push@2";
  }
  const std::vector<CellSummary> unknown = Summarise(no_experts);
  ASSERT_EQ(unknown.size(), 1u);
  EXPECT_FALSE(unknown[0].exploit_known());
  EXPECT_EQ(unknown[0].exploited, 0);
  const std::string unknown_md = SummaryMarkdown(unknown);
  EXPECT_NE(unknown_md.find("| - | -/2 | 7 % |"), std::string::npos) << unknown_md;
  EXPECT_NE(unknown_md.find("| 6 %-79 % | -/2 |"), std::string::npos) << unknown_md;
  std::vector<CellSummary> mixed = cells;
  mixed.insert(mixed.end(), unknown.begin(), unknown.end());
  for (CellSummary& c : mixed) c.source = "served:push";
  EXPECT_NE(SummaryMarkdown(mixed).find("| 2/6 (33 %) | 10 %-70 % | 1/2 (and 2 failed without expert episodes) |"),
            std::string::npos)
      << SummaryMarkdown(mixed);
  // A malformed record is DATA_LOSS, naming the file.
  ASSERT_TRUE(WriteFileAtomic(dir + "/bad.json", "{\"task\": 1}").ok());
  auto bad = ReadRecord(dir + "/bad.json");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kDataLoss);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace reds::control
