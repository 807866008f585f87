#include "server/model_servable.h"

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/artefact.h"
#include "model/status_macros.h"

namespace reds {

namespace {
constexpr size_t kMaxCachedSubtasks = 256;
}  // namespace

RewardServable::RewardServable(std::shared_ptr<const RewardModel> model, std::string manifest_json)
    : model_(std::move(model)), manifest_json_(std::move(manifest_json)) {}

absl::StatusOr<std::shared_ptr<const Subtasks>> RewardServable::GetSubtasks(
    const std::string& task, const std::vector<std::string>& instructions) const {
  // One Subtasks object per distinct set, so that sessions sharing it are
  // scored together in a batch.
  std::vector<std::string> key = instructions;
  std::string task_name = task;
  if (instructions.empty()) {
    if (task_name.empty()) {
      if (model_->manifest().tasks.empty()) {
        return absl::InvalidArgumentError(
            "the model has no training tasks: give the subtask instructions");
      }
      task_name = model_->manifest().tasks.front().name;
    }
    key = {std::string("\x01task"), task_name};
  }
  {
    absl::MutexLock lock(&mu_);
    auto it = cache_.find(key);
    if (it != cache_.end()) return it->second;
  }
  std::shared_ptr<const Subtasks> subtasks;
  if (instructions.empty()) {
    ASSIGN_OR_RETURN(subtasks, model_->TaskSubtasks(task_name));
  } else {
    ASSIGN_OR_RETURN(subtasks, model_->MakeSubtasks(instructions));
  }
  absl::MutexLock lock(&mu_);
  if (cache_.size() >= kMaxCachedSubtasks) cache_.clear();
  cache_.emplace(key, subtasks);
  return subtasks;
}

absl::StatusOr<std::shared_ptr<const Servable>> RewardModelLoader::Load(const std::string& model,
                                                                        int64_t version,
                                                                        const std::string& dir) {
  ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> loaded, RewardModel::Load(dir, options_));
  LOG(INFO) << "model " << model << " version " << version << ": serving forward "
            << loaded->serving_forward();
  auto servable = std::make_shared<RewardServable>(loaded, ManifestToJson(loaded->manifest()).dump());
  // Warm-up: one episode of `window` blank steps and one stream step.
  std::shared_ptr<const Subtasks> subtasks;
  if (!loaded->manifest().tasks.empty()) {
    ASSIGN_OR_RETURN(subtasks, servable->GetSubtasks("", {}));
  } else {
    ASSIGN_OR_RETURN(subtasks, servable->GetSubtasks("", {"warm up"}));
  }
  const int size = loaded->architecture().frame_size;
  StepFrames blank;
  for (int c = 0; c < loaded->num_cameras(); ++c) {
    blank.push_back(cv::Mat(size, size, CV_8UC3, cv::Scalar(0, 0, 0)));
  }
  std::vector<StepFrames> episode(static_cast<size_t>(std::max(1, loaded->window())), blank);
  absl::StatusOr<std::vector<StepScore>> scores = loaded->ScoreEpisode(episode, *subtasks);
  if (!scores.ok()) {
    return absl::Status(scores.status().code(),
                        absl::StrCat("warm-up failed: ", scores.status().message()));
  }
  std::unique_ptr<StreamSession> session = StreamSession::Create(loaded, subtasks);
  absl::StatusOr<StepScore> step = session->Step(blank);
  if (!step.ok()) {
    return absl::Status(step.status().code(),
                        absl::StrCat("warm-up stream step failed: ", step.status().message()));
  }
  return std::shared_ptr<const Servable>(std::move(servable));
}

}  // namespace reds
