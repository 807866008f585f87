#include "model/evaluation.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "model/metrics.h"
#include "model/relabel.h"
#include "model/status_macros.h"

namespace reds {
namespace {

// The model's cameras as indices into the episode's cameras.
absl::StatusOr<std::vector<int>> CameraIndices(const RewardModel& model, const EpisodeInfo& info) {
  std::vector<int> out;
  for (const std::string& camera : model.architecture().cameras) {
    auto it = std::find(info.cameras.begin(), info.cameras.end(), camera);
    if (it == info.cameras.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat("episode ", info.id, " has no camera '", camera, "' that the model needs"));
    }
    out.push_back(static_cast<int>(it - info.cameras.begin()));
  }
  return out;
}

absl::StatusOr<std::vector<StepFrames>> LoadEpisodeFrames(const RewardModel& model,
                                                          const Episode& episode) {
  const EpisodeInfo& info = episode.info();
  ASSIGN_OR_RETURN(std::vector<int> cameras, CameraIndices(model, info));
  std::vector<StepFrames> frames(static_cast<size_t>(info.num_steps));
  for (int t = 0; t < info.num_steps; ++t) {
    for (int c : cameras) {
      ASSIGN_OR_RETURN(cv::Mat m, episode.LoadFrame(c, t));
      frames[static_cast<size_t>(t)].push_back(std::move(m));
    }
  }
  return frames;
}

absl::StatusOr<std::shared_ptr<const Subtasks>> SubtasksFor(const RewardModel& model,
                                                            const EpisodeInfo& info) {
  auto known = model.TaskSubtasks(info.task);
  if (known.ok() && (*known)->instructions() == info.instructions) return known;
  return model.MakeSubtasks(info.instructions);
}

struct Accumulator {
  int episodes = 0;
  std::vector<double> predicted, truth;
  std::vector<int> predicted_subtask, true_subtask;
};

EvalRow Finish(const std::string& split, const Accumulator& a) {
  EvalRow row;
  row.split = split;
  row.episodes = a.episodes;
  row.frames = static_cast<int>(a.truth.size());
  auto epic = EpicDistance(a.predicted, a.truth);
  row.epic = epic.ok() ? *epic : std::nan("");
  row.precision = SubtaskPrecision(a.predicted_subtask, a.true_subtask);
  return row;
}

// The model's view of frames already loaded for every camera of an episode:
// frames[c][t] -> steps[t][model camera].
std::vector<StepFrames> ModelSteps(const std::vector<std::vector<cv::Mat>>& frames,
                                   const std::vector<int>& cameras, int num_steps) {
  std::vector<StepFrames> steps(static_cast<size_t>(num_steps));
  for (int t = 0; t < num_steps; ++t) {
    for (int c : cameras) steps[static_cast<size_t>(t)].push_back(frames[static_cast<size_t>(c)][static_cast<size_t>(t)]);
  }
  return steps;
}

}  // namespace

absl::StatusOr<std::vector<StepScore>> ScoreDatasetEpisode(const RewardModel& model,
                                                           const Episode& episode,
                                                           bool monotonic) {
  ASSIGN_OR_RETURN(std::vector<StepFrames> frames, LoadEpisodeFrames(model, episode));
  ASSIGN_OR_RETURN(std::shared_ptr<const Subtasks> subtasks, SubtasksFor(model, episode.info()));
  SessionOptions options;
  options.monotonic = monotonic;
  return model.ScoreEpisode(frames, *subtasks, 64, nullptr, options);
}

absl::StatusOr<std::vector<EvalRow>> EvaluateEpisodes(const RewardModel& model,
                                                      const std::vector<const Episode*>& episodes,
                                                      bool monotonic) {
  Accumulator expert, other, all;
  for (const Episode* episode : episodes) {
    const EpisodeInfo& info = episode->info();
    const bool labelled = std::any_of(info.labels.begin(), info.labels.end(),
                                      [](int l) { return l >= 0; });
    if (!labelled) continue;
    ASSIGN_OR_RETURN(std::vector<StepFrames> frames, LoadEpisodeFrames(model, *episode));
    ASSIGN_OR_RETURN(std::shared_ptr<const Subtasks> subtasks, SubtasksFor(model, info));
    SessionOptions options;
    options.monotonic = monotonic;
    ASSIGN_OR_RETURN(std::vector<StepScore> steps,
                     model.ScoreEpisode(frames, *subtasks, 64, nullptr, options));
    Accumulator& split = info.source == EpisodeSource::kExpert ? expert : other;
    for (Accumulator* a : {&split, &all}) {
      a->episodes++;
      for (int t = 0; t < info.num_steps; ++t) {
        const int label = info.labels[static_cast<size_t>(t)];
        if (label < 0) continue;
        const bool failed = info.failed_at(t);
        a->predicted.push_back(steps[static_cast<size_t>(t)].reward);
        a->truth.push_back(GroundTruthReward(label, failed));
        // Identification precision counts the frames with a subtask to find.
        a->predicted_subtask.push_back(steps[static_cast<size_t>(t)].subtask);
        a->true_subtask.push_back(failed ? kUnlabelled : label);
      }
    }
  }
  return std::vector<EvalRow>{Finish("expert", expert), Finish("non-expert", other),
                              Finish("all", all)};
}

absl::StatusOr<std::vector<EvalRow>> Evaluate(const RewardModel& model, const Dataset& data,
                                              bool monotonic) {
  std::vector<const Episode*> episodes;
  for (int i = 0; i < data.num_episodes(); ++i) episodes.push_back(&data.episode(i));
  return EvaluateEpisodes(model, episodes, monotonic);
}

std::string FormatEvalTable(const std::vector<EvalRow>& rows) {
  std::string out = absl::StrFormat("%-12s %9s %8s %10s %10s\n", "split", "episodes", "frames",
                                    "EPIC", "precision");
  for (const EvalRow& r : rows) {
    if (r.frames == 0) {
      absl::StrAppendFormat(&out, "%-12s %9d %8d %10s %10s\n", r.split, r.episodes, r.frames, "-", "-");
    } else {
      absl::StrAppendFormat(&out, "%-12s %9d %8d %10.4f %9.1f%%\n", r.split, r.episodes, r.frames,
                            r.epic, 100.0 * r.precision);
    }
  }
  return out;
}

absl::Status RelabelDataset(const RewardModel& model, const Dataset& data,
                            const std::string& out_dir) {
  ASSIGN_OR_RETURN(std::unique_ptr<DatasetWriter> writer, DatasetWriter::Create(out_dir));
  for (int i = 0; i < data.num_episodes(); ++i) {
    const Episode& episode = data.episode(i);
    EpisodeInfo info = episode.info();
    // Every camera of the episode is copied, not only the model's.
    std::vector<std::vector<cv::Mat>> frames(info.cameras.size());
    for (size_t c = 0; c < info.cameras.size(); ++c) {
      for (int t = 0; t < info.num_steps; ++t) {
        ASSIGN_OR_RETURN(cv::Mat m, episode.LoadFrame(static_cast<int>(c), t));
        frames[c].push_back(std::move(m));
      }
    }
    if (info.source != EpisodeSource::kExpert) {
      ASSIGN_OR_RETURN(std::vector<int> cameras, CameraIndices(model, info));
      ASSIGN_OR_RETURN(std::shared_ptr<const Subtasks> subtasks, SubtasksFor(model, info));
      ASSIGN_OR_RETURN(std::vector<StepScore> steps,
                       model.ScoreEpisode(ModelSteps(frames, cameras, info.num_steps), *subtasks));
      const CursorOptions options = model.CursorOptionsFor(*subtasks);
      std::vector<std::vector<double>> scores;
      for (const StepScore& s : steps) scores.push_back(s.score);
      RelabelResult relabelled = RelabelScores(scores, options);
      info.labels = relabelled.labels;
      info.failed_from = relabelled.failed_from;
      info.source = EpisodeSource::kRelabelled;
    }
    info.id.clear();
    auto added = writer->Add(info, frames);
    if (!added.ok()) return added.status();
  }
  return absl::OkStatus();
}

}  // namespace reds
