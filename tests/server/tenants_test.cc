// Tenants on one server (server/tenants.h), over RPC with tokens: a tenant
// sees its own models, versions, labels, datasets and jobs alone, under
// names another tenant may use too; another tenant's objects answer exactly
// as objects that do not exist; ownership is in the folders, so a restarted
// server agrees; quotas on sessions, queued jobs and dataset bytes hold per
// tenant, with the jobs of all tenants sharing --max_jobs; session ids count
// per tenant; and /metrics counts per tenant.
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "absl/time/clock.h"
#include "client/lifecycle_client.h"
#include "client/reward_client.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "httplib.h"
#include "server/auth.h"
#include "server/reward_server.h"
#include "tests/server/server_test_util.h"
#include "tests/server/synthetic_upload.h"
#include "tests/server/test_server.h"

namespace reds {
namespace {
namespace fs = std::filesystem;
using ::testing::HasSubstr;
using ::testing::Not;

constexpr char kOpsToken[] = "ops-token-0";        // admin, default tenant
constexpr char kAliceToken[] = "alice-token-1";    // admin, lab_a
constexpr char kAliceScorer[] = "alice-score-2";   // score, lab_a
constexpr char kBobToken[] = "bob-token-3";        // admin, lab_b

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

struct Clients {
  std::unique_ptr<RewardClient> reward;
  std::unique_ptr<LifecycleClient> lifecycle;
};

class TenantsTest : public testing_util::ServerTest {
 protected:
  TenantsTest() : ServerTest("tenants") {}
  void SetUp() override {
    ServerTest::SetUp();
    tokens_ = dir_ + "/tokens.txt";
    std::ofstream(tokens_) << "# name scope sha256 [tenant]\n"
                           << "ops admin " << TokenDigest(kOpsToken) << "\n"
                           << "alice admin " << TokenDigest(kAliceToken) << " lab_a\n"
                           << "alice_scorer score " << TokenDigest(kAliceScorer) << " lab_a\n"
                           << "bob admin " << TokenDigest(kBobToken) << " lab_b\n";
    // "tiny" of the default tenant (one version) and of lab_a (two).
    testing_util::WriteVersion(models_, "tiny", 1, 1);
    testing_util::WriteVersion(models_ + "/.tenants/lab_a", "tiny", 1, 2);
    testing_util::WriteVersion(models_ + "/.tenants/lab_a", "tiny", 2, 3);
  }

  ServerOptions Options() override {
    ServerOptions options = testing_util::TestServerOptions(models_);
    options.registry.policy.kind = VersionPolicy::Kind::kAll;
    options.data_root = dir_ + "/data";
    options.tokens_file = tokens_;
    options.metrics_address = "127.0.0.1:0";
    return options;
  }

  Clients For(const std::string& token) {
    ClientOptions options;
    options.access_token = token;
    options.deadline = absl::Seconds(30);
    options.stream_deadline = absl::Seconds(120);
    Clients c;
    c.reward = RewardClient::Connect(Address(), options);
    c.lifecycle = LifecycleClient::Create(c.reward->channel(), options);
    return c;
  }

  absl::StatusOr<v1::DatasetSummary> Upload(LifecycleClient& lifecycle, const std::string& name,
                                            int episodes, uint64_t seed = 1) {
    auto upload = lifecycle.BeginUpload(name);
    if (!upload.ok()) return upload.status();
    for (int i = 0; i < episodes; ++i) {
      SyntheticEpisode e = testing_util::Episode(i % 4 == 3, seed + i);
      absl::Status s = (*upload)->AddEpisode(testing_util::Header(e.info), testing_util::Steps(e));
      if (!s.ok()) return s;
    }
    return (*upload)->Commit();
  }

  static v1::TrainRequest Train(const std::string& model, const std::string& dataset, int steps) {
    v1::TrainRequest r;
    r.set_model(model);
    r.add_datasets(dataset);
    r.mutable_options()->set_preset("quick");
    r.mutable_options()->set_steps(steps);
    r.mutable_options()->set_batch_size(4);
    r.mutable_options()->set_eval_every(steps);
    r.mutable_options()->set_val_fraction(0.25);
    return r;
  }

  v1::ScoreEpisodeRequest ScoreRequest(const std::string& model) {
    v1::ScoreEpisodeRequest request;
    request.mutable_model()->set_name(model);
    *request.add_episodes()->add_steps() = testing_util::ToProto(
        testing_util::RandomEpisode(1, 2, 16, 1)[0], {"front", "wrist"}, false);
    return request;
  }

  std::string tokens_;
};

// The status of a call on a name, with the name replaced: what a caller
// learns from it beyond the code.
template <typename Result>
std::string Answer(const Result& result, const std::string& name) {
  return absl::StrReplaceAll(result.status().ToString(), {{name, "NAME"}});
}

TEST_F(TenantsTest, ATenantSeesItsOwnModelsAloneAndAnotherTenantsAsIfAbsent) {
  StartServer();
  Clients ops = For(kOpsToken), alice = For(kAliceToken), scorer = For(kAliceScorer),
          bob = For(kBobToken);

  // The same name, two tenants' models; the third tenant has none.
  auto mine = alice.reward->GetModel("tiny");
  ASSERT_TRUE(mine.ok()) << mine.status();
  EXPECT_EQ(mine->versions_size(), 2);
  auto theirs = ops.reward->GetModel("tiny");
  ASSERT_TRUE(theirs.ok()) << theirs.status();
  EXPECT_EQ(theirs->versions_size(), 1);
  auto scorer_view = scorer.reward->ListModels();
  ASSERT_TRUE(scorer_view.ok());
  ASSERT_EQ(scorer_view->models_size(), 1);
  EXPECT_EQ(scorer_view->models(0).versions_size(), 2);
  auto bobs = bob.reward->ListModels();
  ASSERT_TRUE(bobs.ok()) << bobs.status();
  EXPECT_EQ(bobs->models_size(), 0);

  // Every call of lab_b on "tiny" answers as on a model that exists nowhere.
  auto same = [&](const auto& on_tiny, const auto& on_nowhere, const char* rpc) {
    EXPECT_EQ(on_tiny.status().code(), absl::StatusCode::kNotFound) << rpc;
    EXPECT_EQ(Answer(on_tiny, "tiny"), Answer(on_nowhere, "nowhere")) << rpc;
  };
  same(bob.reward->GetModel("tiny"), bob.reward->GetModel("nowhere"), "GetModel");
  same(bob.reward->ScoreEpisode(ScoreRequest("tiny")),
       bob.reward->ScoreEpisode(ScoreRequest("nowhere")), "ScoreEpisode");
  v1::InferSubtaskRequest infer;
  infer.mutable_model()->set_name("tiny");
  *infer.add_frames() = ScoreRequest("tiny").episodes(0).steps(0);
  v1::InferSubtaskRequest infer_nowhere = infer;
  infer_nowhere.mutable_model()->set_name("nowhere");
  same(bob.reward->InferSubtask(infer), bob.reward->InferSubtask(infer_nowhere), "InferSubtask");
  same(bob.reward->OpenScoreStream(testing_util::Start("tiny")),
       bob.reward->OpenScoreStream(testing_util::Start("nowhere")), "Score");
  same(bob.lifecycle->SetLabel("tiny", "stable", 1),
       bob.lifecycle->SetLabel("nowhere", "stable", 1), "SetLabel");
  same(bob.lifecycle->StartCanary("tiny", 1, 0.5),
       bob.lifecycle->StartCanary("nowhere", 1, 0.5), "StartCanary");
  same(bob.lifecycle->Promote("tiny"), bob.lifecycle->Promote("nowhere"), "Promote");
  same(bob.lifecycle->Rollback("tiny"), bob.lifecycle->Rollback("nowhere"), "Rollback");

  // lab_a scores and labels its own; the audit log is in its folder.
  auto scored = scorer.reward->ScoreEpisode(ScoreRequest("tiny"));
  ASSERT_TRUE(scored.ok()) << scored.status();
  EXPECT_EQ(scored->model_version(), 2);
  ASSERT_TRUE(alice.lifecycle->SetLabel("tiny", "stable", 1).ok());
  EXPECT_THAT(ReadAll(models_ + "/.tenants/lab_a/tiny/audit.log"), HasSubstr("\"who\":\"alice\""));
  EXPECT_FALSE(fs::exists(models_ + "/tiny/labels.json"));
  // Session ids count per tenant: lab_a's first says nothing of the default
  // tenant's streams before it.
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(ops.reward->OpenScoreStream(testing_util::Start("tiny")).ok());
  auto stream = scorer.reward->OpenScoreStream(testing_util::Start("tiny", 1));
  ASSERT_TRUE(stream.ok()) << stream.status();
  EXPECT_EQ((*stream)->started().session_id(), "s1");
  EXPECT_EQ(ops.reward->GetModel("tiny")->labels_size(), 0);

  // /metrics is the operator's: it counts and names per tenant.
  httplib::Client http("127.0.0.1", server_->metrics_port());
  auto res = http.Get("/metrics");
  ASSERT_TRUE(res);
  EXPECT_THAT(res->body, HasSubstr("reds_tenant_requests_total{tenant=\"lab_b\",method=\"GetModel\"} 2"));
  EXPECT_THAT(res->body, HasSubstr("reds_model_versions{tenant=\"lab_a\",model=\"tiny\",state=\"ready\"} 2"));
  EXPECT_THAT(res->body, HasSubstr("reds_model_versions{tenant=\"default\",model=\"tiny\",state=\"ready\"} 1"));
  EXPECT_THAT(res->body, HasSubstr("reds_tenant_open_sessions{tenant=\"lab_a\"} 1"));
}

TEST_F(TenantsTest, DatasetsAndJobsOfATenantAreInvisibleToAnotherAndStaySoAfterARestart) {
  StartServer();
  {
    Clients alice = For(kAliceToken), bob = For(kBobToken);
    ASSERT_TRUE(Upload(*alice.lifecycle, "demos", 4).ok());
    auto job = alice.lifecycle->Train(Train("synth", "demos", 4));
    ASSERT_TRUE(job.ok()) << job.status();
    EXPECT_EQ(job->id(), "job-000001");
    auto done = alice.lifecycle->WatchJob(job->id());
    ASSERT_TRUE(done.ok()) << done.status();
    ASSERT_EQ(done->state(), v1::JOB_STATE_SUCCEEDED) << done->error();
    EXPECT_TRUE(fs::exists(models_ + "/.tenants/lab_a/synth/1/manifest.json"));
    EXPECT_TRUE(fs::exists(dir_ + "/data/.tenants/lab_a/demos"));
    EXPECT_FALSE(fs::exists(models_ + "/synth"));

    // lab_b finds nothing of it, by list or by name, nor through Train and
    // Relabel inputs.
    EXPECT_EQ(bob.lifecycle->ListDatasets()->datasets_size(), 0);
    EXPECT_EQ(bob.lifecycle->ListJobs()->jobs_size(), 0);
    EXPECT_EQ(bob.reward->ListModels()->models_size(), 0);
    EXPECT_EQ(bob.lifecycle->GetDataset("demos").status().code(), absl::StatusCode::kNotFound);
    EXPECT_EQ(bob.lifecycle->DeleteDataset("demos").code(), absl::StatusCode::kNotFound);
    EXPECT_EQ(bob.lifecycle->GetJob(job->id()).status().code(), absl::StatusCode::kNotFound);
    EXPECT_EQ(bob.lifecycle->WatchJob(job->id()).status().code(), absl::StatusCode::kNotFound);
    EXPECT_EQ(bob.lifecycle->CancelJob(job->id()).status().code(), absl::StatusCode::kNotFound);
    EXPECT_EQ(bob.lifecycle->Train(Train("synth", "demos", 4)).status().code(),
              absl::StatusCode::kNotFound);
    v1::RelabelRequest relabel;
    relabel.mutable_model()->set_name("synth");
    relabel.set_dataset("demos");
    EXPECT_EQ(bob.lifecycle->Relabel(relabel).status().code(), absl::StatusCode::kNotFound);
    EXPECT_EQ(Answer(bob.lifecycle->GetJob(job->id()), job->id()),
              Answer(bob.lifecycle->GetJob("job-000099"), "job-000099"));

    // Names are per tenant: lab_b has a "demos" and a job-000001 of its own.
    auto bobs = Upload(*bob.lifecycle, "demos", 2, 40);
    ASSERT_TRUE(bobs.ok()) << bobs.status();
    EXPECT_EQ(bobs->episodes(), 2);
    EXPECT_EQ(alice.lifecycle->GetDataset("demos")->episodes(), 4);
    auto bobs_job = bob.lifecycle->Train(Train("synth", "demos", 2));
    ASSERT_TRUE(bobs_job.ok()) << bobs_job.status();
    EXPECT_EQ(bobs_job->id(), "job-000001");
    ASSERT_EQ(bob.lifecycle->WatchJob(bobs_job->id())->state(), v1::JOB_STATE_SUCCEEDED);
    EXPECT_EQ(alice.lifecycle->ListJobs()->jobs_size(), 1);
    EXPECT_EQ(alice.reward->GetModel("synth")->versions_size(), 1);
  }

  // Ownership is in the folders: a new server on them agrees.
  StopServer();
  StartServer();
  Clients alice = For(kAliceToken), bob = For(kBobToken), ops = For(kOpsToken);
  EXPECT_EQ(alice.lifecycle->GetDataset("demos")->episodes(), 4);
  EXPECT_EQ(bob.lifecycle->GetDataset("demos")->episodes(), 2);
  EXPECT_EQ(alice.lifecycle->ListJobs()->jobs_size(), 1);
  EXPECT_EQ(ops.lifecycle->ListDatasets()->datasets_size(), 0);
  EXPECT_EQ(ops.lifecycle->ListJobs()->jobs_size(), 0);
  EXPECT_EQ(ops.reward->GetModel("synth").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(TenantsTest, SessionAndJobQuotasHoldPerTenantAndJobsShareTheServersPlaces) {
  ServerOptions options = Options();
  options.tenant_quotas.max_sessions = 1;
  options.tenant_quotas.max_queued_jobs = 1;
  options.max_jobs = 1;
  StartServer(options);
  Clients ops = For(kOpsToken), alice = For(kAliceToken), bob = For(kBobToken);

  auto first = alice.reward->OpenScoreStream(testing_util::Start("tiny"));
  ASSERT_TRUE(first.ok()) << first.status();
  auto second = alice.reward->OpenScoreStream(testing_util::Start("tiny"));
  EXPECT_EQ(second.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(second.status().message(), HasSubstr("--tenant_max_sessions"));
  EXPECT_TRUE(ops.reward->OpenScoreStream(testing_util::Start("tiny")).ok());  // another tenant
  first->reset();
  absl::StatusOr<std::unique_ptr<ScoreStream>> again;
  for (int i = 0; i < 100; ++i) {  // the server sees the first stream end
    again = alice.reward->OpenScoreStream(testing_util::Start("tiny"));
    if (again.ok()) break;
    absl::SleepFor(absl::Milliseconds(20));
  }
  EXPECT_TRUE(again.ok()) << again.status();

  ASSERT_TRUE(Upload(*alice.lifecycle, "demos", 4).ok());
  ASSERT_TRUE(Upload(*bob.lifecycle, "demos", 4).ok());
  auto running = alice.lifecycle->Train(Train("long", "demos", 100000));
  ASSERT_TRUE(running.ok()) << running.status();
  auto state = [](LifecycleClient& client, const std::string& id) {
    auto job = client.GetJob(id);
    return job.ok() ? job->state() : v1::JOB_STATE_UNKNOWN;
  };
  for (int i = 0; i < 200 && state(*alice.lifecycle, running->id()) != v1::JOB_STATE_RUNNING; ++i) {
    absl::SleepFor(absl::Milliseconds(20));
  }
  ASSERT_EQ(state(*alice.lifecycle, running->id()), v1::JOB_STATE_RUNNING);
  auto waiting = alice.lifecycle->Train(Train("long", "demos", 100000));
  ASSERT_TRUE(waiting.ok()) << waiting.status();
  auto refused = alice.lifecycle->Train(Train("long", "demos", 100000));
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(refused.status().message(), HasSubstr("--tenant_max_queued_jobs"));

  // lab_b's queue is its own, but the one running place is lab_a's job's;
  // when it frees, lab_b's job runs before lab_a's next, queued earlier.
  auto bobs = bob.lifecycle->Train(Train("short", "demos", 2));
  ASSERT_TRUE(bobs.ok()) << bobs.status();
  absl::SleepFor(absl::Milliseconds(300));
  EXPECT_EQ(state(*bob.lifecycle, bobs->id()), v1::JOB_STATE_QUEUED);
  ASSERT_TRUE(alice.lifecycle->CancelJob(running->id()).ok());
  auto bobs_done = bob.lifecycle->WatchJob(bobs->id());
  ASSERT_TRUE(bobs_done.ok()) << bobs_done.status();
  EXPECT_EQ(bobs_done->state(), v1::JOB_STATE_SUCCEEDED) << bobs_done->error();
  auto next = alice.lifecycle->GetJob(waiting->id());
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_TRUE(next->started_unix_ms() == 0 || next->started_unix_ms() >= bobs_done->finished_unix_ms())
      << "lab_a's queued job started at " << next->started_unix_ms() << ", lab_b's finished at "
      << bobs_done->finished_unix_ms();
  ASSERT_TRUE(alice.lifecycle->CancelJob(waiting->id()).ok());
}

TEST_F(TenantsTest, ADatasetQuotaRefusesWhatWouldPassItAndKeepsNothingOfIt) {
  ServerOptions options = Options();
  options.tenant_quotas.max_dataset_bytes = 1;
  StartServer(options);
  Clients alice = For(kAliceToken);
  auto refused = Upload(*alice.lifecycle, "demos", 2);
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(refused.status().message(), HasSubstr("--tenant_max_dataset_bytes"));
  EXPECT_EQ(alice.lifecycle->ListDatasets()->datasets_size(), 0);
  std::vector<std::string> left;
  for (const auto& e : fs::directory_iterator(dir_ + "/data/.tenants/lab_a")) {
    left.push_back(e.path().filename().string());
  }
  EXPECT_THAT(left, ::testing::ElementsAre(".jobs"));
}

TEST_F(TenantsTest, AReplicaThatCannotMakeATenantsFolderServesItNoModelAndStarts) {
  // A scoring replica (no data root) on a repository where the tenant
  // folders cannot be made (here: ".tenants" is a file; in production a
  // read-only mount).
  fs::remove_all(models_ + "/.tenants");
  std::ofstream(models_ + "/.tenants") << "not a folder";
  ServerOptions options = Options();
  options.data_root = "";
  StartServer(options);
  Clients ops = For(kOpsToken), bob = For(kBobToken);
  auto bobs = bob.reward->ListModels();
  ASSERT_TRUE(bobs.ok()) << bobs.status();
  EXPECT_EQ(bobs->models_size(), 0);
  EXPECT_EQ(bob.reward->GetModel("tiny").status().code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(ops.reward->GetModel("tiny").ok());
}

TEST(TenantTokens, TheTokenFileGivesTenantsAndRefusesBadOnes) {
  const std::string digest = TokenDigest("t");
  auto callers = TokenAuthorizer::ParseCallers(
      absl::StrCat("a admin ", digest, "\nb score ", digest, " lab_b\n"));
  ASSERT_TRUE(callers.ok()) << callers.status();
  ASSERT_EQ(callers->size(), 2u);
  EXPECT_EQ((*callers)[0].tenant, kDefaultTenant);
  EXPECT_EQ((*callers)[1].tenant, "lab_b");
  for (const char* bad : {".hidden", "../up", "a/b"}) {
    auto parsed = TokenAuthorizer::ParseCallers(absl::StrCat("a admin ", digest, " ", bad, "\n"));
    EXPECT_EQ(parsed.status().code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(parsed.status().message(), HasSubstr("tenant")) << bad;
  }
  EXPECT_FALSE(TokenAuthorizer::ParseCallers(absl::StrCat("a admin ", digest, " x y\n")).ok());
}

}  // namespace
}  // namespace reds
