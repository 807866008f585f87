// The model lifecycle over RPC on a real RewardServer (127.0.0.1) with a data
// root: dataset upload (atomic, validated), Train and Relabel jobs (watch,
// cancel, bad options, publication of the next version), fine-tuning from a
// base version, labels (persisted, audited), and job records after a
// restart. Small synthetic data (16 x 16 frames) and a few training steps.
#include <torch/script.h>
#include <torch/torch.h>

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <iterator>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "client/lifecycle_client.h"
#include "client/frames_opencv.h"
#include "client/reward_client.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/artefact.h"
#include "model/clip_tokenizer.h"
#include "model/dataset.h"
#include "model/evaluation.h"
#include "model/file_util.h"
#include "model/relabel.h"
#include "model/reward_model.h"
#include "model/synthetic.h"
#include "nlohmann/json.hpp"
#include "server/job_manager.h"
#include "server/metrics.h"
#include "server/reward_server.h"
#include "tests/scratch_dir.h"
#include "tests/server/server_test_util.h"
#include "tests/server/synthetic_upload.h"
#include "tests/server/test_server.h"

namespace reds {
namespace {
namespace fs = std::filesystem;
using ::testing::HasSubstr;

constexpr int kSize = 16;

using testing_util::Episode;
using testing_util::Header;
using testing_util::Steps;

class LifecycleTest : public testing_util::ServerTest {
 protected:
  LifecycleTest() : ServerTest("lifecycle") {}
  void SetUp() override {
    ServerTest::SetUp();
    StartServer();
  }
  void TearDown() override {
    lifecycle_.reset();
    client_.reset();
    ServerTest::TearDown();
  }

  ServerOptions Options() override {
    ServerOptions options = testing_util::TestServerOptions(models_);
    options.address = address_;
    options.registry.policy.kind = VersionPolicy::Kind::kAll;
    options.data_root = dir_ + "/data";
    options.encoder_dir = encoder_dir_;
    options.feature_cache_dir = feature_cache_dir_;
    options.job_nice = job_nice_;
    options.train_checkpoint_every = checkpoint_every_;
    return options;
  }
  // The server with the fixture's settings, and clients of it.
  void StartServer() {
    ServerTest::StartServer(Options());
    if (server_ == nullptr) return;
    ClientOptions client_options;
    client_options.deadline = absl::Seconds(30);
    client_options.stream_deadline = absl::Seconds(300);
    client_ = RewardClient::Connect(Address(), client_options);
    lifecycle_ = LifecycleClient::Create(client_->channel(), client_options);
  }

  void Restart() {
    lifecycle_.reset();
    client_.reset();
    StopServer();
    StartServer();
  }

  // Uploads `experts` expert and `failures` suboptimal synthetic episodes.
  absl::StatusOr<v1::DatasetSummary> Upload(const std::string& name, int experts, int failures,
                                            uint64_t seed = 1) {
    auto upload = lifecycle_->BeginUpload(name);
    if (!upload.ok()) return upload.status();
    for (int i = 0; i < experts + failures; ++i) {
      SyntheticEpisode e = Episode(i >= experts, seed + i);
      absl::Status s = (*upload)->AddEpisode(Header(e.info), Steps(e));
      if (!s.ok()) return s;
    }
    return (*upload)->Commit();
  }

  v1::TrainRequest TrainRequest(const std::string& model, std::vector<std::string> datasets,
                                int steps) {
    v1::TrainRequest r;
    r.set_model(model);
    for (const auto& d : datasets) r.add_datasets(d);
    r.mutable_options()->set_preset("quick");
    r.mutable_options()->set_steps(steps);
    r.mutable_options()->set_batch_size(4);
    r.mutable_options()->set_eval_every(steps / 2 > 0 ? steps / 2 : 1);
    r.mutable_options()->set_val_fraction(0.25);
    return r;
  }

  // Submits a Train request and watches it to SUCCEEDED.
  void TrainToSuccess(const v1::TrainRequest& request) {
    auto job = lifecycle_->Train(request);
    ASSERT_TRUE(job.ok()) << job.status();
    auto done = lifecycle_->WatchJob(job->id());
    ASSERT_TRUE(done.ok()) << done.status();
    ASSERT_EQ(done->state(), v1::JOB_STATE_SUCCEEDED) << done->error();
  }

  // ScoreEpisode of one synthetic episode on `model`: answered by `version`,
  // a score for every step.
  void ExpectScoresAnEpisode(const std::string& model, int64_t version, bool suboptimal) {
    SyntheticEpisode episode = Episode(suboptimal, 50);
    v1::ScoreEpisodeRequest score;
    score.mutable_model()->set_name(model);
    score.mutable_task()->set_task(episode.info.task);
    v1::Episode* e = score.add_episodes();
    for (const v1::StepFrames& step : Steps(episode)) *e->add_steps() = step;
    auto scored = client_->ScoreEpisode(score);
    ASSERT_TRUE(scored.ok()) << scored.status();
    EXPECT_EQ(scored->model_version(), version);
    ASSERT_EQ(scored->episodes_size(), 1);
    EXPECT_EQ(scored->episodes(0).steps_size(), episode.info.num_steps);
  }

  // The server's encoder folder (used from the next start, with a feature
  // cache on disk): a frozen TorchScript image encoder (a linear map of the
  // 16 x 16 frame, frames.pt), a text tower (an embedding table, text.pt)
  // and a CLIP merges file (vocab.txt).
  void WriteEncoderFolder() {
    encoder_dir_ = dir_ + "/encoders";
    feature_cache_dir_ = dir_ + "/feature_cache";
    fs::create_directories(encoder_dir_);
    std::ofstream(encoder_dir_ + "/vocab.txt") << "#version: 0.2\nr o\nro b\nrob o\nrobo t</w>\na r\nar m</w>\n";
    auto tokenizer = ClipTokenizer::Load(encoder_dir_ + "/vocab.txt");
    ASSERT_TRUE(tokenizer.ok()) << tokenizer.status();
    torch::manual_seed(7);
    torch::jit::Module frames("FrameEncoder");
    frames.register_parameter("w", torch::randn({3 * kSize * kSize, 12}) * 0.05, false);
    frames.define("def forward(self, x):\n    return torch.matmul(x.flatten(1), self.w)\n");
    frames.save(encoder_dir_ + "/frames.pt");
    torch::jit::Module text("Text");
    text.register_parameter("table", torch::randn({tokenizer->vocab_size(), 24}), false);
    text.define("def forward(self, ids):\n    return torch.embedding(self.table, ids).mean(1)\n");
    text.save(encoder_dir_ + "/text.pt");
  }

  std::vector<std::string> DataFolders() const {
    std::vector<std::string> out;
    for (const auto& e : fs::directory_iterator(dir_ + "/data")) {
      out.push_back(e.path().filename().string());
    }
    std::sort(out.begin(), out.end());
    return out;
  }

  std::string encoder_dir_, feature_cache_dir_;  // ServerOptions of the next start
  int job_nice_ = 0;
  int checkpoint_every_ = 200;
  std::string address_ = "127.0.0.1:0";  // the next start's (a fixed port survives a restart)
  std::unique_ptr<RewardClient> client_;
  std::unique_ptr<LifecycleClient> lifecycle_;
};

TEST_F(LifecycleTest, UploadStoresTheDatasetWholeAndSummarisesIt) {
  auto summary = Upload("demos", 3, 1);
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->name(), "demos");
  EXPECT_EQ(summary->episodes(), 4);
  EXPECT_EQ(summary->frame_size(), kSize);
  EXPECT_THAT(summary->tasks(), ::testing::ElementsAre("synthetic_push"));
  EXPECT_EQ(summary->sources().at("expert"), 3);
  EXPECT_GT(summary->bytes(), 0);
  auto listed = lifecycle_->ListDatasets();
  ASSERT_TRUE(listed.ok()) << listed.status();
  ASSERT_EQ(listed->datasets_size(), 1);
  EXPECT_EQ(listed->datasets(0).steps(), summary->steps());
  auto opened = Dataset::Open(dir_ + "/data/demos");
  ASSERT_TRUE(opened.ok()) << opened.status();
  EXPECT_EQ((*opened)->num_episodes(), 4);
  // Immutable: the same name again is refused.
  EXPECT_EQ(Upload("demos", 1, 0).status().code(), absl::StatusCode::kAlreadyExists);
}

TEST_F(LifecycleTest, AnUploadWithoutCommitOrWithABadEpisodeLeavesNothing) {
  {
    auto upload = lifecycle_->BeginUpload("partial");
    ASSERT_TRUE(upload.ok());
    SyntheticEpisode e = Episode(false, 3);
    ASSERT_TRUE((*upload)->AddEpisode(Header(e.info), Steps(e)).ok());
    absl::Status aborted = (*upload)->Abort();  // half-close without UploadCommit
    EXPECT_EQ(aborted.code(), absl::StatusCode::kInvalidArgument) << aborted;
    EXPECT_THAT(aborted.message(), HasSubstr("without UploadCommit"));
  }
  {
    auto upload = lifecycle_->BeginUpload("cancelled");
    ASSERT_TRUE(upload.ok());
    SyntheticEpisode e = Episode(false, 4);
    ASSERT_TRUE((*upload)->AddEpisode(Header(e.info), Steps(e)).ok());
    // Destroyed here: the stream is cancelled.
  }
  {
    auto upload = lifecycle_->BeginUpload("bad");
    ASSERT_TRUE(upload.ok());
    SyntheticEpisode good = Episode(false, 5);
    ASSERT_TRUE((*upload)->AddEpisode(Header(good.info), Steps(good)).ok());
    SyntheticEpisode e = Episode(false, 6);
    v1::EpisodeHeader header = Header(e.info);
    header.mutable_labels()->RemoveLast();  // one label short
    absl::Status s = (*upload)->AddEpisode(header, Steps(e));
    if (s.ok()) s = (*upload)->Commit().status();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
    EXPECT_THAT(s.message(), HasSubstr("episode 1"));
  }
  for (int i = 0; i < 100 && !DataFolders().empty() && DataFolders() != std::vector<std::string>{".jobs"}; ++i) {
    absl::SleepFor(absl::Milliseconds(20));  // the cancelled stream ends asynchronously
  }
  EXPECT_EQ(DataFolders(), std::vector<std::string>{".jobs"});
  EXPECT_EQ(lifecycle_->ListDatasets()->datasets_size(), 0);
}

TEST_F(LifecycleTest, NamesThatCouldEscapeTheirFolderAreRefused) {
  for (const std::string& name : {std::string(".."), std::string("a/b"), std::string("x\0y", 3),
                                  std::string(300, 'n'), std::string(".hidden"), std::string()}) {
    absl::Status s = Upload(name, 1, 0).status();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << name.size() << " " << s;
    EXPECT_LT(s.message().size(), 400u) << "the message must not echo a long name whole";
    v1::TrainRequest r = TrainRequest(name, {"demos"}, 2);
    EXPECT_EQ(lifecycle_->Train(r).status().code(), absl::StatusCode::kInvalidArgument);
  }
  EXPECT_EQ(DataFolders(), std::vector<std::string>{".jobs"});
}

TEST_F(LifecycleTest, TheIterativeLoopOverRpc) {
  ASSERT_TRUE(Upload("demos", 4, 2).ok());
  ASSERT_TRUE(Upload("rollouts", 0, 3, /*seed=*/100).ok());

  // Train M0; watch it to the end.
  auto job = lifecycle_->Train(TrainRequest("synth", {"demos"}, 12));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_THAT(job->state(), ::testing::AnyOf(v1::JOB_STATE_QUEUED, v1::JOB_STATE_RUNNING));
  std::vector<int> steps_seen;
  auto final_job = lifecycle_->WatchJob(job->id(), [&](const v1::Job& j) {
    if (j.progress().step() > 0) steps_seen.push_back(j.progress().step());
  });
  ASSERT_TRUE(final_job.ok()) << final_job.status();
  ASSERT_EQ(final_job->state(), v1::JOB_STATE_SUCCEEDED) << final_job->error();
  EXPECT_EQ(final_job->published_version(), 1);
  EXPECT_FALSE(steps_seen.empty());
  EXPECT_EQ(steps_seen.back(), 12);
  EXPECT_TRUE(final_job->progress().validated());
  EXPECT_THAT(final_job->result_json(), HasSubstr("steps_run"));
  auto model = client_->GetModel("synth");
  ASSERT_TRUE(model.ok()) << model.status();
  EXPECT_EQ(model->default_version(), 1);

  // Relabel the rollouts with M0 into a new dataset.
  v1::RelabelRequest relabel;
  relabel.mutable_model()->set_name("synth");
  relabel.mutable_model()->set_version(1);
  relabel.set_dataset("rollouts");
  relabel.set_output_dataset("rollouts_m0");
  auto relabel_job = lifecycle_->Relabel(relabel);
  ASSERT_TRUE(relabel_job.ok()) << relabel_job.status();
  auto relabelled = lifecycle_->WatchJob(relabel_job->id());
  ASSERT_TRUE(relabelled.ok()) << relabelled.status();
  ASSERT_EQ(relabelled->state(), v1::JOB_STATE_SUCCEEDED) << relabelled->error();
  EXPECT_EQ(relabelled->model_version(), 1);
  ASSERT_EQ(relabelled->episodes_size(), 3);
  for (const v1::RelabelledEpisode& e : relabelled->episodes()) {
    EXPECT_TRUE(e.relabelled());
    EXPECT_GT(e.labels_size(), 0);
  }
  // Another failure rule (the version's stored 75th percentile, patience 1)
  // and keep: the job labels exactly as the library does with those options.
  v1::RelabelRequest ruled = relabel;
  ruled.set_output_dataset("rollouts_m0_rule");
  ruled.set_failure_rule("75/1");
  ruled.set_keep("failures");
  auto ruled_job = lifecycle_->Relabel(ruled);
  ASSERT_TRUE(ruled_job.ok()) << ruled_job.status();
  auto ruled_done = lifecycle_->WatchJob(ruled_job->id());
  ASSERT_TRUE(ruled_done.ok()) << ruled_done.status();
  ASSERT_EQ(ruled_done->state(), v1::JOB_STATE_SUCCEEDED) << ruled_done->error();
  {
    auto local_model = RewardModel::Load(models_ + "/synth/1");
    ASSERT_TRUE(local_model.ok()) << local_model.status();
    auto local_data = Dataset::Open(dir_ + "/data/rollouts");
    ASSERT_TRUE(local_data.ok()) << local_data.status();
    RelabelOptions options;
    options.keep = "failures";
    options.failure_rule = "75/1";
    auto expected = RelabelEpisodes(**local_model, **local_data, options);
    ASSERT_TRUE(expected.ok()) << expected.status();
    ASSERT_EQ(ruled_done->episodes_size(), static_cast<int>(expected->size()));
    int written = 0;
    for (int i = 0; i < ruled_done->episodes_size(); ++i) {
      const v1::RelabelledEpisode& got = ruled_done->episodes(i);
      EXPECT_EQ(std::vector<int>(got.labels().begin(), got.labels().end()), (*expected)[i].labels) << i;
      EXPECT_EQ(got.failed_from(), (*expected)[i].failed_from) << i;
      // The stored rule is at least as quick to fail as the calibrated one.
      const int calibrated = relabelled->episodes(i).failed_from();
      if (calibrated >= 0) {
        EXPECT_GE(got.failed_from(), 0) << i;
        EXPECT_LE(got.failed_from(), calibrated) << i;
      }
      written += (*expected)[i].written;
    }
    auto ruled_out = lifecycle_->GetDataset("rollouts_m0_rule");
    ASSERT_TRUE(ruled_out.ok()) << ruled_out.status();
    EXPECT_EQ(ruled_out->episodes(), written);
  }
  // A percentile the version does not store or an unknown keep: refused at
  // once, no job and no dataset.
  for (const auto& [rule, keep] : std::vector<std::pair<std::string, std::string>>{
           {"3/1", "all"}, {"75/0", "all"}, {"cursor", "some"}}) {
    v1::RelabelRequest bad = relabel;
    bad.set_output_dataset("never_written");
    bad.set_failure_rule(rule);
    bad.set_keep(keep);
    EXPECT_EQ(lifecycle_->Relabel(bad).status().code(), absl::StatusCode::kInvalidArgument) << rule << " " << keep;
    EXPECT_EQ(lifecycle_->GetDataset("never_written").status().code(), absl::StatusCode::kNotFound);
  }
  // The same rollout inline: the same labels, and nothing left on disk.
  v1::RelabelRequest inline_request;
  inline_request.mutable_model()->set_name("synth");
  inline_request.mutable_model()->set_version(1);
  SyntheticEpisode first_rollout = Episode(true, 100);
  v1::InlineEpisode* inline_episode = inline_request.add_episodes();
  *inline_episode->mutable_header() = Header(first_rollout.info);
  for (const v1::StepFrames& step : Steps(first_rollout)) *inline_episode->add_steps() = step;
  auto inline_job = lifecycle_->Relabel(inline_request);
  ASSERT_TRUE(inline_job.ok()) << inline_job.status();
  auto inline_done = lifecycle_->WatchJob(inline_job->id());
  ASSERT_TRUE(inline_done.ok());
  ASSERT_EQ(inline_done->state(), v1::JOB_STATE_SUCCEEDED) << inline_done->error();
  ASSERT_EQ(inline_done->episodes_size(), 1);
  EXPECT_EQ(std::vector<int>(inline_done->episodes(0).labels().begin(), inline_done->episodes(0).labels().end()),
            std::vector<int>(relabelled->episodes(0).labels().begin(), relabelled->episodes(0).labels().end()));
  EXPECT_EQ(inline_done->episodes(0).failed_from(), relabelled->episodes(0).failed_from());
  for (const auto& e : fs::directory_iterator(dir_ + "/data")) {
    EXPECT_EQ(e.path().filename().string().rfind(".scratch-", 0), std::string::npos) << e.path();
  }
  inline_request.set_dataset("rollouts");
  EXPECT_EQ(lifecycle_->Relabel(inline_request).status().code(), absl::StatusCode::kInvalidArgument);

  auto out = lifecycle_->GetDataset("rollouts_m0");
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->episodes(), 3);
  EXPECT_EQ(out->sources().at("relabelled"), 3);

  // Fine-tune M0 on demonstrations + relabelled rollouts: version 2.
  v1::TrainRequest fine = TrainRequest("synth", {"demos", "rollouts_m0"}, 6);
  fine.set_base_version(1);
  auto m1 = lifecycle_->Train(fine);
  ASSERT_TRUE(m1.ok()) << m1.status();
  auto m1_final = lifecycle_->WatchJob(m1->id());
  ASSERT_TRUE(m1_final.ok());
  ASSERT_EQ(m1_final->state(), v1::JOB_STATE_SUCCEEDED) << m1_final->error();
  EXPECT_EQ(m1_final->published_version(), 2);
  EXPECT_EQ(m1_final->model_version(), 1);

  // Labels: stable -> 1, canary -> 2, persisted and audited.
  ASSERT_TRUE(lifecycle_->SetLabel("synth", "stable", 1).ok());
  auto labelled = lifecycle_->SetLabel("synth", "canary", 2);
  ASSERT_TRUE(labelled.ok()) << labelled.status();
  EXPECT_EQ(labelled->labels().at("stable"), 1);
  EXPECT_EQ(labelled->labels().at("canary"), 2);
  EXPECT_EQ(lifecycle_->SetLabel("synth", "x", 99).status().code(), absl::StatusCode::kNotFound);
  // Promote: stable moves to 2, the canary label goes.
  ASSERT_TRUE(lifecycle_->SetLabel("synth", "stable", 2).ok());
  ASSERT_TRUE(lifecycle_->DeleteLabel("synth", "canary").ok());
  EXPECT_EQ(lifecycle_->DeleteLabel("synth", "canary").status().code(), absl::StatusCode::kNotFound);
  std::ifstream labels_file(models_ + "/synth/labels.json");
  nlohmann::json labels = nlohmann::json::parse(labels_file);
  EXPECT_EQ(labels, nlohmann::json({{"stable", 2}}));
  std::ifstream audit(models_ + "/synth/audit.log");
  std::string line;
  int entries = 0;
  while (std::getline(audit, line)) ++entries;
  EXPECT_EQ(entries, 4);

  // Datasets in use cannot be deleted; others can.
  auto listed = lifecycle_->ListJobs();
  ASSERT_TRUE(listed.ok());
  EXPECT_EQ(listed->jobs_size(), 5);
  EXPECT_TRUE(lifecycle_->DeleteDataset("rollouts").ok());
  EXPECT_EQ(lifecycle_->DeleteDataset("rollouts").code(), absl::StatusCode::kNotFound);

  // After a restart: labels, versions and finished jobs are still there.
  Restart();
  auto after = client_->GetModel("synth");
  ASSERT_TRUE(after.ok()) << after.status();
  EXPECT_EQ(after->labels().at("stable"), 2);
  auto jobs = lifecycle_->ListJobs();
  ASSERT_TRUE(jobs.ok());
  ASSERT_EQ(jobs->jobs_size(), 5);
  for (const v1::Job& j : jobs->jobs()) EXPECT_EQ(j.state(), v1::JOB_STATE_SUCCEEDED);
}

TEST_F(LifecycleTest, TrainsAFailureHeadWhoseSignalAndOnsetTheVersionKeeps) {
  ASSERT_TRUE(Upload("demos", 4, 2).ok());
  v1::TrainRequest r = TrainRequest("synth", {"demos"}, 6);
  r.mutable_options()->set_failure_head(true);
  r.mutable_options()->set_failure_signal("head");
  r.mutable_options()->set_failure_contrastive("off");
  r.mutable_options()->set_failure_onset("peak");
  auto job = lifecycle_->Train(r);
  ASSERT_TRUE(job.ok()) << job.status();
  auto done = lifecycle_->WatchJob(job->id());
  ASSERT_TRUE(done.ok()) << done.status();
  ASSERT_EQ(done->state(), v1::JOB_STATE_SUCCEEDED) << done->error();
  auto manifest = ReadModelManifest(models_ + "/synth/1");
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_TRUE(manifest->architecture.failure_head);
  EXPECT_EQ(manifest->inference.failure_signal, "head");
  EXPECT_EQ(manifest->training.value("failure_contrastive", ""), "off");
  for (const TaskInfo& task : manifest->tasks) {
    EXPECT_EQ(task.failure_signal, FailureSignal::kHead);
    EXPECT_EQ(task.failure_onset, FailureOnset::kPeak);
  }
  v1::TrainRequest onset = TrainRequest("synth", {"demos"}, 6);
  onset.mutable_options()->set_failure_onset("soon");
  EXPECT_EQ(lifecycle_->Train(onset).status().code(), absl::StatusCode::kInvalidArgument);
  // The head signal without a head, or an unknown signal: refused on request.
  v1::TrainRequest headless = TrainRequest("synth", {"demos"}, 6);
  headless.mutable_options()->set_failure_signal("head");
  EXPECT_EQ(lifecycle_->Train(headless).status().code(), absl::StatusCode::kInvalidArgument);
  v1::TrainRequest unknown = TrainRequest("synth", {"demos"}, 6);
  unknown.mutable_options()->set_failure_signal("vibes");
  EXPECT_EQ(lifecycle_->Train(unknown).status().code(), absl::StatusCode::kInvalidArgument);
  v1::TrainRequest contrastive = TrainRequest("synth", {"demos"}, 6);
  contrastive.mutable_options()->set_failure_contrastive("both");
  EXPECT_EQ(lifecycle_->Train(contrastive).status().code(), absl::StatusCode::kInvalidArgument);
}

// Pre-trained towers named by file: a frozen TorchScript image encoder (a
// linear map of the 16 x 16 frame), a text tower (an embedding table) and a
// CLIP merges file in the server's encoder folder. The job trains on them
// (features cached on disk), the version carries copies and serves.
TEST_F(LifecycleTest, TrainsOnPretrainedTowersOfTheEncoderFolderAndServesThem) {
  ASSERT_TRUE(Upload("demos", 4, 2).ok());
  v1::TrainRequest request = TrainRequest("towers", {"demos"}, 6);
  v1::TrainingOptions* o = request.mutable_options();
  o->set_encoder_file("frames.pt");
  o->set_encoder_input_size(kSize);
  o->set_encoder_normalisation("none");
  o->set_text_encoder_file("text.pt");
  o->set_tokenizer_file("vocab.txt");
  // A server without an encoder folder takes no encoder file.
  EXPECT_EQ(lifecycle_->Train(request).status().code(), absl::StatusCode::kFailedPrecondition);

  ASSERT_NO_FATAL_FAILURE(WriteEncoderFolder());
  Restart();

  // Names outside the folder, files not in it, incomplete pairs: refused.
  auto refused = [&](void (*change)(v1::TrainingOptions*)) {
    v1::TrainRequest r = request;
    change(r.mutable_options());
    return lifecycle_->Train(r).status();
  };
  absl::Status s = refused([](v1::TrainingOptions* x) { x->set_encoder_file("../models/frames.pt"); });
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
  s = refused([](v1::TrainingOptions* x) { x->set_encoder_file("clip.pt"); });
  EXPECT_EQ(s.code(), absl::StatusCode::kNotFound) << s;
  EXPECT_THAT(s.message(), HasSubstr("clip.pt"));
  EXPECT_THAT(s.message(), ::testing::Not(HasSubstr(encoder_dir_)));  // no server path
  s = refused([](v1::TrainingOptions* x) { x->clear_tokenizer_file(); });
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
  s = refused([](v1::TrainingOptions* x) {
    x->clear_encoder_file();
    x->set_encoder("torchscript");
  });
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
  s = refused([](v1::TrainingOptions* x) { x->set_encoder_pooling("max"); });
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;

  ASSERT_NO_FATAL_FAILURE(TrainToSuccess(request));
  auto manifest = ReadModelManifest(models_ + "/towers/1");
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_EQ(manifest->architecture.encoder, "torchscript");
  EXPECT_EQ(manifest->architecture.text_encoder, "torchscript");
  EXPECT_EQ(manifest->architecture.text_dim, 24);
  // Copies in the artefact: the version does not depend on the folder.
  for (const std::string& file : {manifest->architecture.encoder_path,
                                  manifest->architecture.text_encoder_path,
                                  manifest->architecture.text_vocab_path}) {
    EXPECT_FALSE(fs::path(file).is_absolute()) << file;
    EXPECT_TRUE(fs::exists(fs::path(models_ + "/towers/1") / file)) << file;
  }
  // The job kept the frames' features on disk.
  int64_t feature_files = 0;
  for (const auto& e : fs::recursive_directory_iterator(feature_cache_dir_)) {
    feature_files += e.path().extension() == ".f32";
  }
  EXPECT_GT(feature_files, 0);

  // A restarted server without the folder loads the version from its copies.
  fs::remove_all(encoder_dir_);
  encoder_dir_.clear();
  Restart();
  ExpectScoresAnEpisode("towers", 1, /*suboptimal=*/false);
}

// A baseline (the ORIL-style discriminator) trains over RPC into an ordinary
// version that the server scores; an unknown method is refused on request.
TEST_F(LifecycleTest, ABaselineMethodTrainsAndServes) {
  ASSERT_TRUE(Upload("demos", 4, 2).ok());
  v1::TrainRequest request = TrainRequest("oril", {"demos"}, 6);
  request.mutable_options()->set_method("viper");
  EXPECT_EQ(lifecycle_->Train(request).status().code(), absl::StatusCode::kInvalidArgument);
  request.mutable_options()->set_method("discriminator");
  ASSERT_NO_FATAL_FAILURE(TrainToSuccess(request));
  auto manifest = ReadModelManifest(models_ + "/oril/1");
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_EQ(manifest->training.value("method", ""), "discriminator");
  EXPECT_EQ(manifest->training.value("reward_loss", ""), "discriminator");
  EXPECT_FALSE(manifest->architecture.use_subtask_embedding);
  ExpectScoresAnEpisode("oril", 1, /*suboptimal=*/true);
}

// A training option given over RPC (here grad_clip) reaches the job, its
// manifest and its recorded request; a bad value is refused on request,
// naming the option.
TEST_F(LifecycleTest, ATrainingOptionGivenOverRpcReachesTheJob) {
  ASSERT_TRUE(Upload("demos", 4, 2).ok());
  v1::TrainRequest bad = TrainRequest("clipped", {"demos"}, 4);
  bad.mutable_options()->set_grad_clip(-1);
  absl::Status refused = lifecycle_->Train(bad).status();
  EXPECT_EQ(refused.code(), absl::StatusCode::kInvalidArgument) << refused;
  EXPECT_THAT(refused.message(), HasSubstr("grad_clip must be >= 0"));

  v1::TrainRequest request = TrainRequest("clipped", {"demos"}, 4);
  request.mutable_options()->set_grad_clip(0.5);
  auto job = lifecycle_->Train(request);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(nlohmann::json::parse(job->request_json())["options"]["grad_clip"], 0.5);
  auto done = lifecycle_->WatchJob(job->id());
  ASSERT_TRUE(done.ok()) << done.status();
  ASSERT_EQ(done->state(), v1::JOB_STATE_SUCCEEDED) << done->error();
  auto manifest = ReadModelManifest(models_ + "/clipped/1");
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_EQ(manifest->training.value("grad_clip", -1.0), 0.5);
  // 0: no clipping (a clip to norm 0 would zero every gradient).
  request.mutable_options()->set_grad_clip(0);
  ASSERT_NO_FATAL_FAILURE(TrainToSuccess(request));
  manifest = ReadModelManifest(models_ + "/clipped/2");
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_EQ(manifest->training.value("grad_clip", -1.0), 0.0);
}

// The niceness of every thread of this process (/proc/self/task/*/stat,
// the 19th field).
std::vector<int> ThreadNices() {
  std::vector<int> nices;
  for (const auto& task : fs::directory_iterator("/proc/self/task")) {
    std::ifstream in(task.path() / "stat");
    std::string stat((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    const size_t close = stat.rfind(')');
    if (close == std::string::npos) continue;
    std::istringstream fields(stat.substr(close + 2));  // from field 3, the state
    std::string field;
    for (int i = 3; i <= 19 && (fields >> field); ++i) {
      if (i == 19) nices.push_back(std::stoi(field));
    }
  }
  return nices;
}

TEST_F(LifecycleTest, ATrainingJobRunsAtTheServersJobNiceAndEverythingElseDoesNot) {
  const int base = getpriority(PRIO_PROCESS, 0);
  if (base > 12) GTEST_SKIP() << "the tests already run at nice " << base;
  job_nice_ = 7;
  Restart();
  ASSERT_TRUE(Upload("demos", 3, 1).ok());
  auto job = lifecycle_->Train(TrainRequest("synth", {"demos"}, 100000));
  ASSERT_TRUE(job.ok()) << job.status();
  for (int i = 0; i < 500; ++i) {
    auto now = lifecycle_->GetJob(job->id());
    if (now.ok() && now->progress().step() > 0) break;
    absl::SleepFor(absl::Milliseconds(20));
  }
  const std::vector<int> nices = ThreadNices();
  ASSERT_TRUE(lifecycle_->CancelJob(job->id()).ok());
  ASSERT_TRUE(lifecycle_->WatchJob(job->id()).ok());
  const auto at = [&nices](int nice) { return std::count(nices.begin(), nices.end(), nice); };
  EXPECT_GE(at(base + 7), 1) << "no thread runs the job at nice " << base + 7;
  // The scoring, gRPC and test threads keep the process's priority.
  EXPECT_GE(at(base), 3);
  EXPECT_EQ(at(base) + at(base + 7), static_cast<long>(nices.size()));
}

TEST_F(LifecycleTest, ACancelledJobAndAJobWithBadOptionsPublishNothing) {
  ASSERT_TRUE(Upload("demos", 3, 1).ok());
  v1::TrainRequest bad = TrainRequest("synth", {"demos"}, 10);
  bad.mutable_options()->set_preset("fastest");
  EXPECT_EQ(lifecycle_->Train(bad).status().code(), absl::StatusCode::kInvalidArgument);
  v1::TrainRequest bad_lr = TrainRequest("synth", {"demos"}, 10);
  bad_lr.mutable_options()->set_lr(-1);
  EXPECT_EQ(lifecycle_->Train(bad_lr).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(lifecycle_->Train(TrainRequest("synth", {"nope"}, 10)).status().code(),
            absl::StatusCode::kNotFound);
  v1::TrainRequest no_base = TrainRequest("synth", {"demos"}, 10);
  no_base.set_base_version(7);
  EXPECT_EQ(lifecycle_->Train(no_base).status().code(), absl::StatusCode::kNotFound);

  auto job = lifecycle_->Train(TrainRequest("synth", {"demos"}, 100000));
  ASSERT_TRUE(job.ok()) << job.status();
  // While it runs, its dataset cannot be deleted.
  absl::Status in_use = lifecycle_->DeleteDataset("demos");
  EXPECT_EQ(in_use.code(), absl::StatusCode::kFailedPrecondition) << in_use;
  EXPECT_THAT(in_use.message(), HasSubstr(job->id()));
  for (int i = 0; i < 500; ++i) {
    auto now = lifecycle_->GetJob(job->id());
    if (now.ok() && now->progress().step() > 0) break;
    absl::SleepFor(absl::Milliseconds(20));
  }
  auto cancelled = lifecycle_->CancelJob(job->id());
  ASSERT_TRUE(cancelled.ok()) << cancelled.status();
  auto final_job = lifecycle_->WatchJob(job->id());
  ASSERT_TRUE(final_job.ok());
  EXPECT_EQ(final_job->state(), v1::JOB_STATE_CANCELLED);
  EXPECT_EQ(final_job->published_version(), 0);
  EXPECT_EQ(lifecycle_->CancelJob(job->id()).status().code(), absl::StatusCode::kFailedPrecondition);
  // Nothing in the model folder: no version, no staging folder.
  std::error_code ec;
  std::vector<std::string> left;
  for (fs::directory_iterator it(models_ + "/synth", ec), end; !ec && it != end; it.increment(ec)) {
    left.push_back(it->path().filename().string());
  }
  EXPECT_TRUE(left.empty()) << ::testing::PrintToString(left);
  EXPECT_TRUE(lifecycle_->DeleteDataset("demos").ok());
  EXPECT_EQ(lifecycle_->GetJob("job-999999").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(LifecycleTest, ACanaryAtTenPercentOverAThousandSessionsThenPromoteAndRollBack) {
  testing_util::WriteVersion(models_, "tiny", 1, /*seed=*/1);
  testing_util::WriteVersion(models_, "tiny", 2, /*seed=*/2);
  ASSERT_TRUE(server_->registry().PollNow().ok());
  ASSERT_TRUE(lifecycle_->SetLabel("tiny", "stable", 1).ok());
  auto split = lifecycle_->StartCanary("tiny", 2, 0.1);
  ASSERT_TRUE(split.ok()) << split.status();
  EXPECT_DOUBLE_EQ(split->canary_share(), 0.1);
  auto versions_of = [this](int sessions, const std::string& routing_key) {
    std::map<int64_t, int> count;
    for (int i = 0; i < sessions; ++i) {
      v1::SessionStart start = testing_util::Start("tiny");
      start.set_routing_key(routing_key);
      auto stream = client_->OpenScoreStream(start);
      EXPECT_TRUE(stream.ok()) << stream.status();
      if (!stream.ok()) break;
      ++count[(*stream)->started().model_version()];
      EXPECT_TRUE((*stream)->Close().ok());
    }
    return count;
  };
  std::map<int64_t, int> count = versions_of(1000, "");
  EXPECT_EQ(count[1] + count[2], 1000);
  EXPECT_NEAR(count[2] / 1000.0, 0.1, 0.03) << count[2] << " canary sessions";
  // /metrics counts the sessions per version.
  const std::string metrics = server_->metrics().Render();
  EXPECT_THAT(metrics, HasSubstr(absl::StrCat("reds_sessions_by_version_total{tenant=\"default\",model=\"tiny\",version=\"2\"} ",
                                              count[2])));
  EXPECT_THAT(metrics, HasSubstr(absl::StrCat("reds_sessions_by_version_total{tenant=\"default\",model=\"tiny\",version=\"1\"} ",
                                              count[1])));
  // One routing key (e.g. a robot) always gets the same version.
  std::map<int64_t, int> sticky = versions_of(20, "robot-7");
  EXPECT_EQ(sticky.size(), 1u);
  // A session keeps its version for its whole life, even across a promotion.
  auto pinned = client_->OpenScoreStream(testing_util::Start("tiny", 1));
  ASSERT_TRUE(pinned.ok());
  auto promoted = lifecycle_->Promote("tiny");
  ASSERT_TRUE(promoted.ok()) << promoted.status();
  EXPECT_EQ(promoted->labels().at("stable"), 2);
  EXPECT_EQ(promoted->labels().count("canary"), 0u);
  EXPECT_EQ(promoted->canary_share(), 0);
  auto step = (*pinned)->Step(testing_util::ToProto(
      testing_util::RandomEpisode(1, 2, 16, 3)[0], {"front", "wrist"}, false));
  ASSERT_TRUE(step.ok()) << step.status();
  EXPECT_EQ(step->model_version(), 1);
  // Roll back: stable names version 1 again, persisted across a restart.
  ASSERT_TRUE(lifecycle_->Rollback("tiny").ok());
  pinned->reset();
  Restart();
  auto model = client_->GetModel("tiny");
  ASSERT_TRUE(model.ok());
  EXPECT_EQ(model->labels().at("stable"), 1);
  EXPECT_EQ(model->previous_labels().at("stable"), 2);
  v1::SessionStart stable = testing_util::Start("tiny");
  stable.mutable_model()->set_label("stable");
  auto stream = client_->OpenScoreStream(stable);
  ASSERT_TRUE(stream.ok());
  EXPECT_EQ((*stream)->started().model_version(), 1);
}

// Polls GetJob until `done` holds for it (at most ~20 s).
template <typename Predicate>
absl::StatusOr<v1::Job> PollJob(LifecycleClient& client, const std::string& id, Predicate done) {
  absl::StatusOr<v1::Job> job;
  for (int i = 0; i < 1000; ++i) {
    job = client.GetJob(id);
    if (!job.ok() || done(*job)) return job;
    absl::SleepFor(absl::Milliseconds(20));
  }
  return job;
}

TEST_F(LifecycleTest, ATrainingJobStoppedByAShutdownContinuesFromItsCheckpointAfterTheRestart) {
  checkpoint_every_ = 5;
  Restart();
  address_ = absl::StrCat("127.0.0.1:", server_->port());  // the restart below keeps the port
  ASSERT_TRUE(Upload("demos", 3, 1).ok());
  auto job = lifecycle_->Train(TrainRequest("synth", {"demos"}, 60));
  ASSERT_TRUE(job.ok()) << job.status();
  // A watcher of its own channel follows the job across the restart.
  absl::StatusOr<v1::Job> followed;
  std::vector<v1::JobState> seen;
  struct JoinOnExit {
    std::thread& thread;
    ~JoinOnExit() {
      if (thread.joinable()) thread.join();
    }
  };
  std::thread watcher([&] {
    ClientOptions options;
    options.job_reconnect = absl::Seconds(60);
    auto watching = LifecycleClient::Create(MakeChannel(address_, options), options);
    followed = watching->WatchJob(job->id(), [&](const v1::Job& j) {
      if (seen.empty() || seen.back() != j.state()) seen.push_back(j.state());
    });
  });
  JoinOnExit join_watcher{watcher};
  const fs::path checkpoint = fs::path(dir_) / "data/.jobs/checkpoints" / job->id();
  auto running = PollJob(*lifecycle_, job->id(), [&](const v1::Job& j) {
    return j.progress().step() >= 12 && fs::exists(checkpoint / "checkpoint.json");
  });
  ASSERT_TRUE(running.ok()) << running.status();
  ASSERT_GE(running->progress().step(), 12);
  ASSERT_TRUE(fs::exists(checkpoint / "checkpoint.json"));

  // A shutdown stops it; the next start queues it again and it continues
  // from its last checkpoint to a published version.
  Restart();
  watcher.join();
  ASSERT_TRUE(followed.ok()) << followed.status();
  EXPECT_EQ(followed->state(), v1::JOB_STATE_SUCCEEDED) << followed->error();
  EXPECT_EQ(followed->restarts(), 1);
  // (Without following it would have ended with the broken stream or the
  // job FAILED interrupted.)
  EXPECT_EQ(seen.back(), v1::JOB_STATE_SUCCEEDED);
  auto done = lifecycle_->WatchJob(job->id());
  ASSERT_TRUE(done.ok()) << done.status();
  ASSERT_EQ(done->state(), v1::JOB_STATE_SUCCEEDED) << done->error();
  EXPECT_EQ(done->restarts(), 1);
  EXPECT_FALSE(done->interrupted());
  EXPECT_EQ(done->published_version(), 1);
  auto manifest = ReadModelManifest(models_ + "/synth/1");
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_EQ(manifest->training.at("steps_run"), 60);
  ASSERT_TRUE(manifest->training.contains("resumed_at"));
  const int resumed_at = manifest->training.at("resumed_at").at(0).get<int>();
  EXPECT_GE(resumed_at, 10);
  EXPECT_EQ(resumed_at % 5, 0);
  EXPECT_FALSE(fs::exists(checkpoint));  // the version supersedes it
  ExpectScoresAnEpisode("synth", 1, false);

  // A cancelled job will never go on: its checkpoint goes with it.
  auto cancelled = lifecycle_->Train(TrainRequest("synth", {"demos"}, 100000));
  ASSERT_TRUE(cancelled.ok()) << cancelled.status();
  const fs::path cancelled_checkpoint = fs::path(dir_) / "data/.jobs/checkpoints" / cancelled->id();
  ASSERT_TRUE(PollJob(*lifecycle_, cancelled->id(), [&](const v1::Job&) {
                return fs::exists(cancelled_checkpoint / "checkpoint.json");
              }).ok());
  ASSERT_TRUE(fs::exists(cancelled_checkpoint / "checkpoint.json"));
  ASSERT_TRUE(lifecycle_->CancelJob(cancelled->id()).ok());
  auto ended = lifecycle_->WatchJob(cancelled->id());
  ASSERT_TRUE(ended.ok());
  EXPECT_EQ(ended->state(), v1::JOB_STATE_CANCELLED);
  EXPECT_FALSE(fs::exists(cancelled_checkpoint));
  // And after a restart it stays cancelled.
  Restart();
  EXPECT_EQ(lifecycle_->GetJob(cancelled->id())->state(), v1::JOB_STATE_CANCELLED);
  EXPECT_EQ(lifecycle_->GetJob(cancelled->id())->restarts(), 0);
}

// A server killed while a job trained leaves the job's version reservation
// on disk (a shutdown releases it). The job, queued again by the next start,
// used to reserve the next number and publish version 2, leaving version 1
// a gap and its marker for ever; it now takes its own marker's number again,
// while a marker of any other holder is still skipped.
TEST_F(LifecycleTest, AJobQueuedAgainAfterAKillPublishesTheVersionItHadReserved) {
  checkpoint_every_ = 5;
  Restart();
  ASSERT_TRUE(Upload("demos", 3, 1).ok());
  auto job = lifecycle_->Train(TrainRequest("synth", {"demos"}, 40));
  ASSERT_TRUE(job.ok()) << job.status();
  const fs::path checkpoint = fs::path(dir_) / "data/.jobs/checkpoints" / job->id();
  auto running = PollJob(*lifecycle_, job->id(), [&](const v1::Job& j) {
    return j.progress().step() >= 6 && fs::exists(checkpoint / "checkpoint.json");
  });
  ASSERT_TRUE(running.ok()) << running.status();
  const fs::path marker = fs::path(models_) / "synth/.reserved-1";
  ASSERT_TRUE(fs::exists(marker / "owner"));
  const std::string owner = ReadFile((marker / "owner").string()).value_or("");
  EXPECT_EQ(owner, fs::absolute(checkpoint).lexically_normal().string());
  lifecycle_.reset();
  client_.reset();
  StopServer();
  // What a kill leaves: the marker, its owner and a half-written version in
  // it; and another holder's marker above it.
  fs::create_directories(marker / "version");
  ASSERT_TRUE(WriteFile((marker / "owner").string(), owner).ok());
  ASSERT_TRUE(WriteFile((marker / "version/partial").string(), "x").ok());
  fs::create_directories(fs::path(models_) / "synth/.reserved-2");
  ASSERT_TRUE(WriteFile((fs::path(models_) / "synth/.reserved-2/owner").string(), "another").ok());
  StartServer();
  auto done = lifecycle_->WatchJob(job->id());
  ASSERT_TRUE(done.ok()) << done.status();
  ASSERT_EQ(done->state(), v1::JOB_STATE_SUCCEEDED) << done->error();
  EXPECT_EQ(done->restarts(), 1);
  EXPECT_EQ(done->published_version(), 1);
  EXPECT_TRUE(fs::exists(fs::path(models_) / "synth/1/manifest.json"));
  EXPECT_FALSE(fs::exists(fs::path(models_) / "synth/1/partial"));
  EXPECT_FALSE(fs::exists(marker));
  // The other holder's number is skipped by a new job.
  TrainToSuccess(TrainRequest("synth", {"demos"}, 2));
  EXPECT_TRUE(fs::exists(fs::path(models_) / "synth/3/manifest.json"));
  EXPECT_TRUE(fs::exists(fs::path(models_) / "synth/.reserved-2"));
}

// Issue 42: a Train request for 0 steps was accepted and published the
// untrained network as a new version.
// Issue 42: two servers publishing to one repository reserved version
// numbers in memory only, so both trained into version 1 of a model and the
// second replaced the first. The reservation is on disk now: two servers,
// each with its own data root, train the same model at the same time into
// versions 1 and 2, and neither replaces the other's.
TEST_F(LifecycleTest, TwoServersPublishingToOneModelNeverTakeTheSameVersion) {
  ServerOptions second_options = Options();
  second_options.data_root = dir_ + "/data2";
  auto second = RewardServer::Start(second_options);
  ASSERT_TRUE(second.ok()) << second.status();
  ClientOptions client_options;
  client_options.deadline = absl::Seconds(30);
  client_options.stream_deadline = absl::Seconds(300);
  auto second_client = RewardClient::Connect(testing_util::AddressOf(**second), client_options);
  auto second_lifecycle = LifecycleClient::Create(second_client->channel(), client_options);
  ASSERT_TRUE(Upload("demos", 3, 1).ok());
  std::swap(lifecycle_, second_lifecycle);
  ASSERT_TRUE(Upload("demos", 3, 1, /*seed=*/7).ok());  // other episodes: another model
  std::swap(lifecycle_, second_lifecycle);
  auto first_job = lifecycle_->Train(TrainRequest("shared", {"demos"}, 6));
  auto second_job = second_lifecycle->Train(TrainRequest("shared", {"demos"}, 6));
  ASSERT_TRUE(first_job.ok()) << first_job.status();
  ASSERT_TRUE(second_job.ok()) << second_job.status();
  auto first_done = lifecycle_->WatchJob(first_job->id());
  auto second_done = second_lifecycle->WatchJob(second_job->id());
  ASSERT_TRUE(first_done.ok() && second_done.ok());
  ASSERT_EQ(first_done->state(), v1::JOB_STATE_SUCCEEDED) << first_done->error();
  ASSERT_EQ(second_done->state(), v1::JOB_STATE_SUCCEEDED) << second_done->error();
  std::set<int64_t> versions = {first_done->published_version(), second_done->published_version()};
  EXPECT_EQ(versions, (std::set<int64_t>{1, 2}));
  // Each version is the one its server trained (the data digests differ)
  // and whole; no reservation is left.
  auto digest_of = [&](int64_t version) {
    auto manifest = ReadModelManifest(absl::StrCat(models_, "/shared/", version));
    return manifest.ok() ? manifest->data_digest : std::string("unreadable");
  };
  const std::string d1 = digest_of(first_done->published_version());
  const std::string d2 = digest_of(second_done->published_version());
  EXPECT_NE(d1, d2);
  EXPECT_NE(d1, "unreadable");
  EXPECT_NE(d2, "unreadable");
  for (const auto& entry : fs::directory_iterator(models_ + "/shared")) {
    EXPECT_NE(entry.path().filename().string().rfind(".reserved-", 0), 0u) << entry.path();
  }
  // A third reservation skips a number another server holds on disk.
  fs::create_directory(models_ + "/shared/.reserved-3");
  TrainToSuccess(TrainRequest("shared", {"demos"}, 2));
  EXPECT_TRUE(fs::exists(models_ + "/shared/4/manifest.json"));
  EXPECT_FALSE(fs::exists(models_ + "/shared/3"));
  second_lifecycle.reset();
  second_client.reset();
  second->reset();
}

TEST_F(LifecycleTest, ATrainRequestForNoStepsIsRefusedAndPublishesNothing) {
  ASSERT_TRUE(Upload("demos", 3, 1).ok());
  for (int steps : {0, -1}) {
    v1::TrainRequest request = TrainRequest("synth", {"demos"}, 4);
    request.mutable_options()->set_steps(steps);
    absl::StatusOr<v1::Job> refused = lifecycle_->Train(request);
    EXPECT_EQ(refused.status().code(), absl::StatusCode::kInvalidArgument) << steps;
    EXPECT_THAT(refused.status().message(), HasSubstr("steps")) << refused.status();
  }
  auto jobs = lifecycle_->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  EXPECT_EQ(jobs->jobs_size(), 0);
  EXPECT_FALSE(fs::exists(models_ + "/synth"));
  ASSERT_TRUE(server_->registry().PollNow().ok());
  EXPECT_EQ(client_->GetModel("synth").status().code(), absl::StatusCode::kNotFound);
}

// Issue 42: refused Train requests used up job ids (the first job accepted
// after 17 refusals was job-000018).
TEST_F(LifecycleTest, RefusedRequestsTakeNoJobId) {
  ASSERT_TRUE(Upload("demos", 3, 1).ok());
  ASSERT_TRUE(Upload("rollouts", 0, 1, /*seed=*/100).ok());
  auto refuse_trains = [&] {
    v1::TrainRequest bad_preset = TrainRequest("synth", {"demos"}, 2);
    bad_preset.mutable_options()->set_preset("fastest");
    EXPECT_EQ(lifecycle_->Train(bad_preset).status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(lifecycle_->Train(TrainRequest("synth", {"nope"}, 2)).status().code(),
              absl::StatusCode::kNotFound);
    EXPECT_EQ(lifecycle_->Train(TrainRequest("synth", {"demos"}, 0)).status().code(),
              absl::StatusCode::kInvalidArgument);
    v1::TrainRequest no_base = TrainRequest("synth", {"demos"}, 2);
    no_base.set_base_version(7);
    EXPECT_EQ(lifecycle_->Train(no_base).status().code(), absl::StatusCode::kNotFound);
  };
  refuse_trains();
  auto first = lifecycle_->Train(TrainRequest("synth", {"demos"}, 2));
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_EQ(first->id(), "job-000001");
  auto first_done = lifecycle_->WatchJob(first->id());
  ASSERT_TRUE(first_done.ok()) << first_done.status();
  ASSERT_EQ(first_done->state(), v1::JOB_STATE_SUCCEEDED) << first_done->error();

  // Relabel requests refused before and after the dataset is pinned.
  refuse_trains();
  v1::RelabelRequest relabel;
  relabel.mutable_model()->set_name("synth");
  relabel.set_dataset("rollouts");
  v1::RelabelRequest bad_rule = relabel;
  bad_rule.set_failure_rule("3/1");
  EXPECT_EQ(lifecycle_->Relabel(bad_rule).status().code(), absl::StatusCode::kInvalidArgument);
  v1::RelabelRequest no_dataset = relabel;
  no_dataset.set_dataset("nope");
  EXPECT_EQ(lifecycle_->Relabel(no_dataset).status().code(), absl::StatusCode::kNotFound);
  v1::RelabelRequest taken_output = relabel;
  taken_output.set_output_dataset("demos");
  EXPECT_EQ(lifecycle_->Relabel(taken_output).status().code(), absl::StatusCode::kAlreadyExists);
  v1::RelabelRequest no_model = relabel;
  no_model.mutable_model()->set_name("nope");
  EXPECT_EQ(lifecycle_->Relabel(no_model).status().code(), absl::StatusCode::kNotFound);
  auto second = lifecycle_->Relabel(relabel);
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_EQ(second->id(), "job-000002");
  ASSERT_TRUE(lifecycle_->WatchJob(second->id()).ok());
  // A refused request pinned nothing for long: the datasets can go.
  auto listed = lifecycle_->ListJobs();
  ASSERT_TRUE(listed.ok());
  EXPECT_EQ(listed->jobs_size(), 2);
  EXPECT_TRUE(lifecycle_->DeleteDataset("rollouts").ok());
}

// Issue 42: a WatchJob open at shutdown ended UNAVAILABLE with RUNNING as its
// last message instead of saying that the job was interrupted.
TEST_F(LifecycleTest, AWatchOpenAtShutdownEndsWithTheJobInterrupted) {
  ASSERT_TRUE(Upload("demos", 3, 1).ok());
  auto job = lifecycle_->Train(TrainRequest("synth", {"demos"}, 100000));
  ASSERT_TRUE(job.ok()) << job.status();
  ASSERT_TRUE(PollJob(*lifecycle_, job->id(), [](const v1::Job& j) {
                return j.state() == v1::JOB_STATE_RUNNING;
              }).ok());
  // A watcher that does not follow the job across restarts sees how the
  // stream ends.
  ClientOptions options;
  options.job_reconnect = absl::ZeroDuration();
  options.stream_deadline = absl::Seconds(120);
  auto watching = LifecycleClient::Create(client_->channel(), options);
  absl::Notification first_message;
  absl::StatusOr<v1::Job> last;
  std::vector<v1::Job> messages;
  std::thread watcher([&] {
    last = watching->WatchJob(job->id(), [&](const v1::Job& j) {
      messages.push_back(j);
      if (!first_message.HasBeenNotified()) first_message.Notify();
    });
  });
  ASSERT_TRUE(first_message.WaitForNotificationWithTimeout(absl::Seconds(30)));
  server_->Shutdown(absl::Seconds(1));
  watcher.join();
  ASSERT_TRUE(last.ok()) << last.status();
  EXPECT_EQ(last->state(), v1::JOB_STATE_FAILED);
  EXPECT_TRUE(last->interrupted());
  EXPECT_THAT(last->error(), HasSubstr("server shut down"));
  ASSERT_FALSE(messages.empty());
  EXPECT_EQ(messages.back().state(), v1::JOB_STATE_FAILED);
  EXPECT_TRUE(messages.back().interrupted());
}

// Everything the server answered in one test: each message and status as
// text, for a search.
class Answers {
 public:
  void Add(const std::string& what, const google::protobuf::Message& message) {
    answers_.emplace_back(what, message.Utf8DebugString());
    // The JSON documents also as they parse (escaped characters resolved).
    std::vector<std::string> documents;
    if (const auto* status = dynamic_cast<const v1::ModelStatus*>(&message)) {
      for (const v1::VersionStatus& v : status->versions()) documents.push_back(v.manifest_json());
    }
    if (const auto* list = dynamic_cast<const v1::ListModelsResponse*>(&message)) {
      for (const v1::ModelStatus& m : list->models()) {
        for (const v1::VersionStatus& v : m.versions()) documents.push_back(v.manifest_json());
      }
    }
    if (const auto* job = dynamic_cast<const v1::Job*>(&message)) {
      documents = {job->request_json(), job->result_json()};
    }
    for (const std::string& d : documents) {
      if (d.empty()) continue;
      nlohmann::json parsed = nlohmann::json::parse(d, nullptr, false);
      EXPECT_FALSE(parsed.is_discarded()) << what << ": " << d;
      answers_.emplace_back(what + " (JSON)", parsed.dump());
    }
  }
  void Add(const std::string& what, const absl::Status& status) {
    answers_.emplace_back(what, status.ToString());
  }
  template <typename T>
  void Add(const std::string& what, const absl::StatusOr<T>& answer) {
    if (answer.ok()) {
      Add(what, *answer);
    } else {
      Add(what, answer.status());
    }
  }
  size_t size() const { return answers_.size(); }

  // Fails for each answer that holds one of `needles`.
  void ExpectNone(const std::vector<std::string>& needles) const {
    for (const auto& [what, text] : answers_) {
      for (const std::string& needle : needles) {
        EXPECT_EQ(text.find(needle), std::string::npos)
            << what << " names the server's " << needle << ":\n" << text.substr(0, 4000);
      }
    }
  }

 private:
  std::vector<std::pair<std::string, std::string>> answers_;
};

// Issue 42: the manifest of a Train-made version named the data root and the
// job's folder (training.checkpoint_dir), a fine-tuned one its parent's
// folder (training.init_model), a feature-cache one the cache folder. New
// versions record none of them; manifests already on disk are scrubbed when
// served; and no answer of any service names a server folder.
TEST_F(LifecycleTest, NoAnswerOfAnyServiceNamesAServerFolder) {
  ASSERT_NO_FATAL_FAILURE(WriteEncoderFolder());
  Restart();
  Answers answers;
  const std::string repository = models_, data = dir_ + "/data";
  auto summary = Upload("demos", 4, 2);
  answers.Add("UploadEpisodes", summary);
  ASSERT_TRUE(summary.ok()) << summary.status();
  answers.Add("UploadEpisodes rollouts", Upload("rollouts", 0, 2, /*seed=*/100));
  // Train, watching every message; `base` > 0 fine-tunes.
  auto train = [&](v1::TrainRequest request) {
    auto job = lifecycle_->Train(request);
    answers.Add("Train " + request.model(), job);
    ASSERT_TRUE(job.ok()) << job.status();
    auto done = lifecycle_->WatchJob(job->id(), [&](const v1::Job& j) { answers.Add("WatchJob", j); });
    answers.Add("WatchJob (last)", done);
    ASSERT_TRUE(done.ok()) << done.status();
    ASSERT_EQ(done->state(), v1::JOB_STATE_SUCCEEDED) << done->error();
  };
  ASSERT_NO_FATAL_FAILURE(train(TrainRequest("synth", {"demos"}, 2)));
  v1::TrainRequest fine = TrainRequest("synth", {"demos"}, 2);
  fine.set_base_version(1);
  ASSERT_NO_FATAL_FAILURE(train(fine));
  v1::TrainRequest frozen = TrainRequest("frozen", {"demos"}, 2);  // features cached on disk
  frozen.mutable_options()->set_encoder_file("frames.pt");
  frozen.mutable_options()->set_encoder_input_size(kSize);
  frozen.mutable_options()->set_encoder_normalisation("none");
  ASSERT_NO_FATAL_FAILURE(train(frozen));
  v1::TrainRequest text = TrainRequest("text", {"demos"}, 2);  // a TorchScript text tower
  text.mutable_options()->set_text_encoder_file("text.pt");
  text.mutable_options()->set_tokenizer_file("vocab.txt");
  ASSERT_NO_FATAL_FAILURE(train(text));
  int64_t feature_files = 0;
  for (const auto& e : fs::recursive_directory_iterator(feature_cache_dir_)) {
    feature_files += e.path().extension() == ".f32";
  }
  EXPECT_GT(feature_files, 0);

  // New manifests on disk: no folder of the server, the parent by name.
  for (const char* version : {"synth/1", "synth/2", "frozen/1", "text/1"}) {
    std::ifstream in(repository + "/" + version + "/manifest.json");
    const std::string text_on_disk((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    EXPECT_EQ(text_on_disk.find(dir_), std::string::npos) << version;
    const nlohmann::json manifest = nlohmann::json::parse(text_on_disk);
    EXPECT_FALSE(manifest["training"].contains("checkpoint_dir")) << version;
    EXPECT_FALSE(manifest["training"].contains("frozen_feature_cache_dir")) << version;
  }
  auto fine_tuned = ReadModelManifest(repository + "/synth/2");
  ASSERT_TRUE(fine_tuned.ok()) << fine_tuned.status();
  EXPECT_EQ(fine_tuned->training.value("parent", nlohmann::json()),
            nlohmann::json({{"model", "synth"}, {"version", 1}}));
  EXPECT_FALSE(fine_tuned->training.contains("init_model"));

  // A manifest written before this rule, with the server's paths in it, and
  // a version that does not load.
  fs::create_directories(repository + "/legacy");
  fs::copy(repository + "/synth/1", repository + "/legacy/1", fs::copy_options::recursive);
  {
    std::ifstream in(repository + "/legacy/1/manifest.json");
    nlohmann::json old = nlohmann::json::parse(in);
    in.close();
    old["training"]["checkpoint_dir"] = data + "/.jobs/checkpoints/job-000001";
    old["training"]["frozen_feature_cache_dir"] = feature_cache_dir_;
    old["training"]["init_model"] = repository + "/synth/1";
    old["training"]["data"] = data + "/demos";
    std::ofstream(repository + "/legacy/1/manifest.json") << old.dump(2);
  }
  fs::create_directories(repository + "/broken/1");
  std::ofstream(repository + "/broken/1/manifest.json") << "{";
  server_->registry().PollNow().IgnoreError();  // (the broken version fails)

  // Relabelling, a cancelled job, the admin calls.
  v1::RelabelRequest relabel;
  relabel.mutable_model()->set_name("synth");
  relabel.mutable_model()->set_version(1);
  relabel.set_dataset("rollouts");
  relabel.set_output_dataset("rollouts_m0");
  auto relabel_job = lifecycle_->Relabel(relabel);
  answers.Add("Relabel", relabel_job);
  ASSERT_TRUE(relabel_job.ok()) << relabel_job.status();
  answers.Add("WatchJob relabel", lifecycle_->WatchJob(relabel_job->id(), [&](const v1::Job& j) {
    answers.Add("WatchJob relabel", j);
  }));
  auto long_job = lifecycle_->Train(TrainRequest("synth", {"demos"}, 100000));
  ASSERT_TRUE(long_job.ok()) << long_job.status();
  answers.Add("GetJob running", PollJob(*lifecycle_, long_job->id(), [](const v1::Job& j) {
                return j.state() == v1::JOB_STATE_RUNNING;
              }));
  answers.Add("DeleteDataset in use", lifecycle_->DeleteDataset("demos"));
  answers.Add("CancelJob", lifecycle_->CancelJob(long_job->id()));
  answers.Add("WatchJob cancelled", lifecycle_->WatchJob(long_job->id()));
  answers.Add("CancelJob ended", lifecycle_->CancelJob(long_job->id()));
  answers.Add("SetLabel", lifecycle_->SetLabel("synth", "stable", 1));
  answers.Add("StartCanary", lifecycle_->StartCanary("synth", 2, 0.5));
  answers.Add("Promote", lifecycle_->Promote("synth"));
  answers.Add("Rollback", lifecycle_->Rollback("synth"));
  answers.Add("SetLabel", lifecycle_->SetLabel("legacy", "old", 1));
  answers.Add("DeleteLabel", lifecycle_->DeleteLabel("legacy", "old"));
  answers.Add("SetLabel unready", lifecycle_->SetLabel("broken", "x", 1));

  // Scoring every version.
  SyntheticEpisode episode = Episode(false, 50);
  for (const auto& [model, version] : std::vector<std::pair<std::string, int64_t>>{
           {"synth", 1}, {"synth", 2}, {"frozen", 1}, {"text", 1}, {"legacy", 1}}) {
    v1::ScoreEpisodeRequest score;
    score.mutable_model()->set_name(model);
    score.mutable_model()->set_version(version);
    score.mutable_task()->set_task(episode.info.task);
    v1::Episode* e = score.add_episodes();
    for (const v1::StepFrames& step : Steps(episode)) *e->add_steps() = step;
    auto scored = client_->ScoreEpisode(score);
    answers.Add("ScoreEpisode " + model, scored);
    EXPECT_TRUE(scored.ok()) << model << " " << scored.status();
    v1::InferSubtaskRequest infer;
    *infer.mutable_model() = score.model();
    *infer.mutable_task() = score.task();
    *infer.add_frames() = Steps(episode)[0];
    answers.Add("InferSubtask " + model, client_->InferSubtask(infer));
    v1::SessionStart start = testing_util::Start(model, version);
    *start.mutable_task() = score.task();
    auto stream = client_->OpenScoreStream(start);
    ASSERT_TRUE(stream.ok()) << stream.status();
    answers.Add("SessionStarted " + model, (*stream)->started());
    answers.Add("Score step", (*stream)->Step(Steps(episode)[0]));
    answers.Add("Score reset", (*stream)->Reset());
    answers.Add("Score close", (*stream)->Close());
  }
  answers.Add("Score broken", client_->OpenScoreStream(testing_util::Start("broken", 1)).status());
  answers.Add("Score unknown", client_->OpenScoreStream(testing_util::Start("nope")).status());

  // Every read of every service.
  auto models = client_->ListModels();
  answers.Add("ListModels", models);
  ASSERT_TRUE(models.ok()) << models.status();
  int served_manifests = 0;
  for (const v1::ModelStatus& m : models->models()) {
    answers.Add("GetModel " + m.name(), client_->GetModel(m.name()));
    for (const v1::VersionStatus& v : m.versions()) {
      if (v.state() != v1::VERSION_STATE_READY) continue;
      ++served_manifests;
      const nlohmann::json manifest = nlohmann::json::parse(v.manifest_json());
      EXPECT_FALSE(manifest["training"].contains("checkpoint_dir")) << m.name();
      EXPECT_FALSE(manifest["training"].contains("frozen_feature_cache_dir")) << m.name();
      if (m.name() == "legacy") {
        EXPECT_EQ(manifest["training"]["init_model"], "synth/1");
        EXPECT_EQ(manifest["training"]["data"], "demos");
      }
    }
  }
  EXPECT_EQ(served_manifests, 5);
  answers.Add("GetModel unknown", client_->GetModel("nope"));
  auto datasets = lifecycle_->ListDatasets();
  answers.Add("ListDatasets", datasets);
  ASSERT_TRUE(datasets.ok());
  for (const v1::DatasetSummary& d : datasets->datasets()) {
    answers.Add("GetDataset " + d.name(), lifecycle_->GetDataset(d.name()));
  }
  answers.Add("GetDataset unknown", lifecycle_->GetDataset("nope"));
  auto jobs = lifecycle_->ListJobs();
  answers.Add("ListJobs", jobs);
  ASSERT_TRUE(jobs.ok());
  EXPECT_EQ(jobs->jobs_size(), 6);
  for (const v1::Job& j : jobs->jobs()) {
    answers.Add("GetJob " + j.id(), lifecycle_->GetJob(j.id()));
    answers.Add("WatchJob " + j.id(), lifecycle_->WatchJob(j.id()));
  }
  // Refusals that name files or folders of the server.
  v1::TrainRequest missing = frozen;
  missing.mutable_options()->set_encoder_file("clip.pt");
  answers.Add("Train missing encoder", lifecycle_->Train(missing));
  v1::TrainRequest escaping = frozen;
  escaping.mutable_options()->set_encoder_file("../models/frames.pt");
  answers.Add("Train escaping encoder", lifecycle_->Train(escaping));
  answers.Add("GetJob unknown", lifecycle_->GetJob("job-999999"));
  answers.Add("DeleteDataset", lifecycle_->DeleteDataset("rollouts_m0"));
  answers.Add("DeleteDataset unknown", lifecycle_->DeleteDataset("rollouts_m0"));

  // The folders, as given and as the file system names them.
  std::vector<std::string> needles = {dir_, repository, data, data + "/.jobs", encoder_dir_,
                                      feature_cache_dir_, fs::path(dir_).filename().string()};
  std::error_code ec;
  const std::string canonical = fs::canonical(dir_, ec).string();
  if (!ec && canonical != dir_) needles.push_back(canonical);
  for (const v1::Job& j : jobs->jobs()) needles.push_back(data + "/.jobs/checkpoints/" + j.id());
  EXPECT_GT(answers.size(), 100u);
  answers.ExpectNone(needles);
}

// A fresh folder for one JobManager test's records.
std::string FreshJobDir(const std::string& name) { return testing_dirs::ScratchDir(name); }

TEST(JobManagerTest, AJobThatWasRunningWhenTheServerDiedIsFailedAfterARestart) {
  const std::string dir = FreshJobDir("reds_jobs");
  fs::create_directories(dir);
  JobRecord running;
  running.id = "job-000007";
  running.spec.kind = "train";
  running.spec.model = "m";
  running.state = JobState::kRunning;
  std::ofstream(dir + "/job-000007.json") << JobRecordToJson(running).dump();
  JobManagerOptions options;
  options.dir = dir;
  auto manager = JobManager::Create(options);
  ASSERT_TRUE(manager.ok()) << manager.status();
  auto record = (*manager)->Get("job-000007");
  ASSERT_TRUE(record.ok());
  EXPECT_EQ(record->state, JobState::kFailed);
  EXPECT_THAT(record->error, HasSubstr("server restarted"));
  // New ids continue after the highest one on disk.
  auto next = (*manager)->Submit(JobSpec{"train", "m", {}, 0, "", {}},
                                 [](JobContext&) -> absl::StatusOr<JobOutcome> { return JobOutcome(); });
  ASSERT_TRUE(next.ok());
  EXPECT_EQ(next->id, "job-000008");
  manager->reset();
  fs::remove_all(dir);
}

JobWork Succeeds(int64_t version) {
  return [version](JobContext&) -> absl::StatusOr<JobOutcome> {
    JobOutcome outcome;
    outcome.published_version = version;
    return outcome;
  };
}

// Waits (at most ~10 s) until job `id` is in a final state.
JobRecord AwaitEnd(JobManager& manager, const std::string& id) {
  for (int i = 0; i < 2000 && !IsFinal(manager.Get(id)->state); ++i) absl::SleepFor(absl::Milliseconds(5));
  return *manager.Get(id);
}

TEST(JobManagerTest, ARefusedSubmissionTakesNoIdAndPrepareSeesTheIdTheJobGets) {
  const std::string dir = testing_dirs::ScratchDir("jobs_ids");
  JobManagerOptions options;
  options.dir = dir;
  options.max_queued = 1;
  auto manager = JobManager::Create(options);
  ASSERT_TRUE(manager.ok()) << manager.status();
  std::vector<std::string> prepared;
  auto refuse = [&prepared](const std::string& id) -> absl::StatusOr<JobWork> {
    prepared.push_back(id);
    return absl::InvalidArgumentError("bad request");
  };
  auto accept = [&prepared](const std::string& id) -> absl::StatusOr<JobWork> {
    prepared.push_back(id);
    return Succeeds(1);
  };
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ((*manager)->SubmitPrepared(JobSpec{"train", "m", {}, 0, "", {}}, refuse).status().code(),
              absl::StatusCode::kInvalidArgument);
  }
  auto first = (*manager)->SubmitPrepared(JobSpec{"train", "m", {}, 0, "", {}}, accept);
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_EQ(first->id, "job-000001");
  EXPECT_EQ(prepared, std::vector<std::string>(4, "job-000001"));
  AwaitEnd(**manager, first->id);
  EXPECT_EQ((*manager)->SubmitPrepared(JobSpec{"train", "m", {}, 0, "", {}}, refuse).status().code(),
            absl::StatusCode::kInvalidArgument);
  auto second = (*manager)->Submit(JobSpec{"train", "m", {}, 0, "", {}}, Succeeds(2));
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_EQ(second->id, "job-000002");
  EXPECT_EQ((*manager)->List().size(), 2u);
  // After a stop nothing is prepared.
  (*manager)->Stop();
  prepared.clear();
  EXPECT_EQ((*manager)->SubmitPrepared(JobSpec{"train", "m", {}, 0, "", {}}, accept).status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_TRUE(prepared.empty());
}

TEST(JobManagerTest, InterruptedJobsAreOfferedOnceAndRunAgainOrStayFailedWithTheReason) {
  const std::string dir = FreshJobDir("reds_jobs_resume");
  fs::create_directories(dir);
  auto write = [&dir](const std::string& id, const std::string& kind, JobState state, int restarts) {
    JobRecord r;
    r.id = id;
    r.spec.kind = kind;
    r.spec.model = "m";
    r.state = state;
    r.restarts = restarts;
    std::ofstream(dir + "/" + id + ".json") << JobRecordToJson(r).dump();
  };
  write("job-000001", "train", JobState::kRunning, 0);
  write("job-000002", "relabel", JobState::kQueued, 0);
  write("job-000003", "train", JobState::kFailed, 0);      // failed on its own: not interrupted
  write("job-000004", "train", JobState::kRunning, 3);     // run again three times already
  JobManagerOptions options;
  options.dir = dir;
  auto manager = JobManager::Create(options);
  ASSERT_TRUE(manager.ok()) << manager.status();
  for (const char* id : {"job-000001", "job-000002", "job-000004"}) {
    EXPECT_EQ((*manager)->Get(id)->state, JobState::kFailed) << id;
    EXPECT_TRUE((*manager)->Get(id)->interrupted) << id;
  }
  EXPECT_FALSE((*manager)->Get("job-000003")->interrupted);

  std::vector<std::string> offered;
  auto rebuild = [&offered](const JobRecord& r) -> absl::StatusOr<JobWork> {
    offered.push_back(r.id);
    if (r.spec.kind != "train") return absl::FailedPreconditionError("only training jobs go on");
    return Succeeds(9);
  };
  EXPECT_EQ((*manager)->ResumeInterrupted(rebuild, 3), std::vector<std::string>{"job-000001"});
  EXPECT_EQ(offered, (std::vector<std::string>{"job-000001", "job-000002"}));
  const JobRecord resumed = AwaitEnd(**manager, "job-000001");
  EXPECT_EQ(resumed.state, JobState::kSucceeded);
  EXPECT_EQ(resumed.outcome.published_version, 9);
  EXPECT_EQ(resumed.restarts, 1);
  EXPECT_TRUE(resumed.error.empty()) << resumed.error;
  const JobRecord refused = *(*manager)->Get("job-000002");
  EXPECT_EQ(refused.state, JobState::kFailed);
  EXPECT_THAT(refused.error, HasSubstr("not resumed: only training jobs go on"));
  EXPECT_THAT((*manager)->Get("job-000004")->error, HasSubstr("3 times already"));

  // The next start offers nothing: each interruption is offered once.
  manager->reset();
  manager = JobManager::Create(options);
  ASSERT_TRUE(manager.ok());
  offered.clear();
  EXPECT_TRUE((*manager)->ResumeInterrupted(rebuild, 3).empty());
  EXPECT_TRUE(offered.empty()) << ::testing::PrintToString(offered);
  EXPECT_EQ((*manager)->Get("job-000001")->restarts, 1);
  manager->reset();
  fs::remove_all(dir);
}

TEST(JobManagerTest, AShutdownMarksItsJobsInterruptedAndTheNextStartRunsThemOldestFirst) {
  const std::string dir = FreshJobDir("reds_jobs_shutdown");
  JobManagerOptions options;
  options.dir = dir;
  options.max_jobs = 1;
  auto manager = JobManager::Create(options);
  ASSERT_TRUE(manager.ok());
  std::atomic<bool> saw_shutdown{false};
  auto running = (*manager)->Submit(JobSpec{"train", "m", {}, 0, "", {}},
                                    [&](JobContext& c) -> absl::StatusOr<JobOutcome> {
                                      while (!c.cancelled()) absl::SleepFor(absl::Milliseconds(2));
                                      saw_shutdown = c.shutting_down();
                                      return absl::CancelledError("training cancelled");
                                    });
  auto queued = (*manager)->Submit(JobSpec{"train", "m", {}, 0, "", {}}, Succeeds(1));
  ASSERT_TRUE(running.ok() && queued.ok());
  for (int i = 0; i < 2000 && (*manager)->Get(running->id)->state != JobState::kRunning; ++i) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  manager->reset();  // Stop
  EXPECT_TRUE(saw_shutdown);

  manager = JobManager::Create(options);
  ASSERT_TRUE(manager.ok());
  for (const std::string& id : {running->id, queued->id}) {
    const JobRecord r = *(*manager)->Get(id);
    EXPECT_EQ(r.state, JobState::kFailed) << id;
    EXPECT_TRUE(r.interrupted) << id;
    EXPECT_THAT(r.error, HasSubstr("server shut down")) << id;
  }
  std::mutex mu;
  std::vector<std::string> ran;
  auto rebuild = [&](const JobRecord& r) -> absl::StatusOr<JobWork> {
    const std::string id = r.id;
    return JobWork([&, id](JobContext& c) -> absl::StatusOr<JobOutcome> {
      EXPECT_FALSE(c.shutting_down());
      std::lock_guard<std::mutex> lock(mu);
      ran.push_back(id);
      return JobOutcome();
    });
  };
  EXPECT_EQ((*manager)->ResumeInterrupted(rebuild, 3).size(), 2u);
  EXPECT_EQ(AwaitEnd(**manager, running->id).state, JobState::kSucceeded);
  EXPECT_EQ(AwaitEnd(**manager, queued->id).state, JobState::kSucceeded);
  std::lock_guard<std::mutex> lock(mu);
  EXPECT_EQ(ran, (std::vector<std::string>{running->id, queued->id}));
  manager->reset();
  fs::remove_all(dir);
}

int ThisThreadsNice() { return getpriority(PRIO_PROCESS, static_cast<id_t>(syscall(SYS_gettid))); }

TEST(JobManagerTest, AJobRunsBelowTheServersPriorityAndTheThreadsItStartsInheritIt) {
  const std::string dir = FreshJobDir("reds_jobs_nice");
  JobManagerOptions options;
  options.dir = dir;
  options.nice = 5;
  auto manager = JobManager::Create(options);
  ASSERT_TRUE(manager.ok()) << manager.status();
  const int server_nice = ThisThreadsNice();
  if (server_nice > 14) GTEST_SKIP() << "the tests already run at nice " << server_nice;
  const int expected = server_nice + 5;
  std::mutex mu;
  std::set<int> worker_nices;   // LibTorch's intra-op (OpenMP) workers
  int job_nice = -100, started_nice = -100;
  absl::Notification done;
  auto job = (*manager)->Submit(
      JobSpec{"train", "m", {}, 0, "", {}}, [&](JobContext&) -> absl::StatusOr<JobOutcome> {
        job_nice = ThisThreadsNice();
        std::thread([&] { started_nice = ThisThreadsNice(); }).join();
        at::set_num_threads(2);
        at::parallel_for(0, 64, 1, [&](int64_t, int64_t) {
          std::lock_guard<std::mutex> lock(mu);
          worker_nices.insert(ThisThreadsNice());
        });
        done.Notify();
        return JobOutcome();
      });
  ASSERT_TRUE(job.ok());
  ASSERT_TRUE(done.WaitForNotificationWithTimeout(absl::Seconds(30)));
  EXPECT_EQ(job_nice, expected);
  EXPECT_EQ(started_nice, expected);
  EXPECT_EQ(worker_nices, std::set<int>{expected});
  // The server's own threads keep their priority.
  EXPECT_EQ(ThisThreadsNice(), server_nice);
  manager->reset();
  fs::remove_all(dir);

  options.nice = 20;
  EXPECT_EQ(JobManager::Create(options).status().code(), absl::StatusCode::kInvalidArgument);
  options.nice = -1;
  EXPECT_EQ(JobManager::Create(options).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(JobManagerTest, JobsQueueBehindMaxJobsAndAQueuedJobCancelsAtOnce) {
  const std::string dir = FreshJobDir("reds_jobs_q");
  JobManagerOptions options;
  options.dir = dir;
  options.max_jobs = 1;
  auto manager = JobManager::Create(options);
  ASSERT_TRUE(manager.ok());
  absl::Notification release;
  auto first = (*manager)->Submit(JobSpec{"train", "m", {}, 0, "", {}},
                                  [&release](JobContext& c) -> absl::StatusOr<JobOutcome> {
                                    while (!release.HasBeenNotified() && !c.cancelled()) {
                                      absl::SleepFor(absl::Milliseconds(5));
                                    }
                                    return JobOutcome();
                                  });
  auto second = (*manager)->Submit(JobSpec{"train", "m", {}, 0, "", {}},
                                   [](JobContext&) -> absl::StatusOr<JobOutcome> { return JobOutcome(); });
  ASSERT_TRUE(first.ok() && second.ok());
  for (int i = 0; i < 200 && (*manager)->Get(first->id)->state != JobState::kRunning; ++i) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  EXPECT_EQ((*manager)->Get(first->id)->state, JobState::kRunning);
  EXPECT_EQ((*manager)->Get(second->id)->state, JobState::kQueued);
  auto cancelled = (*manager)->Cancel(second->id);
  ASSERT_TRUE(cancelled.ok());
  EXPECT_EQ(cancelled->state, JobState::kCancelled);
  release.Notify();
  for (int i = 0; i < 200 && (*manager)->Get(first->id)->state != JobState::kSucceeded; ++i) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  EXPECT_EQ((*manager)->Get(first->id)->state, JobState::kSucceeded);
  manager->reset();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace reds
