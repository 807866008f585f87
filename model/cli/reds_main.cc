// `reds`: train, score, evaluate and relabel REDS reward models from the
// command line. Flags fill the model library's option structs; the library
// itself reads no flags. `reds train`'s options are the library's list of
// training options (model/options.h TrainOptionList): this file names none.
//
//   reds train   --data DIR --out MODEL_DIR [options]
//   reds score   --model MODEL_DIR --episode DATASET/EPISODE_ID --csv OUT.csv --plot OUT.png
//   reds relabel --model MODEL_DIR --data DIR --out DIR
//   reds eval    --model MODEL_DIR --data DIR [--ood_data DIR]
//   reds compare --models A,B,... --episode DATASET/EPISODE_ID --plot OUT.png [--reference_episode E]
//   reds epic    --pred A.csv --truth B.csv
//   reds calibrate --model MODEL_DIR --data TRAINING_DATA --out NEW_MODEL_DIR [--calibration paper]
//   reds synth   --out DIR [--episodes N --suboptimal --seed S]
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <optional>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/reflection.h"
#include "absl/flags/usage.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "glog/logging.h"
#include "model/calibration.h"
#include "model/dataset.h"
#include "model/evaluation.h"
#include "model/file_util.h"
#include "model/plot.h"
#include "model/relabel.h"
#include "model/reward_metrics.h"
#include "model/reward_model.h"
#include "model/runtime.h"
#include "model/status_macros.h"
#include "model/synthetic.h"
#include "model/trainer.h"

// Shared.
ABSL_FLAG(std::string, data, "",
          "Dataset folder (see docs/DATASET_FORMAT.md); for train, several comma-separated "
          "folders are trained on together.");
ABSL_FLAG(std::string, out, "", "Output folder (model for train; dataset for relabel, synth).");
ABSL_FLAG(std::string, model, "", "Model artefact folder.");
ABSL_FLAG(bool, monotonic, false, "Use the monotonic subtask cursor instead of per-window argmax.");
ABSL_FLAG(uint64_t, seed, 0, "Random seed (training, data generation).");
ABSL_FLAG(int, threads, 0, "Intra-op threads for LibTorch (0 = all cores).");

// train: the preset and what the training options leave out. Every other
// `reds train` flag is a training option (model/options.h TrainOptionList,
// taken out of the arguments by TakeTrainFlags).
ABSL_FLAG(std::string, preset, "paper",
          "Defaults to start from: paper (3 layers, 8 heads, lr 1e-4, 500 warm-up steps, losses "
          "summed), reference (1 layer, 4 heads, lr 5e-5, betas 0.9/0.98, 10% warm-up, losses "
          "alternated), or quick (reference network, 3000 steps, lr 3e-4, shared canonical pool of 64: a "
          "~7 minutes on 2 cores for one 64x64 camera, alternating schedule). Flags given explicitly override the preset.");
ABSL_FLAG(std::string, text_encoder, "hash",
          "Instruction encoder: hash (offline hashed n-grams) or torchscript:PATH (a frozen text "
          "tower, e.g. CLIP's, ids (m, 77) -> (m, W) or (m, 77, W); needs --tokenizer).");
ABSL_FLAG(std::string, tokenizer, "",
          "CLIP byte-pair merges file (bpe_simple_vocab_16e6.txt.gz, gzip or plain) for "
          "--text_encoder torchscript:PATH.");
ABSL_FLAG(std::string, keep, "all",
          "relabel: all (every rollout step gets the cursor's subtask) or failures (only "
          "detected failure phases keep labels; rollouts without one are left out).");
ABSL_FLAG(std::string, failure_rule, "cursor",
          "relabel: the rule that dates a rollout's failure: cursor (the model's calibrated "
          "online rule) or Q/P (failure threshold at the stored percentile Q of the task's "
          "failure signal, patience P steps; e.g. 10/1), either optionally followed by +outcome "
          "(each rollout's recorded success overrides the rule; docs/TRAINING.md).");
ABSL_FLAG(std::string, weight_precision, "",
          "score / eval / relabel: serve the model with fp32 or bf16 weights (empty = the "
          "model's manifest).");
ABSL_FLAG(std::string, json, "", "eval: also write the table as JSON to this file.");
ABSL_FLAG(std::string, ood_data, "",
          "eval: also report how well the confidence signal tells the expert frames of --data "
          "from every frame of this dataset (e.g. visual variants, an unseen task): ROC-AUC.");
// calibrate (train takes them as training options).
ABSL_FLAG(std::string, calibration, "validation",
          "Cursor calibration: validation (choose percentiles and patience per task on the "
          "validation split), fixed (use the percentile and patience flags), or paper (fixed "
          "75/75/1).");
ABSL_FLAG(double, advance_percentile, 75.0,
          "Cursor advance threshold T_k: this percentile of s_k over expert frames labelled k.");
ABSL_FLAG(double, failure_percentile, 5.0,
          "Cursor failure threshold F_k: this percentile of s_k over expert frames labelled k.");
ABSL_FLAG(int, failure_patience, 4, "Consecutive steps below F_k before a cursor fails.");
ABSL_FLAG(std::string, failure_signal, "similarity",
          "What the cursor watches for failure: similarity (the current subtask's score s_k, the "
          "paper's rule), reward (the raw reward f(v, z_k) of the current subtask, thresholds at "
          "percentiles of expert rewards), head (the failure head's logit; needs a failure "
          "head), or auto (the validation calibration chooses per task).");
ABSL_FLAG(std::string, failure_onset, "auto",
          "How a detected failure is dated (the first failed step of a relabelled rollout): "
          "run_start (the first step of the run of low values, the paper's rule), peak (the step "
          "after the signal's highest value since the cursor entered the subtask: where progress "
          "stopped), or auto (the validation calibration chooses per task; ties keep run_start).");
// score / epic.
ABSL_FLAG(std::string, episode, "", "Episode folder inside a dataset (DATASET/EPISODE_ID).");
ABSL_FLAG(std::string, csv, "", "CSV output: step, reward, normalised, subtask, true subtask, similarities, every subtask's reward (and failure logit, with a failure head).");
ABSL_FLAG(std::string, plot, "", "PNG output: reward over the episode, subtasks shaded.");
ABSL_FLAG(std::string, models, "", "Comma-separated model folders, one curve each.");
ABSL_FLAG(std::string, names, "",
          "Legend names, one per --models entry (default: the folders' names).");
ABSL_FLAG(std::string, reference_episode, "",
          "Episode whose reward range scales each model's curve to [0, 1] (default: --episode; "
          "give the expert episode when plotting a failed one, so its level stays comparable).");
ABSL_FLAG(std::string, pred, "", "File with one predicted reward per line.");
ABSL_FLAG(std::string, truth, "", "File with one true reward per line.");
// synth.
ABSL_FLAG(int, episodes, 20, "Episodes to generate.");
ABSL_FLAG(bool, suboptimal, false, "Generate perturbed (suboptimal) episodes.");
ABSL_FLAG(int, size, 64, "Frame size of generated data.");
ABSL_FLAG(bool, two_cameras, false, "Generate a wrist camera too.");

namespace reds {
namespace {

struct Command {
  const char* name;
  const char* summary;
  std::vector<const char*> flags;
};

const std::vector<Command>& Commands() {
  static const auto* commands = new std::vector<Command>{
      // And every training option (TrainOptionList).
      {"train", "Train a model on a segmented dataset and write the artefact.",
       {"data", "out", "preset", "text_encoder", "tokenizer"}},
      {"calibrate", "Calibrate a trained model's cursor anew on its training data; writes a new model.",
       {"model", "data", "out", "calibration", "advance_percentile", "failure_percentile",
        "failure_patience", "failure_signal", "failure_onset"}},
      {"score", "Score one episode: per-step CSV and a reward plot.",
       {"model", "episode", "csv", "plot", "monotonic", "threads"}},
      {"compare", "Several models' rewards over one episode in one plot (and CSV), each scaled by its range on a reference episode.",
       {"models", "names", "episode", "reference_episode", "plot", "csv", "monotonic", "weight_precision", "threads"}},
      {"relabel", "Relabel the rollouts of a dataset with the model's cursor.",
       {"model", "data", "out", "keep", "failure_rule", "weight_precision", "threads"}},
      {"eval", "EPIC distance and subtask precision, expert vs non-expert.",
       {"model", "data", "monotonic", "json", "threads"}},
      {"epic", "EPIC distance between two reward columns (one number per line).",
       {"pred", "truth"}},
      {"synth", "Write a dataset of the procedural synthetic_push task.",
       {"out", "episodes", "suboptimal", "seed", "size", "two_cameras"}},
  };
  return *commands;
}

std::string Usage() {
  std::string out = "usage: reds <command> [flags]\n\ncommands:\n";
  for (const Command& c : Commands()) absl::StrAppendFormat(&out, "  %-8s %s\n", c.name, c.summary);
  out += "\n`reds <command> --help` lists the command's flags.\n";
  return out;
}

std::string CommandHelp(const Command& command) {
  std::string out = absl::StrCat("usage: reds ", command.name, " [flags]\n", command.summary, "\n\nflags:\n");
  for (const char* name : command.flags) {
    const absl::CommandLineFlag* flag = absl::FindCommandLineFlag(name);
    if (flag == nullptr) continue;
    absl::StrAppendFormat(&out, "  --%s (default: \"%s\")\n      %s\n", name, flag->DefaultValue(),
                          flag->Help());
  }
  if (std::string(command.name) == "train") {
    const TrainSetup defaults;
    for (const TrainOption& option : TrainOptionList()) {
      absl::StrAppendFormat(&out, "  --%s (default: \"%s\")\n      %s\n", option.flag,
                            option.get(defaults), option.help);
    }
  }
  return out;
}

absl::Status Require(const std::vector<std::pair<const char*, std::string>>& values) {
  for (const auto& [name, value] : values) {
    if (value.empty()) return absl::InvalidArgumentError(absl::StrCat("--", name, " is required"));
  }
  return absl::OkStatus();
}

// calibrate: --calibration and the percentile / patience flags into `inference`.
absl::Status ApplyCalibrationFlag(InferenceOptions* inference) {
  inference->advance_percentile = absl::GetFlag(FLAGS_advance_percentile);
  inference->failure_percentile = absl::GetFlag(FLAGS_failure_percentile);
  inference->failure_patience = absl::GetFlag(FLAGS_failure_patience);
  inference->failure_signal = absl::GetFlag(FLAGS_failure_signal);
  inference->failure_onset = absl::GetFlag(FLAGS_failure_onset);
  return ApplyCalibrationRule(absl::GetFlag(FLAGS_calibration), inference);
}

absl::Status RunCalibrate() {
  RETURN_IF_ERROR(Require({{"model", absl::GetFlag(FLAGS_model)}, {"data", absl::GetFlag(FLAGS_data)},
                           {"out", absl::GetFlag(FLAGS_out)}}));
  ASSIGN_OR_RETURN(std::unique_ptr<Dataset> data, Dataset::Open(absl::GetFlag(FLAGS_data)));
  InferenceOptions inference;
  RETURN_IF_ERROR(ApplyCalibrationFlag(&inference));
  ASSIGN_OR_RETURN(nlohmann::json report,
                   Recalibrate(*data, absl::GetFlag(FLAGS_model), inference, absl::GetFlag(FLAGS_out)));
  std::cout << "wrote model " << absl::GetFlag(FLAGS_out) << "\ncalibration: " << report.dump() << "\n";
  return absl::OkStatus();
}

// `overrides`: the training options given (TakeTrainFlags).
absl::Status RunTrain(const TrainOverrides& overrides) {
  RETURN_IF_ERROR(Require({{"data", absl::GetFlag(FLAGS_data)}, {"out", absl::GetFlag(FLAGS_out)}}));
  const std::string preset = absl::GetFlag(FLAGS_preset);
  // A bad preset is named as the flag it came from.
  TrainSetup probe;
  if (absl::Status s = ApplyPreset(preset, &probe.architecture, &probe.train); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("--preset: ", s.message()));
  }
  ASSIGN_OR_RETURN(TrainSetup setup, ApplyTrainOverrides(preset, overrides));
  ArchitectureOptions& arch = setup.architecture;
  TrainOptions& train = setup.train;
  const InferenceOptions& inference = setup.inference;
  std::vector<std::unique_ptr<Dataset>> parts;
  for (absl::string_view dir : absl::StrSplit(absl::GetFlag(FLAGS_data), ',', absl::SkipEmpty())) {
    ASSIGN_OR_RETURN(std::unique_ptr<Dataset> part, Dataset::Open(std::string(dir)));
    parts.push_back(std::move(part));
  }
  ASSIGN_OR_RETURN(std::unique_ptr<Dataset> data, MergeDatasets(std::move(parts)));
  if (data->num_episodes() == 0) return absl::InvalidArgumentError("the dataset has no episodes");
  // The data decides cameras and frame size unless told otherwise.
  const EpisodeInfo& first = data->episode(0).info();
  arch.frame_size = first.height;
  if (overrides.count("cameras") == 0) arch.cameras = first.cameras;
  const std::string text_encoder = absl::GetFlag(FLAGS_text_encoder);
  if (absl::StartsWith(text_encoder, "torchscript:")) {
    arch.text_encoder = "torchscript";
    arch.text_encoder_path = text_encoder.substr(std::string("torchscript:").size());
    arch.text_vocab_path = absl::GetFlag(FLAGS_tokenizer);
    if (arch.text_encoder_path.empty() || arch.text_vocab_path.empty()) {
      return absl::InvalidArgumentError("--text_encoder torchscript:PATH needs a PATH and --tokenizer");
    }
  } else if (text_encoder != "hash") {
    return absl::InvalidArgumentError(
        absl::StrCat("--text_encoder must be hash or torchscript:PATH, not ", text_encoder));
  } else if (!absl::GetFlag(FLAGS_tokenizer).empty()) {
    return absl::InvalidArgumentError("--tokenizer is for --text_encoder torchscript:PATH");
  }
  if (train.checkpoint_dir.empty() && (train.checkpoint_every > 0 || train.resume)) {
    std::string out = absl::GetFlag(FLAGS_out);
    while (out.size() > 1 && out.back() == '/') out.pop_back();
    train.checkpoint_dir = out + ".checkpoint";
  }

  LOG(INFO) << "training " << train.steps << " steps on " << data->num_episodes() << " episodes ("
            << preset << " preset)";
  ASSIGN_OR_RETURN(TrainResult result, Train(*data, arch, train, inference, absl::GetFlag(FLAGS_out)));
  std::cout << "wrote model " << absl::GetFlag(FLAGS_out) << " after " << result.steps_run
            << " steps" << (result.stopped_early ? " (stopped early)" : "") << "\n";
  if (!result.metrics.empty()) std::cout << "validation: " << result.metrics.dump() << "\n";
  return absl::OkStatus();
}

// --model as it is served (--weight_precision).
absl::StatusOr<std::shared_ptr<const RewardModel>> LoadForServing() {
  LoadOptions options;
  options.weight_precision = absl::GetFlag(FLAGS_weight_precision);
  return RewardModel::Load(absl::GetFlag(FLAGS_model), options);
}

// DATASET/EPISODE_ID -> the dataset and the episode's index.
absl::StatusOr<std::pair<std::unique_ptr<Dataset>, int>> OpenEpisode(const std::string& path) {
  std::filesystem::path p = std::filesystem::path(path).lexically_normal();
  if (p.filename().empty()) p = p.parent_path();
  ASSIGN_OR_RETURN(std::unique_ptr<Dataset> data, Dataset::Open(p.parent_path().string()));
  for (int i = 0; i < data->num_episodes(); ++i) {
    if (data->episode(i).info().id == p.filename().string()) return std::make_pair(std::move(data), i);
  }
  return absl::NotFoundError(absl::StrCat("no episode ", p.filename().string(), " in ", p.parent_path().string()));
}

absl::Status RunScore() {
  RETURN_IF_ERROR(Require({{"model", absl::GetFlag(FLAGS_model)}, {"episode", absl::GetFlag(FLAGS_episode)}}));
  ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> model, LoadForServing());
  ASSIGN_OR_RETURN(auto opened, OpenEpisode(absl::GetFlag(FLAGS_episode)));
  const Episode& episode = opened.first->episode(opened.second);
  const EpisodeInfo& info = episode.info();
  ASSIGN_OR_RETURN(std::vector<StepScore> steps,
                   ScoreDatasetEpisode(*model, episode, absl::GetFlag(FLAGS_monotonic)));
  const int m = info.num_subtasks();
  std::string csv = "step,reward,normalized_reward,subtask,true_subtask";
  for (int j = 0; j < m; ++j) absl::StrAppend(&csv, ",similarity_", j);
  for (int j = 0; j < m; ++j) absl::StrAppend(&csv, ",reward_", j);
  if (model->has_failure_head()) {
    for (int j = 0; j < m; ++j) absl::StrAppend(&csv, ",failure_logit_", j);
  }
  csv += ",confidence,novelty\n";
  for (size_t t = 0; t < steps.size(); ++t) {
    const StepScore& s = steps[t];
    absl::StrAppendFormat(&csv, "%d,%.6f,%.6f,%d,%d", t, s.reward, s.normalized_reward, s.subtask,
                          info.labels[t]);
    for (double v : s.similarity) absl::StrAppendFormat(&csv, ",%.6f", v);
    for (double v : s.subtask_rewards) absl::StrAppendFormat(&csv, ",%.6f", v);
    for (double v : s.failure_logits) absl::StrAppendFormat(&csv, ",%.6f", v);
    absl::StrAppendFormat(&csv, ",%.6g,%.6g\n", s.confidence, s.novelty);
  }
  if (!absl::GetFlag(FLAGS_csv).empty()) {
    std::ofstream f(absl::GetFlag(FLAGS_csv));
    f << csv;
    if (!f) return absl::InternalError("cannot write " + absl::GetFlag(FLAGS_csv));
  } else {
    std::cout << csv;
  }
  if (!absl::GetFlag(FLAGS_plot).empty()) {
    RewardPlotData plot;
    plot.title = absl::StrCat(info.task, " / ", info.id, " (", EpisodeSourceName(info.source), ")");
    plot.subtask_names = info.instructions;
    for (const StepScore& s : steps) {
      plot.reward.push_back(s.reward);
      plot.inferred_subtask.push_back(s.subtask);
      plot.confidence.push_back(s.confidence);  // all NaN (no references): no strip
    }
    plot.true_subtask = info.labels;
    plot.failed_from = info.failed_from;
    RETURN_IF_ERROR(WriteRewardPlot(plot, absl::GetFlag(FLAGS_plot)));
    std::cerr << "wrote " << absl::GetFlag(FLAGS_plot) << "\n";
  }
  return absl::OkStatus();
}

// Rewards `r` scaled so that the reference range [lo, hi] maps to [0, 1]
// (only shifted when the range is empty): models with rewards on different
// scales (EPIC ignores scale and offset) become comparable curves.
std::vector<double> ScaleToRange(const std::vector<StepScore>& steps, double lo, double hi) {
  std::vector<double> out;
  const double span = hi - lo > 1e-12 ? hi - lo : 1.0;
  for (const StepScore& s : steps) out.push_back((s.reward - lo) / span);
  return out;
}

absl::Status RunCompare() {
  RETURN_IF_ERROR(Require({{"models", absl::GetFlag(FLAGS_models)},
                           {"episode", absl::GetFlag(FLAGS_episode)},
                           {"plot", absl::GetFlag(FLAGS_plot)}}));
  const std::vector<std::string> dirs = absl::StrSplit(absl::GetFlag(FLAGS_models), ',', absl::SkipEmpty());
  std::vector<std::string> names = absl::StrSplit(absl::GetFlag(FLAGS_names), ',', absl::SkipEmpty());
  if (names.empty()) {
    for (const std::string& d : dirs) {
      std::filesystem::path p = std::filesystem::path(d).lexically_normal();
      names.push_back((p.filename().empty() ? p.parent_path() : p).filename().string());
    }
  }
  if (dirs.empty() || names.size() != dirs.size()) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "--names has %d entries for %d models", names.size(), dirs.size()));
  }
  ASSIGN_OR_RETURN(auto opened, OpenEpisode(absl::GetFlag(FLAGS_episode)));
  const Episode& episode = opened.first->episode(opened.second);
  const EpisodeInfo& info = episode.info();
  std::optional<std::pair<std::unique_ptr<Dataset>, int>> reference;
  if (!absl::GetFlag(FLAGS_reference_episode).empty()) {
    ASSIGN_OR_RETURN(reference, OpenEpisode(absl::GetFlag(FLAGS_reference_episode)));
  }
  const bool monotonic = absl::GetFlag(FLAGS_monotonic);
  RewardPlotData plot;
  plot.subtask_names = info.instructions;
  plot.true_subtask = info.labels;
  plot.failed_from = info.failed_from;
  plot.value_label = "scaled reward";
  std::vector<std::vector<double>> curves;
  for (size_t i = 0; i < dirs.size(); ++i) {
    LoadOptions options;
    options.weight_precision = absl::GetFlag(FLAGS_weight_precision);
    ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> model, RewardModel::Load(dirs[i], options));
    ASSIGN_OR_RETURN(std::vector<StepScore> steps, ScoreDatasetEpisode(*model, episode, monotonic));
    std::vector<StepScore> ref_steps;
    if (reference) {
      ASSIGN_OR_RETURN(ref_steps, ScoreDatasetEpisode(
                                      *model, reference->first->episode(reference->second), monotonic));
    }
    double lo = INFINITY, hi = -INFINITY;
    for (const StepScore& s : reference ? ref_steps : steps) {
      if (!std::isfinite(s.reward)) continue;
      lo = std::min(lo, s.reward);
      hi = std::max(hi, s.reward);
    }
    if (!(lo <= hi)) lo = hi = 0.0;
    curves.push_back(ScaleToRange(steps, lo, hi));
  }
  plot.reward = curves[0];
  plot.curve_name = names[0];
  for (size_t i = 1; i < curves.size(); ++i) plot.more_curves.push_back({names[i], curves[i]});
  plot.title = absl::StrCat(info.task, " / ", info.id, " (", EpisodeSourceName(info.source),
                            "): each model scaled by its range on ",
                            reference ? reference->first->episode(reference->second).info().id
                                      : "this episode");
  RETURN_IF_ERROR(WriteRewardPlot(plot, absl::GetFlag(FLAGS_plot), 1000, 460));
  std::cerr << "wrote " << absl::GetFlag(FLAGS_plot) << "\n";
  if (!absl::GetFlag(FLAGS_csv).empty()) {
    std::string csv = absl::StrCat("step,true_subtask,", absl::StrJoin(names, ","), "\n");
    for (size_t t = 0; t < curves[0].size(); ++t) {
      absl::StrAppend(&csv, t, ",", info.labels[t]);
      for (const std::vector<double>& c : curves) absl::StrAppendFormat(&csv, ",%.6f", c[t]);
      csv += "\n";
    }
    RETURN_IF_ERROR(WriteFileAtomic(absl::GetFlag(FLAGS_csv), csv));
  }
  return absl::OkStatus();
}

absl::Status RunEval() {
  RETURN_IF_ERROR(Require({{"model", absl::GetFlag(FLAGS_model)}, {"data", absl::GetFlag(FLAGS_data)}}));
  ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> model, LoadForServing());
  ASSIGN_OR_RETURN(std::unique_ptr<Dataset> data, Dataset::Open(absl::GetFlag(FLAGS_data)));
  ASSIGN_OR_RETURN(std::vector<EvalRow> rows, Evaluate(*model, *data, absl::GetFlag(FLAGS_monotonic)));
  std::cout << FormatEvalTable(rows);
  std::optional<ConfidenceSeparation> ood;
  if (!absl::GetFlag(FLAGS_ood_data).empty()) {
    ASSIGN_OR_RETURN(std::unique_ptr<Dataset> other, Dataset::Open(absl::GetFlag(FLAGS_ood_data)));
    ASSIGN_OR_RETURN(ood, SeparateByConfidence(*model, *data, *other));
    std::cout << absl::StrFormat(
        "\nconfidence: expert frames of --data %.3f (%d frames), frames of --ood_data %.3f (%d "
        "frames), ROC-AUC %.3f\n",
        ood->in_mean, ood->in_frames, ood->out_mean, ood->out_frames, ood->auc);
  }
  if (!absl::GetFlag(FLAGS_json).empty()) {
    nlohmann::json json = EvalRowsToJson(rows);
    json["monotonic"] = absl::GetFlag(FLAGS_monotonic);
    if (ood.has_value()) json["ood_confidence"] = ConfidenceSeparationToJson(*ood);
    // Atomic: a run stopped part way never leaves a truncated report that a
    // resumed experiment (scripts/experiment.sh --resume) would take as done.
    RETURN_IF_ERROR(WriteFileAtomic(absl::GetFlag(FLAGS_json), json.dump(2) + "\n"));
  }
  return absl::OkStatus();
}

absl::Status RunRelabel() {
  RETURN_IF_ERROR(Require({{"model", absl::GetFlag(FLAGS_model)}, {"data", absl::GetFlag(FLAGS_data)},
                           {"out", absl::GetFlag(FLAGS_out)}}));
  ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> model, LoadForServing());
  ASSIGN_OR_RETURN(std::unique_ptr<Dataset> data, Dataset::Open(absl::GetFlag(FLAGS_data)));
  RETURN_IF_ERROR(RelabelDataset(*model, *data, absl::GetFlag(FLAGS_out), absl::GetFlag(FLAGS_keep),
                                 absl::GetFlag(FLAGS_failure_rule)));
  ASSIGN_OR_RETURN(std::unique_ptr<Dataset> out, Dataset::Open(absl::GetFlag(FLAGS_out)));
  std::cout << "relabelled " << data->num_episodes() << " episodes (keep "
            << absl::GetFlag(FLAGS_keep) << ", failure rule " << absl::GetFlag(FLAGS_failure_rule)
            << "); " << absl::GetFlag(FLAGS_out) << " now holds "
            << out->num_episodes() << " episodes\n";
  return absl::OkStatus();
}

absl::StatusOr<std::vector<double>> ReadColumn(const std::string& path) {
  std::ifstream f(path);
  if (!f) return absl::NotFoundError("cannot open " + path);
  std::vector<double> out;
  std::string line;
  int number = 0;
  while (std::getline(f, line)) {
    ++number;
    absl::string_view text = absl::StripAsciiWhitespace(line);
    if (text.empty()) continue;
    double v;
    if (!absl::SimpleAtod(text, &v)) {
      return absl::InvalidArgumentError(absl::StrCat(path, ":", number, ": not a number: ", text));
    }
    out.push_back(v);
  }
  return out;
}

absl::Status RunEpic() {
  RETURN_IF_ERROR(Require({{"pred", absl::GetFlag(FLAGS_pred)}, {"truth", absl::GetFlag(FLAGS_truth)}}));
  ASSIGN_OR_RETURN(std::vector<double> pred, ReadColumn(absl::GetFlag(FLAGS_pred)));
  ASSIGN_OR_RETURN(std::vector<double> truth, ReadColumn(absl::GetFlag(FLAGS_truth)));
  ASSIGN_OR_RETURN(double d, EpicDistance(pred, truth));
  std::cout << absl::StrFormat("%.6f\n", d);
  return absl::OkStatus();
}

absl::Status RunSynth() {
  RETURN_IF_ERROR(Require({{"out", absl::GetFlag(FLAGS_out)}}));
  SyntheticOptions options;
  options.episodes = absl::GetFlag(FLAGS_episodes);
  options.suboptimal = absl::GetFlag(FLAGS_suboptimal);
  options.seed = absl::GetFlag(FLAGS_seed);
  options.frame_size = absl::GetFlag(FLAGS_size);
  options.two_cameras = absl::GetFlag(FLAGS_two_cameras);
  if (options.episodes < 1) return absl::InvalidArgumentError("--episodes must be >= 1");
  RETURN_IF_ERROR(WriteSyntheticDataset(absl::GetFlag(FLAGS_out), options));
  std::cout << "wrote " << options.episodes << (options.suboptimal ? " suboptimal" : " expert")
            << " episodes to " << absl::GetFlag(FLAGS_out) << "\n";
  return absl::OkStatus();
}

int Main(int argc, char** argv) {
  if (argc < 2 || std::string(argv[1]) == "--help" || std::string(argv[1]) == "-h" ||
      std::string(argv[1]) == "help") {
    std::cout << Usage();
    return argc < 2 ? 2 : 0;
  }
  const std::string name = argv[1];
  const Command* command = nullptr;
  for (const Command& c : Commands()) {
    if (name == c.name) command = &c;
  }
  if (command == nullptr) {
    std::cerr << "unknown command '" << name << "'\n\n" << Usage();
    return 2;
  }
  std::vector<std::string> given;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--help" || a == "-h" || a == "--helpfull") {
      std::cout << CommandHelp(*command);
      return 0;
    }
    given.push_back(a);
  }
  // train: the training options out of the arguments, the rest to Abseil.
  TrainOverrides overrides;
  if (name == "train") {
    absl::StatusOr<TrainOverrides> taken = TakeTrainFlags(&given);
    if (!taken.ok()) {
      std::cerr << "reds train: " << taken.status().message() << "\n";
      return 2;
    }
    overrides = *std::move(taken);
  }
  std::vector<char*> args = {argv[0]};
  for (std::string& a : given) args.push_back(a.data());
  absl::SetProgramUsageMessage(Usage());
  std::vector<char*> rest = absl::ParseCommandLine(static_cast<int>(args.size()), args.data());
  if (rest.size() > 1) {
    std::cerr << "unexpected argument '" << rest[1] << "'\n";
    return 2;
  }
  FLAGS_logtostderr = true;
  google::InitGoogleLogging(argv[0]);
  TuneAllocatorForTensors();
  absl::Status status;
  if (name == "train") status = RunTrain(overrides);
  else if (name == "score") status = RunScore();
  else if (name == "calibrate") status = RunCalibrate();
  else if (name == "relabel") status = RunRelabel();
  else if (name == "eval") status = RunEval();
  else if (name == "compare") status = RunCompare();
  else if (name == "epic") status = RunEpic();
  else if (name == "synth") status = RunSynth();
  if (!status.ok()) {
    std::cerr << "reds " << name << ": " << status.message() << " ["
              << absl::StatusCodeToString(status.code()) << "]\n";
    return status.code() == absl::StatusCode::kInvalidArgument ? 2 : 1;
  }
  return 0;
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) { return reds::Main(argc, argv); }
