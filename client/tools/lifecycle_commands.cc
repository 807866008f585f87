#include "client/tools/lifecycle_commands.h"

#include <cmath>
#include <cstdio>
#include <iostream>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "client/frames_opencv.h"
#include "client/lifecycle_client.h"
#include "client/reward_client.h"
#include "model/dataset.h"

ABSL_FLAG(std::string, dataset, "", "Dataset name on the server (upload, relabel, delete-dataset).");
ABSL_FLAG(std::string, data, "", "upload: the local dataset folder to upload (docs/DATASET_FORMAT.md).");
ABSL_FLAG(std::string, datasets, "", "train: comma-separated server datasets to train on together.");
ABSL_FLAG(std::string, preset, "quick", "train: quick, reference or paper (docs/TRAINING.md).");
ABSL_FLAG(int, steps, 0, "train: training steps; 0 = the preset's.");
ABSL_FLAG(int, batch, 0, "train: batch size; 0 = the preset's.");
ABSL_FLAG(int64_t, seed, -1, "train: random seed; -1 = the preset's (0).");
ABSL_FLAG(std::string, cameras, "", "train: comma-separated cameras; empty = every camera of the data.");
ABSL_FLAG(std::string, calibration, "", "train: validation, fixed or paper; empty = validation.");
ABSL_FLAG(std::string, failure_signal, "",
          "train: what the cursor watches for failure: similarity, reward, head or auto; empty = "
          "the server's default (similarity).");
ABSL_FLAG(bool, failure_head, false, "train: add a failure head (docs/TRAINING.md).");
ABSL_FLAG(std::string, failure_contrastive, "",
          "train: separate or off (failed windows in the contrastive loss); empty = separate.");
ABSL_FLAG(std::string, method, "",
          "train: reds or a baseline (regression, no_progressive, no_transformer, video_only, "
          "discriminator, ranking); empty = reds.");
ABSL_FLAG(std::string, anchor_sampling, "",
          "train: frames or subtask (how anchor windows are drawn, docs/TRAINING.md "
          "\"Samples\"); empty = frames.");
ABSL_FLAG(std::string, train_precision, "",
          "train: fp32 or bf16 (the training step's convolutions and matrix products in "
          "bfloat16; pays on CPUs with AVX-512 BF16, docs/TRAINING.md); empty = fp32.");
ABSL_FLAG(std::string, encoder_file, "",
          "train: a TorchScript image tower in the server's --encoder_dir (docs/ENCODERS.md).");
ABSL_FLAG(std::string, encoder_pooling, "", "train: tokens, cls or mean; empty = tokens.");
ABSL_FLAG(int, encoder_input_size, 0, "train: the image tower's input size; 0 = 224.");
ABSL_FLAG(std::string, encoder_normalisation, "", "train: clip or none; empty = clip.");
ABSL_FLAG(std::string, text_encoder_file, "",
          "train: a TorchScript text tower in the server's --encoder_dir (with --tokenizer_file).");
ABSL_FLAG(std::string, tokenizer_file, "", "train: a CLIP merges file in the server's --encoder_dir.");
ABSL_FLAG(int64_t, base_version, 0, "train: fine-tune from this version of --model; 0 = from scratch.");
ABSL_FLAG(std::string, output_dataset, "", "relabel: write the relabelled episodes as this new dataset.");
ABSL_FLAG(std::string, keep, "", "relabel: all or failures (only detected failure phases); empty = all.");
ABSL_FLAG(std::string, failure_rule, "",
          "relabel: cursor (the version's calibrated rule) or Q/P (stored score percentile Q, "
          "patience P), either optionally followed by +outcome (each rollout's recorded success overrides "
          "the rule, e.g. cursor+outcome); empty = cursor.");
ABSL_FLAG(std::string, job, "", "watch, cancel: the job id (job-NNNNNN).");
ABSL_FLAG(double, share, 0.1, "canary: the share of new sessions sent to the canary version.");
ABSL_FLAG(bool, no_wait, false, "train, relabel: print the job id and return without watching.");

namespace reds {
namespace {

constexpr int kOk = 0;
constexpr int kRpc = 1;
constexpr int kUsage = 2;

int Usage(const std::string& message) {
  std::cerr << "reds-client: " << message << " (see reds-client --help)\n";
  return kUsage;
}

int Rpc(const std::string& what, const absl::Status& status) {
  std::cerr << "reds-client: " << what << " failed: " << absl::StatusCodeToString(status.code())
            << ": " << status.message() << "\n";
  return kRpc;
}

const char* JobStateText(v1::JobState state) {
  switch (state) {
    case v1::JOB_STATE_QUEUED: return "QUEUED";
    case v1::JOB_STATE_RUNNING: return "RUNNING";
    case v1::JOB_STATE_SUCCEEDED: return "SUCCEEDED";
    case v1::JOB_STATE_FAILED: return "FAILED";
    case v1::JOB_STATE_CANCELLED: return "CANCELLED";
    default: return "UNKNOWN";
  }
}

std::string Duration(double seconds) {
  const int s = static_cast<int>(std::lround(std::max(0.0, seconds)));
  return absl::StrFormat("%d:%02d:%02d", s / 3600, (s / 60) % 60, s % 60);
}

// One progress line (rewritten in place on a terminal).
std::string ProgressLine(const v1::Job& job) {
  const v1::JobProgress& p = job.progress();
  if (job.kind() == "relabel") {
    return absl::StrFormat("%s %s  episodes %d/%d", job.id(), JobStateText(job.state()),
                           p.episodes_done(), p.episodes_total());
  }
  const int width = 24;
  const int filled = p.total_steps() > 0 ? width * p.step() / p.total_steps() : 0;
  std::string bar = std::string(filled, '#') + std::string(width - filled, '.');
  std::string line = absl::StrFormat("%s %s [%s] step %d/%d", job.id(), JobStateText(job.state()),
                                     bar, p.step(), p.total_steps());
  if (p.step() > 0) {
    absl::StrAppendFormat(&line, "  loss %.4f (epic %.4f prog %.4f con %.4f)  %.2f steps/s  ETA %s",
                          p.loss(), p.epic(), p.progressive(), p.contrastive(),
                          p.steps_per_second(), Duration(p.eta_seconds()));
  }
  if (p.validated()) {
    absl::StrAppendFormat(&line, "  val EPIC %.3f precision %.1f%% (step %d)", p.val_epic(),
                          100.0 * p.val_precision(), p.validated_step());
  }
  return line;
}

int Watch(LifecycleClient& client, const std::string& id) {
  const bool tty = isatty(fileno(stderr));
  absl::StatusOr<v1::Job> final_job = client.WatchJob(id, [tty](const v1::Job& job) {
    std::cerr << (tty ? "\r\033[K" : "") << ProgressLine(job) << (tty ? "" : "\n") << std::flush;
  });
  if (tty) std::cerr << "\n";
  if (!final_job.ok()) return Rpc("WatchJob", final_job.status());
  const v1::Job& job = *final_job;
  std::cout << "job " << job.id() << " " << JobStateText(job.state());
  if (job.state() == v1::JOB_STATE_SUCCEEDED && job.kind() == "train") {
    std::cout << ": published model " << job.model() << " version " << job.published_version();
  }
  if (job.state() == v1::JOB_STATE_SUCCEEDED && job.kind() == "relabel") {
    std::cout << ": " << job.result_json();
    if (!job.output_dataset().empty()) std::cout << ", wrote dataset " << job.output_dataset();
  }
  if (!job.error().empty()) std::cout << ": " << job.error();
  std::cout << "\n";
  if (job.kind() == "relabel") {
    for (const v1::RelabelledEpisode& e : job.episodes()) {
      if (!e.relabelled()) continue;
      const int last = e.labels_size() > 0 ? e.labels(e.labels_size() - 1) : -1;
      std::cout << absl::StrFormat("  %s  %d steps  last subtask %d  %s\n", e.id(), e.labels_size(),
                                   last,
                                   e.failed_from() >= 0 ? absl::StrCat("failed from step ", e.failed_from())
                                                        : std::string("no failure"));
    }
  }
  return job.state() == v1::JOB_STATE_SUCCEEDED ? kOk : kRpc;
}

int RunUpload(LifecycleClient& client, const CliContext& cli) {
  const std::string dir = absl::GetFlag(FLAGS_data);
  const std::string name = absl::GetFlag(FLAGS_dataset);
  if (dir.empty() || name.empty()) return Usage("upload needs --data DIR and --dataset NAME");
  absl::StatusOr<std::unique_ptr<Dataset>> data = Dataset::Open(dir);
  if (!data.ok()) return Usage(absl::StrCat("cannot read ", dir, ": ", data.status().ToString()));
  absl::StatusOr<std::unique_ptr<DatasetUpload>> upload = client.BeginUpload(name);
  if (!upload.ok()) return Rpc("UploadEpisodes", upload.status());
  for (int i = 0; i < (*data)->num_episodes(); ++i) {
    const Episode& episode = (*data)->episode(i);
    const EpisodeInfo& info = episode.info();
    v1::EpisodeHeader h;
    h.set_task(info.task);
    for (const auto& x : info.instructions) h.add_instructions(x);
    for (const auto& c : info.cameras) h.add_cameras(c);
    h.set_num_steps(info.num_steps);
    for (int l : info.labels) h.add_labels(l);
    if (info.failed_from >= 0) h.set_failed_from(info.failed_from);
    h.set_success(info.success);
    h.set_source(EpisodeSourceName(info.source));
    for (float d : info.dense_reward) h.add_dense_reward(d);
    std::vector<v1::StepFrames> steps(static_cast<size_t>(info.num_steps));
    for (int t = 0; t < info.num_steps; ++t) {
      for (size_t c = 0; c < info.cameras.size(); ++c) {
        absl::StatusOr<cv::Mat> frame = episode.LoadFrame(static_cast<int>(c), t);
        if (!frame.ok()) return Usage(frame.status().ToString());
        *steps[t].add_frames() = cli.png ? PngFrame(*frame, info.cameras[c]) : RawFrame(*frame, info.cameras[c]);
      }
    }
    absl::Status sent = (*upload)->AddEpisode(h, steps);
    if (!sent.ok()) return Rpc("UploadEpisodes", sent);
    std::cerr << absl::StrFormat("\ruploaded %d/%d episodes", i + 1, (*data)->num_episodes()) << std::flush;
  }
  std::cerr << "\n";
  absl::StatusOr<v1::DatasetSummary> summary = (*upload)->Commit();
  if (!summary.ok()) return Rpc("UploadEpisodes", summary.status());
  std::cout << absl::StrFormat("dataset %s: %d episodes, %d steps, %d bytes, tasks %s\n",
                               summary->name(), summary->episodes(), summary->steps(),
                               summary->bytes(), absl::StrJoin(summary->tasks(), ","));
  return kOk;
}

int RunDatasets(LifecycleClient& client) {
  absl::StatusOr<v1::ListDatasetsResponse> list = client.ListDatasets();
  if (!list.ok()) return Rpc("ListDatasets", list.status());
  if (list->datasets_size() == 0) std::cout << "no datasets\n";
  for (const v1::DatasetSummary& d : list->datasets()) {
    std::map<std::string, int> sources(d.sources().begin(), d.sources().end());
    std::vector<std::string> parts;
    for (const auto& [s, n] : sources) parts.push_back(absl::StrCat(s, "=", n));
    std::cout << absl::StrFormat("%s  %d episodes (%s)  %d steps  %dx%d  cameras %s  tasks %s  %.1f MB%s\n",
                                 d.name(), d.episodes(), absl::StrJoin(parts, ", "), d.steps(),
                                 d.frame_size(), d.frame_size(), absl::StrJoin(d.cameras(), ","),
                                 absl::StrJoin(d.tasks(), ","), d.bytes() / 1e6,
                                 d.used_by_jobs_size() > 0
                                     ? absl::StrCat("  in use by ", absl::StrJoin(d.used_by_jobs(), ","))
                                     : std::string());
  }
  return kOk;
}

int RunTrain(LifecycleClient& client, const CliContext& cli) {
  if (cli.model.empty() || absl::GetFlag(FLAGS_datasets).empty()) {
    return Usage("train needs --model NAME and --datasets A[,B...]");
  }
  v1::TrainRequest r;
  r.set_model(cli.model);
  for (absl::string_view d : absl::StrSplit(absl::GetFlag(FLAGS_datasets), ',', absl::SkipEmpty())) {
    r.add_datasets(std::string(d));
  }
  v1::TrainingOptions* o = r.mutable_options();
  o->set_preset(absl::GetFlag(FLAGS_preset));
  if (absl::GetFlag(FLAGS_steps) > 0) o->set_steps(absl::GetFlag(FLAGS_steps));
  if (absl::GetFlag(FLAGS_batch) > 0) o->set_batch_size(absl::GetFlag(FLAGS_batch));
  if (absl::GetFlag(FLAGS_seed) >= 0) o->set_seed(static_cast<uint64_t>(absl::GetFlag(FLAGS_seed)));
  for (absl::string_view c : absl::StrSplit(absl::GetFlag(FLAGS_cameras), ',', absl::SkipEmpty())) {
    o->add_cameras(std::string(c));
  }
  if (!absl::GetFlag(FLAGS_calibration).empty()) o->set_calibration(absl::GetFlag(FLAGS_calibration));
  if (!absl::GetFlag(FLAGS_failure_signal).empty()) {
    o->set_failure_signal(absl::GetFlag(FLAGS_failure_signal));
  }
  if (absl::GetFlag(FLAGS_failure_head)) o->set_failure_head(true);
  if (!absl::GetFlag(FLAGS_failure_contrastive).empty()) {
    o->set_failure_contrastive(absl::GetFlag(FLAGS_failure_contrastive));
  }
  if (!absl::GetFlag(FLAGS_method).empty()) o->set_method(absl::GetFlag(FLAGS_method));
  if (!absl::GetFlag(FLAGS_anchor_sampling).empty()) {
    o->set_anchor_sampling(absl::GetFlag(FLAGS_anchor_sampling));
  }
  if (!absl::GetFlag(FLAGS_train_precision).empty()) {
    o->set_train_precision(absl::GetFlag(FLAGS_train_precision));
  }
  if (!absl::GetFlag(FLAGS_encoder_file).empty()) o->set_encoder_file(absl::GetFlag(FLAGS_encoder_file));
  if (!absl::GetFlag(FLAGS_encoder_pooling).empty()) {
    o->set_encoder_pooling(absl::GetFlag(FLAGS_encoder_pooling));
  }
  if (absl::GetFlag(FLAGS_encoder_input_size) > 0) {
    o->set_encoder_input_size(absl::GetFlag(FLAGS_encoder_input_size));
  }
  if (!absl::GetFlag(FLAGS_encoder_normalisation).empty()) {
    o->set_encoder_normalisation(absl::GetFlag(FLAGS_encoder_normalisation));
  }
  if (!absl::GetFlag(FLAGS_text_encoder_file).empty()) {
    o->set_text_encoder_file(absl::GetFlag(FLAGS_text_encoder_file));
  }
  if (!absl::GetFlag(FLAGS_tokenizer_file).empty()) o->set_tokenizer_file(absl::GetFlag(FLAGS_tokenizer_file));
  r.set_base_version(absl::GetFlag(FLAGS_base_version));
  absl::StatusOr<v1::Job> job = client.Train(r);
  if (!job.ok()) return Rpc("Train", job.status());
  std::cout << "job " << job->id() << " " << JobStateText(job->state()) << "\n";
  if (absl::GetFlag(FLAGS_no_wait)) return kOk;
  return Watch(client, job->id());
}

int RunRelabel(LifecycleClient& client, const CliContext& cli) {
  if (cli.model.empty() || absl::GetFlag(FLAGS_dataset).empty()) {
    return Usage("relabel needs --model NAME and --dataset NAME");
  }
  v1::RelabelRequest r;
  r.mutable_model()->set_name(cli.model);
  if (cli.version > 0) r.mutable_model()->set_version(cli.version);
  if (!cli.label.empty()) r.mutable_model()->set_label(cli.label);
  r.set_dataset(absl::GetFlag(FLAGS_dataset));
  r.set_output_dataset(absl::GetFlag(FLAGS_output_dataset));
  r.set_keep(absl::GetFlag(FLAGS_keep));
  r.set_failure_rule(absl::GetFlag(FLAGS_failure_rule));
  absl::StatusOr<v1::Job> job = client.Relabel(r);
  if (!job.ok()) return Rpc("Relabel", job.status());
  std::cout << "job " << job->id() << " " << JobStateText(job->state()) << "\n";
  if (absl::GetFlag(FLAGS_no_wait)) return kOk;
  return Watch(client, job->id());
}

int RunJobs(LifecycleClient& client) {
  absl::StatusOr<v1::ListJobsResponse> list = client.ListJobs();
  if (!list.ok()) return Rpc("ListJobs", list.status());
  if (list->jobs_size() == 0) std::cout << "no jobs\n";
  for (const v1::Job& j : list->jobs()) {
    std::cout << absl::StrFormat("%s  %-7s %-9s model %s  datasets %s", j.id(), j.kind(),
                                 JobStateText(j.state()), j.model(), absl::StrJoin(j.datasets(), ","));
    if (j.published_version() > 0) std::cout << "  -> version " << j.published_version();
    if (!j.output_dataset().empty()) std::cout << "  -> dataset " << j.output_dataset();
    if (j.state() == v1::JOB_STATE_RUNNING && j.progress().total_steps() > 0) {
      std::cout << absl::StrFormat("  step %d/%d", j.progress().step(), j.progress().total_steps());
    }
    if (j.restarts() > 0) std::cout << "  (run again after " << j.restarts() << " restart(s))";
    if (!j.error().empty()) std::cout << "  (" << j.error() << ")";
    std::cout << "\n";
  }
  return kOk;
}

void PrintLabels(const v1::ModelStatus& model) {
  std::map<std::string, int64_t> labels(model.labels().begin(), model.labels().end());
  std::vector<std::string> text;
  for (const auto& [name, v] : labels) text.push_back(absl::StrCat(name, "=", v));
  std::cout << "model " << model.name() << " labels: " << (text.empty() ? "-" : absl::StrJoin(text, ", "));
  if (model.canary_share() > 0) {
    std::cout << absl::StrFormat("  canary split: %.1f%% of new sessions", 100.0 * model.canary_share());
  }
  std::cout << "\n";
}

}  // namespace

const char kLifecycleUsage[] =
    "Lifecycle (a server started with --data_root):\n"
    "  reds-client upload --data LOCAL_DATASET_DIR --dataset NAME [--png]\n"
    "      Uploads a local dataset folder as a new, immutable server dataset (atomic).\n"
    "  reds-client datasets | reds-client delete-dataset --dataset NAME\n"
    "  reds-client train --model NAME --datasets A[,B] [--preset quick] [--steps N] [--batch N]\n"
    "        [--failure_head] [--failure_signal similarity|reward|head|auto] [--failure_contrastive off]\n"
    "        [--method reds|regression|no_progressive|no_transformer|video_only|discriminator|\n"
    "         ranking|rank2reward]\n"
    "        [--encoder_file F [--encoder_pooling tokens|cls|mean] [--encoder_input_size N]\n"
    "         [--encoder_normalisation clip|none]] [--text_encoder_file F --tokenizer_file V]\n"
    "                    [--seed S] [--cameras C1,C2] [--calibration R] [--base_version V] [--no_wait]\n"
    "      Starts a training job that publishes the model's next version; shows its progress.\n"
    "  reds-client relabel --model NAME [--version N | --label L] --dataset NAME\n"
    "                      [--output_dataset NEW] [--keep all|failures] [--failure_rule R]\n"
    "                      [--no_wait]\n"
    "      Relabels a dataset's rollouts with the version's cursor (a job); optionally writes NEW.\n"
    "  reds-client jobs | reds-client watch --job ID | reds-client cancel --job ID\n"
    "  reds-client label --model NAME --label L --version N | reds-client unlabel --model NAME --label L\n"
    "      Points a label (e.g. stable, canary) at a READY version, or removes it.\n"
    "  reds-client canary --model NAME --version N [--share 0.1] | promote --model NAME |\n"
    "  reds-client rollback --model NAME [--label L]\n"
    "      A canary rollout: N gets the share of new default / stable sessions; promote makes it\n"
    "      stable; rollback ends the split (or moves --label back to its previous version).\n";

bool IsLifecycleCommand(const std::string& c) {
  return c == "upload" || c == "datasets" || c == "delete-dataset" || c == "train" || c == "jobs" ||
         c == "watch" || c == "cancel" || c == "relabel" || c == "label" || c == "unlabel" ||
         c == "canary" || c == "promote" || c == "rollback";
}

int RunLifecycleCommand(const std::string& command, const CliContext& cli) {
  auto reward = RewardClient::Connect(cli.server, cli.options);
  std::unique_ptr<LifecycleClient> client = LifecycleClient::Create(reward->channel(), cli.options);
  if (command == "upload") return RunUpload(*client, cli);
  if (command == "datasets") return RunDatasets(*client);
  if (command == "delete-dataset") {
    if (absl::GetFlag(FLAGS_dataset).empty()) return Usage("delete-dataset needs --dataset NAME");
    absl::Status s = client->DeleteDataset(absl::GetFlag(FLAGS_dataset));
    if (!s.ok()) return Rpc("DeleteDataset", s);
    std::cout << "deleted dataset " << absl::GetFlag(FLAGS_dataset) << "\n";
    return kOk;
  }
  if (command == "train") return RunTrain(*client, cli);
  if (command == "relabel") return RunRelabel(*client, cli);
  if (command == "jobs") return RunJobs(*client);
  if (command == "watch" || command == "cancel") {
    const std::string id = absl::GetFlag(FLAGS_job);
    if (id.empty()) return Usage(absl::StrCat(command, " needs --job ID"));
    if (command == "watch") return Watch(*client, id);
    absl::StatusOr<v1::Job> job = client->CancelJob(id);
    if (!job.ok()) return Rpc("CancelJob", job.status());
    std::cout << "job " << job->id() << " " << JobStateText(job->state()) << "\n";
    return kOk;
  }
  if (command == "label") {
    if (cli.model.empty() || cli.label.empty() || cli.version <= 0) {
      return Usage("label needs --model NAME --label L --version N");
    }
    absl::StatusOr<v1::ModelStatus> model = client->SetLabel(cli.model, cli.label, cli.version);
    if (!model.ok()) return Rpc("SetLabel", model.status());
    PrintLabels(*model);
    return kOk;
  }
  if (command == "unlabel") {
    if (cli.model.empty() || cli.label.empty()) return Usage("unlabel needs --model NAME --label L");
    absl::StatusOr<v1::ModelStatus> model = client->DeleteLabel(cli.model, cli.label);
    if (!model.ok()) return Rpc("DeleteLabel", model.status());
    PrintLabels(*model);
    return kOk;
  }
  if (command == "canary" || command == "promote" || command == "rollback") {
    if (cli.model.empty()) return Usage(absl::StrCat(command, " needs --model NAME"));
    absl::StatusOr<v1::ModelStatus> model;
    if (command == "canary") {
      if (cli.version <= 0) return Usage("canary needs --version N");
      model = client->StartCanary(cli.model, cli.version, absl::GetFlag(FLAGS_share));
    } else if (command == "promote") {
      model = client->Promote(cli.model);
    } else {
      model = client->Rollback(cli.model, cli.label);
    }
    if (!model.ok()) return Rpc(command, model.status());
    PrintLabels(*model);
    return kOk;
  }
  return Usage(absl::StrCat("unknown command ", command));
}

}  // namespace reds
