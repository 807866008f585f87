#include "server/stream_scorer.h"

#include <string_view>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "glog/logging.h"
#include "server/status_util.h"

namespace reds {
namespace {

int64_t NowNs() { return absl::GetCurrentTimeNanos(); }

}  // namespace

void UseScoreThreads(int threads) {
  thread_local bool done = false;
  if (done) return;
  done = true;
  SetComputeThreadsForThisThread(threads);
}

StreamScorer::StreamScorer(BatcherOptions options, int score_threads, ServerMetrics* metrics)
    : score_threads_(score_threads),
      metrics_(metrics),
      batcher_(
          options, [this](std::vector<std::unique_ptr<Item>>& batch) { RunBatch(batch); },
          [this](std::unique_ptr<Item> item, int64_t now_ns) { Expire(std::move(item), now_ns); }) {}

StreamScorer::~StreamScorer() { Stop(); }

absl::Status StreamScorer::Admit(int64_t deadline_ns) const {
  absl::Status admitted = batcher_.Admit(deadline_ns);
  if (!admitted.ok()) metrics_->steps_refused->Get({"overload"})->Increment();
  return admitted;
}

absl::Status StreamScorer::Submit(Step step) {
  auto item = std::make_unique<Item>();
  item->group = &step.session->model();
  item->session = step.session;
  item->deadline_ns = step.deadline_ns;
  item->step = std::move(step);
  const char* refused = nullptr;
  absl::Status submitted = batcher_.Submit(item, &refused);
  // Refusals for load only (a stopping server's UNAVAILABLE is not one).
  if (!submitted.ok() && refused != nullptr && std::string_view(refused) != "stopped") {
    metrics_->steps_refused->Get({refused})->Increment();
  }
  return submitted;
}

void StreamScorer::AddSession(const RewardModel* model) { batcher_.AddSession(model); }
void StreamScorer::RemoveSession(const RewardModel* model) { batcher_.RemoveSession(model); }
void StreamScorer::Stop() { batcher_.Stop(); }

void StreamScorer::Expire(std::unique_ptr<Item> item, int64_t now_ns) {
  metrics_->steps_refused->Get({"deadline"})->Increment();
  const Step& step = item->step;
  StepTiming timing;
  timing.queue_us = (now_ns - item->enqueued_ns) / 1000;
  step.done(absl::DeadlineExceededError(absl::StrCat(
                "step ", step.index, " waited ", (now_ns - item->enqueued_ns) / 1000000,
                " ms for the model, over its budget (step_timeout ",
                absl::ToInt64Milliseconds(step.step_timeout),
                " ms); it was not scored: send it again or skip it")),
            timing);
}

void StreamScorer::RunBatch(std::vector<std::unique_ptr<Item>>& batch) {
  UseScoreThreads(score_threads_);
  const int64_t batch_start_ns = NowNs();
  // The frames of the batch, decoded here: a step whose frames are bad is
  // answered at once and left out of the model call.
  std::vector<StepFrames> frames(batch.size());  // [step] (cameras)
  std::vector<int64_t> decode_us(batch.size(), 0);
  std::vector<RewardModel::StreamStep> steps;
  std::vector<size_t> scored;  // batch index of steps[k]
  steps.reserve(batch.size());
  scored.reserve(batch.size());
  for (size_t i = 0; i < batch.size(); ++i) {
    Step& step = batch[i]->step;
    const int64_t decode_start = NowNs();
    absl::Status decoded = GuardedCall([&] { return step.decode(&frames[i]); });
    decode_us[i] = (NowNs() - decode_start) / 1000;
    if (!decoded.ok()) {
      StepTiming timing;
      timing.queue_us = (batch_start_ns - batch[i]->enqueued_ns) / 1000;
      timing.decode_us = decode_us[i];
      step.done(std::move(decoded), timing);
      continue;
    }
    steps.push_back({step.session, &frames[i]});
    scored.push_back(i);
  }
  if (steps.empty()) return;
  const RewardModel& model = steps.front().session->model();
  std::vector<absl::StatusOr<StepScore>> results;
  ScoreTiming model_timing;
  const int64_t model_start_ns = NowNs();
  // The model reports errors as statuses; anything it throws all the same
  // fails this batch only (every step of it gets INTERNAL in its stream).
  absl::Status status =
      GuardedCall([&]() { return model.ScoreStreamSteps(steps, &results, &model_timing); });
  const int64_t model_end_ns = NowNs();
  metrics_->batch_size->Observe(static_cast<double>(steps.size()));
  metrics_->frames_encoded->Increment(model_timing.frames_encoded);
  if (status.ok() && results.size() != steps.size()) {
    status = absl::InternalError("the model returned a wrong number of results");
  }
  if (!status.ok()) {
    LOG(WARNING) << "a model batch of " << steps.size() << " steps failed: " << status;
  }
  for (size_t k = 0; k < scored.size(); ++k) {
    const size_t i = scored[k];
    StepTiming timing;
    timing.queue_us = (batch_start_ns - batch[i]->enqueued_ns) / 1000;
    timing.decode_us = decode_us[i];
    timing.compute_us = (model_end_ns - model_start_ns) / 1000;
    timing.batch_size = static_cast<int>(steps.size());
    timing.frames_encoded = model_timing.frames_encoded;
    batch[i]->step.done(status.ok() ? std::move(results[k]) : absl::StatusOr<StepScore>(status),
                        timing);
  }
}

}  // namespace reds
