#include "server/episode_upload.h"

#include <filesystem>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/names.h"
#include "model/status_macros.h"

namespace reds {

absl::Status EpisodeAssembler::NoOpenEpisode(const char* what) const {
  if (episode_.has_value()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "episode ", episodes_done_, ": ", frames_.empty() ? 0 : frames_[0].size(), " of ",
        episode_->num_steps, " steps were sent before ", what));
  }
  return absl::OkStatus();
}

absl::Status EpisodeAssembler::Begin(const v1::EpisodeHeader& h) {
  // The request's bounds before the library's rules, whose messages
  // repeat the values.
  const std::string where = absl::StrCat("episode ", episodes_done_, ": ");
  RETURN_IF_ERROR(PrefixStatus(where, CheckTaskName(h.task())));
  RETURN_IF_ERROR(PrefixStatus(where, CheckInstructions(h.instructions(), rules_.limits)));
  for (const std::string& camera : h.cameras()) {
    RETURN_IF_ERROR(PrefixStatus(where, ValidateName("camera", camera)));
  }
  if (h.source().size() > kMaxNameLength) {
    return QuotingError(absl::StatusCode::kInvalidArgument,
                        absl::StrCat(where, "unknown episode source '"), h.source(),
                        "' (expected expert, rollout or relabelled)");
  }
  EpisodeInfo info;
  info.task = h.task();
  info.instructions.assign(h.instructions().begin(), h.instructions().end());
  info.cameras.assign(h.cameras().begin(), h.cameras().end());
  info.num_steps = h.num_steps();
  info.labels.assign(h.labels().begin(), h.labels().end());
  info.failed_from = h.has_failed_from() ? h.failed_from() : -1;
  info.success = h.success();
  ASSIGN_OR_RETURN(info.source, ParseEpisodeSource(h.source().empty() ? "expert" : h.source()));
  info.dense_reward.assign(h.dense_reward().begin(), h.dense_reward().end());
  if (info.num_steps < 1 || info.num_steps > kMaxUploadSteps) {
    return absl::InvalidArgumentError(absl::StrCat("episode ", episodes_done_, ": num_steps ",
                                                   info.num_steps, " is not in [1, ",
                                                   kMaxUploadSteps, "]"));
  }
  // The library's rules, checked before any frame arrives (the frame size
  // is checked with the frames).
  info.height = info.width = 1;
  absl::Status valid = ValidateEpisodeInfo(info);
  if (!valid.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("episode ", episodes_done_, ": ", valid.message()));
  }
  info.height = info.width = 0;
  episode_ = std::move(info);
  frames_.assign(episode_->cameras.size(), {});
  return absl::OkStatus();
}

absl::Status EpisodeAssembler::AddStep(const v1::StepFrames& step) {
  if (!episode_.has_value()) return absl::InvalidArgumentError("StepFrames before an EpisodeHeader");
  const int t = static_cast<int>(frames_[0].size());
  const std::string what = absl::StrCat("episode ", episodes_done_, " step ", t);
  if (episode_->height == 0) {
    // The first frame decides the episode's frame size.
    if (step.frames_size() == 0) return absl::InvalidArgumentError(absl::StrCat(what, ": no frames"));
    const v1::Frame& f = step.frames(0);
    int width = 0, height = 0;
    if (f.has_raw()) {
      height = f.raw().height();
      width = f.raw().width();
    } else {
      const ImageHeader header = PeekImageHeader(f.encoded(), &width, &height);
      if (header == ImageHeader::kNotAnImage) {
        return absl::InvalidArgumentError(
            absl::StrCat(what, ": the first frame is neither raw RGB nor a PNG / JPEG file"));
      }
      if (header == ImageHeader::kCorrupt) {
        return absl::InvalidArgumentError(absl::StrCat(
            what, ": the first frame could not be decoded (corrupt PNG/JPEG header)"));
      }
    }
    if (height < 1 || height != width) {
      return absl::InvalidArgumentError(absl::StrCat(
          what, ": frames must be square (height x width ", height, "x", width, ")"));
    }
    const int64_t bytes = int64_t{episode_->num_steps} * static_cast<int64_t>(frames_.size()) *
                          height * width * 3;
    if (bytes > kMaxUploadEpisodeBytes) {
      return absl::ResourceExhaustedError(absl::StrCat(
          what, ": the episode would hold ", bytes, " bytes of pixels, over the limit of ",
          kMaxUploadEpisodeBytes, ": split it"));
    }
    episode_->height = episode_->width = height;
    google::protobuf::RepeatedPtrField<std::string> names(episode_->cameras.begin(),
                                                          episode_->cameras.end());
    ASSIGN_OR_RETURN(layout_, MakeCameraLayout(names, episode_->cameras, height,
                                               rules_.max_frame_bytes));
    layout_.decoder = rules_.decoder;
  }
  StepFrames converted;
  RETURN_IF_ERROR(ConvertStep(step, layout_, what, &converted));
  for (size_t c = 0; c < converted.size(); ++c) frames_[c].push_back(converted[c].clone());
  if (static_cast<int>(frames_[0].size()) < episode_->num_steps) return absl::OkStatus();
  absl::StatusOr<std::string> added = writer_->Add(*episode_, frames_);
  if (!added.ok()) {
    return absl::Status(added.status().code(),
                        absl::StrCat("episode ", episodes_done_, ": ", added.status().message()));
  }
  ++episodes_done_;
  episode_.reset();
  frames_.clear();
  return absl::OkStatus();
}

absl::Status UploadSession::Handle(const v1::UploadEpisodesRequest& message) {
  switch (message.kind_case()) {
    case v1::UploadEpisodesRequest::kStart: {
      if (upload_ != nullptr) return absl::InvalidArgumentError("a second UploadStart");
      RETURN_IF_ERROR(datasets_->CheckQuota());
      ASSIGN_OR_RETURN(upload_, datasets_->BeginUpload(message.start().dataset()));
      assembler_.emplace(&upload_->writer(), rules_);
      return absl::OkStatus();
    }
    case v1::UploadEpisodesRequest::kEpisode:
      RETURN_IF_ERROR(NeedStart());
      RETURN_IF_ERROR(assembler_->NoOpenEpisode("the next EpisodeHeader"));
      RETURN_IF_ERROR(datasets_->CheckQuota());
      return assembler_->Begin(message.episode());
    case v1::UploadEpisodesRequest::kStep:
      RETURN_IF_ERROR(NeedStart());
      // The quota is checked every kQuotaCheckSteps steps (a look at the
      // folders), at every header and at the commit.
      if (++steps_ % kQuotaCheckSteps == 0) RETURN_IF_ERROR(datasets_->CheckQuota());
      return assembler_->AddStep(message.step());
    case v1::UploadEpisodesRequest::kCommit: {
      RETURN_IF_ERROR(NeedStart());
      RETURN_IF_ERROR(assembler_->NoOpenEpisode("UploadCommit"));
      RETURN_IF_ERROR(datasets_->CheckQuota());
      const std::string name = upload_->name();
      assembler_.reset();
      absl::Status committed = upload_->Commit();
      upload_.reset();
      RETURN_IF_ERROR(committed);
      ASSIGN_OR_RETURN(DatasetSummaryInfo summary, datasets_->Get(name));
      LOG(INFO) << "dataset " << name << " uploaded: " << summary.episodes << " episodes, "
                << summary.steps << " steps";
      summary_ = std::move(summary);
      return absl::OkStatus();
    }
    default:
      return absl::InvalidArgumentError("an UploadEpisodesRequest with nothing set");
  }
}

absl::Status UploadSession::NeedStart() const {
  if (upload_ == nullptr) return absl::InvalidArgumentError("UploadStart must come first");
  return absl::OkStatus();
}

absl::StatusOr<JobRecord> SubmitRelabel(
    Lifecycle& lifecycle, DatasetStore& datasets, RelabelJobRequest request,
    const google::protobuf::RepeatedPtrField<v1::InlineEpisode>& episodes,
    const EpisodeRules& rules) {
  // Inline episodes and an output dataset add to what the store holds.
  if (!episodes.empty() || !request.output_dataset.empty()) RETURN_IF_ERROR(datasets.CheckQuota());
  if (!episodes.empty()) {
    if (!request.dataset.empty()) {
      return absl::InvalidArgumentError("give a dataset or inline episodes, not both");
    }
    ASSIGN_OR_RETURN(request.inline_dir, datasets.MakeScratchDir());
    absl::Status written = [&]() -> absl::Status {
      ASSIGN_OR_RETURN(std::unique_ptr<DatasetWriter> writer,
                       DatasetWriter::Create(request.inline_dir));
      EpisodeAssembler assembler(writer.get(), rules);
      for (const v1::InlineEpisode& episode : episodes) {
        RETURN_IF_ERROR(assembler.Begin(episode.header()));
        if (episode.steps_size() != episode.header().num_steps()) {
          return absl::InvalidArgumentError(
              absl::StrCat("episode ", assembler.episodes_done(), ": ", episode.steps_size(),
                           " steps for num_steps ", episode.header().num_steps()));
        }
        for (const v1::StepFrames& step : episode.steps()) RETURN_IF_ERROR(assembler.AddStep(step));
      }
      return absl::OkStatus();
    }();
    if (!written.ok()) {
      std::error_code ec;
      std::filesystem::remove_all(request.inline_dir, ec);
      return written;
    }
  }
  return lifecycle.SubmitRelabel(request);
}

}  // namespace reds
