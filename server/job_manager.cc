#include "server/job_manager.h"

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <filesystem>
#include <fstream>
#include <system_error>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "glog/logging.h"
#include "model/file_util.h"
#include "model/names.h"
#include "model/status_macros.h"

namespace reds {
namespace fs = std::filesystem;

namespace {

constexpr char kJobPrefix[] = "job-";

nlohmann::json ProgressToJson(const JobProgress& p) {
  return {{"step", p.step},
          {"total_steps", p.total_steps},
          {"loss", p.loss},
          {"epic", p.epic},
          {"progressive", p.progressive},
          {"contrastive", p.contrastive},
          {"failure_ranking", p.failure_ranking},
          {"steps_per_second", p.steps_per_second},
          {"eta_seconds", p.eta_seconds},
          {"validated", p.validated},
          {"validated_step", p.validated_step},
          {"val_epic", p.val_epic},
          {"val_precision", p.val_precision},
          {"episodes_done", p.episodes_done},
          {"episodes_total", p.episodes_total}};
}

JobProgress ProgressFromJson(const nlohmann::json& j) {
  JobProgress p;
  p.step = j.value("step", 0);
  p.total_steps = j.value("total_steps", 0);
  p.loss = j.value("loss", 0.0);
  p.epic = j.value("epic", 0.0);
  p.progressive = j.value("progressive", 0.0);
  p.contrastive = j.value("contrastive", 0.0);
  p.failure_ranking = j.value("failure_ranking", 0.0);
  p.steps_per_second = j.value("steps_per_second", 0.0);
  p.eta_seconds = j.value("eta_seconds", 0.0);
  p.validated = j.value("validated", false);
  p.validated_step = j.value("validated_step", 0);
  p.val_epic = j.value("val_epic", 0.0);
  p.val_precision = j.value("val_precision", 0.0);
  p.episodes_done = j.value("episodes_done", 0);
  p.episodes_total = j.value("episodes_total", 0);
  return p;
}

// Linux keeps a niceness per thread: PRIO_PROCESS with a thread id changes
// that thread alone, and threads it creates later start with its value.
void LowerThisThreadsPriority(int steps) {
  const id_t tid = static_cast<id_t>(syscall(SYS_gettid));
  errno = 0;
  const int now = getpriority(PRIO_PROCESS, tid);
  if (now == -1 && errno != 0) {
    PLOG(WARNING) << "job thread: cannot read its priority";
    return;
  }
  const int target = std::min(19, now + steps);
  if (setpriority(PRIO_PROCESS, tid, target) != 0) {
    PLOG(WARNING) << "job thread: cannot lower its priority to nice " << target;
  }
}

}  // namespace

const char* JobStateName(JobState state) {
  switch (state) {
    case JobState::kQueued:
      return "queued";
    case JobState::kRunning:
      return "running";
    case JobState::kSucceeded:
      return "succeeded";
    case JobState::kFailed:
      return "failed";
    case JobState::kCancelled:
      return "cancelled";
  }
  return "?";
}

bool IsFinal(JobState state) {
  return state == JobState::kSucceeded || state == JobState::kFailed ||
         state == JobState::kCancelled;
}

nlohmann::json JobRecordToJson(const JobRecord& r) {
  return {{"id", r.id},
          {"kind", r.spec.kind},
          {"model", r.spec.model},
          {"datasets", r.spec.datasets},
          {"model_version", r.spec.model_version},
          {"output_dataset", r.spec.output_dataset},
          {"request", r.spec.request},
          {"state", JobStateName(r.state)},
          {"error", r.error},
          {"created_ms", r.created_ms},
          {"started_ms", r.started_ms},
          {"finished_ms", r.finished_ms},
          {"progress", ProgressToJson(r.progress)},
          {"published_version", r.outcome.published_version},
          {"result_dataset", r.outcome.output_dataset},
          {"result", r.outcome.result},
          {"interrupted", r.interrupted},
          {"restarts", r.restarts}};
}

absl::StatusOr<JobRecord> JobRecordFromJson(const nlohmann::json& j) {
  try {
    JobRecord r;
    r.id = j.at("id").get<std::string>();
    r.spec.kind = j.at("kind").get<std::string>();
    r.spec.model = j.value("model", "");
    r.spec.datasets = j.value("datasets", std::vector<std::string>{});
    r.spec.model_version = j.value("model_version", int64_t{0});
    r.spec.output_dataset = j.value("output_dataset", "");
    r.spec.request = j.value("request", nlohmann::json::object());
    const std::string state = j.at("state").get<std::string>();
    bool known = false;
    for (JobState s : {JobState::kQueued, JobState::kRunning, JobState::kSucceeded,
                       JobState::kFailed, JobState::kCancelled}) {
      if (state == JobStateName(s)) {
        r.state = s;
        known = true;
      }
    }
    if (!known) return absl::InvalidArgumentError(absl::StrCat("unknown job state '", state, "'"));
    r.error = j.value("error", "");
    r.created_ms = j.value("created_ms", int64_t{0});
    r.started_ms = j.value("started_ms", int64_t{0});
    r.finished_ms = j.value("finished_ms", int64_t{0});
    r.progress = ProgressFromJson(j.value("progress", nlohmann::json::object()));
    r.outcome.published_version = j.value("published_version", int64_t{0});
    r.outcome.output_dataset = j.value("result_dataset", "");
    r.outcome.result = j.value("result", nlohmann::json());
    r.interrupted = j.value("interrupted", false);
    r.restarts = j.value("restarts", 0);
    return r;
  } catch (const nlohmann::json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat("malformed job record: ", e.what()));
  }
}

class JobManager::Context : public JobContext {
 public:
  Context(JobManager* manager, Job* job) : manager_(manager), job_(job), id_(job->record.id) {}
  const std::string& job_id() const override { return id_; }
  bool cancelled() const override { return job_->cancel.load(); }
  bool shutting_down() const override {
    absl::MutexLock lock(&manager_->mu_);
    return manager_->stop_;
  }
  void Report(const JobProgress& progress) override {
    absl::MutexLock lock(&manager_->mu_);
    JobProgress merged = progress;
    if (!progress.validated && job_->record.progress.validated) {
      // Keep the last validation alongside newer training steps.
      merged.validated = true;
      merged.validated_step = job_->record.progress.validated_step;
      merged.val_epic = job_->record.progress.val_epic;
      merged.val_precision = job_->record.progress.val_precision;
    }
    job_->record.progress = merged;
    const bool persist = progress.validated ||
                         absl::Now() - job_->last_persist >= manager_->options_.persist_interval;
    manager_->ChangedLocked(job_, persist);
  }

 private:
  JobManager* const manager_;
  Job* const job_;
  const std::string id_;
};

bool JobSlots::TryAcquire(const void* waiter) {
  absl::MutexLock lock(&mu_);
  auto in_line = std::find(line_.begin(), line_.end(), waiter);
  if (free_ > 0 && (line_.empty() || in_line == line_.begin())) {
    if (in_line != line_.end()) line_.erase(in_line);
    --free_;
    return true;
  }
  if (in_line == line_.end()) line_.push_back(waiter);
  return false;
}

void JobSlots::Release() {
  absl::MutexLock lock(&mu_);
  ++free_;
}

void JobSlots::Withdraw(const void* waiter) {
  absl::MutexLock lock(&mu_);
  line_.erase(std::remove(line_.begin(), line_.end(), waiter), line_.end());
}

int64_t JobManager::NowMs() { return absl::ToUnixMillis(absl::Now()); }

absl::StatusOr<std::unique_ptr<JobManager>> JobManager::Create(JobManagerOptions options) {
  if (options.dir.empty()) return absl::InvalidArgumentError("empty job folder");
  if (options.max_jobs < 1) return absl::InvalidArgumentError("max_jobs must be >= 1");
  if (options.max_queued < 0) return absl::InvalidArgumentError("max_queued must be >= 0");
  if (options.nice < 0 || options.nice > 19) {
    return absl::InvalidArgumentError(absl::StrCat("job nice (--job_nice) must be in 0..19, not ", options.nice));
  }
  std::error_code ec;
  fs::create_directories(options.dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create the job folder: ", ec.message()));
  std::unique_ptr<JobManager> manager(new JobManager(std::move(options)));
  absl::Status loaded = manager->Load();
  if (!loaded.ok()) return loaded;
  for (int i = 0; i < manager->options_.max_jobs; ++i) {
    manager->threads_.emplace_back([m = manager.get()] { m->Loop(); });
  }
  return manager;
}

absl::Status JobManager::Load() {
  absl::MutexLock lock(&mu_);
  std::error_code ec;
  for (fs::directory_iterator it(options_.dir, ec), end; !ec && it != end; it.increment(ec)) {
    const fs::path path = it->path();
    if (path.extension() != ".json" || path.filename().string().rfind(kJobPrefix, 0) != 0) continue;
    absl::StatusOr<std::string> text = ReadFile(path.string());
    if (!text.ok()) continue;
    nlohmann::json json = nlohmann::json::parse(*text, nullptr, /*allow_exceptions=*/false);
    absl::StatusOr<JobRecord> record =
        json.is_discarded() ? absl::InvalidArgumentError("not JSON") : JobRecordFromJson(json);
    if (!record.ok() || record->id + ".json" != path.filename().string()) {
      LOG(WARNING) << "ignoring job record " << path.filename() << ": "
                   << (record.ok() ? "id does not match the file" : record.status().ToString());
      continue;
    }
    int64_t number = 0;
    if (absl::SimpleAtoi(record->id.substr(sizeof(kJobPrefix) - 1), &number)) {
      next_number_ = std::max(next_number_, number + 1);
    }
    auto job = std::make_unique<Job>();
    job->record = *std::move(record);
    if (!IsFinal(job->record.state)) {
      job->record.state = JobState::kFailed;
      job->record.error = "server restarted before the job finished";
      job->record.finished_ms = NowMs();
      job->record.interrupted = true;
      PersistLocked(job->record);
    }
    const std::string id = job->record.id;
    jobs_[id] = std::move(job);
  }
  if (ec) return absl::InternalError(absl::StrCat("cannot read the job folder: ", ec.message()));
  return absl::OkStatus();
}

JobManager::~JobManager() { Stop(); }

void JobManager::Stop() {
  {
    absl::MutexLock lock(&mu_);
    if (!stop_) {
      stop_ = true;
      for (Job* job : queue_) {
        job->record.state = JobState::kFailed;
        job->record.error = "server shut down before the job started";
        job->record.finished_ms = NowMs();
        job->record.interrupted = true;
        job->work = nullptr;
        ChangedLocked(job, true);
      }
      queue_.clear();
      for (auto& [id, job] : jobs_) {
        if (job->record.state == JobState::kRunning) job->cancel = true;
      }
    }
  }
  for (std::thread& t : threads_) {
    if (t.joinable()) t.join();
  }
}

absl::Status JobManager::AcceptingLocked() const {
  if (stop_) return absl::UnavailableError("server is shutting down");
  if (static_cast<int>(queue_.size()) >= options_.max_queued) {
    return absl::ResourceExhaustedError(absl::StrCat(
        queue_.size(), " jobs are already waiting (", options_.max_queued_flag, " ",
        options_.max_queued, "): try again later"));
  }
  return absl::OkStatus();
}

absl::StatusOr<JobRecord> JobManager::SubmitPrepared(JobSpec spec, const Prepare& prepare) {
  absl::MutexLock submitting(&submit_mu_);
  std::string id;
  {
    absl::MutexLock lock(&mu_);
    RETURN_IF_ERROR(AcceptingLocked());
    id = absl::StrFormat("%s%06d", kJobPrefix, next_number_);
  }
  // Only submissions take numbers, one at a time: `id` stays the next one.
  ASSIGN_OR_RETURN(JobWork work, prepare(id));
  absl::MutexLock lock(&mu_);  // released before `work` goes on a refusal
  RETURN_IF_ERROR(AcceptingLocked());
  if (jobs_.count(id) > 0) return absl::InternalError(absl::StrCat("job ", id, " already exists"));
  ++next_number_;
  auto job = std::make_unique<Job>();
  job->record.id = id;
  job->record.spec = std::move(spec);
  job->record.state = JobState::kQueued;
  job->record.created_ms = NowMs();
  job->work = std::move(work);
  Job* raw = job.get();
  jobs_[id] = std::move(job);
  queue_.push_back(raw);
  ChangedLocked(raw, true);
  return raw->record;
}

absl::StatusOr<JobRecord> JobManager::Submit(JobSpec spec, JobWork work) {
  return SubmitPrepared(std::move(spec),
                        [&work](const std::string&) -> absl::StatusOr<JobWork> { return std::move(work); });
}

void JobManager::Loop() {
  if (options_.nice > 0) LowerThisThreadsPriority(options_.nice);
  while (true) {
    Job* job = nullptr;
    {
      absl::MutexLock lock(&mu_);
      // Out of line for a shared place while nothing waits here.
      if (options_.slots != nullptr && queue_.empty()) options_.slots->Withdraw(this);
      mu_.Await(absl::Condition(
          +[](JobManager* m) ABSL_EXCLUSIVE_LOCKS_REQUIRED(m->mu_) {
            return m->stop_ || !m->queue_.empty();
          },
          this));
      if (stop_) {
        if (options_.slots != nullptr) options_.slots->Withdraw(this);
        return;
      }
      if (options_.slots != nullptr && !options_.slots->TryAcquire(this)) {
        // Every shared place is taken, or another manager is ahead in line:
        // look again shortly; the job stays queued (and can be cancelled).
        mu_.AwaitWithTimeout(absl::Condition(&stop_), absl::Milliseconds(100));
        continue;
      }
      job = queue_.front();
      queue_.pop_front();
      job->record.state = JobState::kRunning;
      job->record.started_ms = NowMs();
      ChangedLocked(job, true);
    }
    Run(job);
    if (options_.slots != nullptr) options_.slots->Release();
  }
}

void JobManager::Run(Job* job) {
  Context context(this, job);
  absl::StatusOr<JobOutcome> outcome;
  try {
    outcome = job->work(context);
  } catch (const std::exception& e) {
    outcome = absl::InternalError(absl::StrCat("the job failed: ", e.what()));
  }
  // The work's captures (dataset pins, uploads, scratch folders) go before the
  // job is seen to end, without the lock: a watcher that sees the final state
  // can delete the datasets at once.
  JobWork done = nullptr;
  {
    absl::MutexLock lock(&mu_);
    done.swap(job->work);
  }
  done = nullptr;
  absl::MutexLock lock(&mu_);
  job->record.finished_ms = NowMs();
  if (outcome.ok()) {
    job->record.state = JobState::kSucceeded;
    job->record.outcome = *std::move(outcome);
  } else if (stop_) {
    job->record.state = JobState::kFailed;
    job->record.error = absl::StrCat("server shut down: ", outcome.status().message());
    job->record.interrupted = true;
  } else if (job->cancel.load() || outcome.status().code() == absl::StatusCode::kCancelled) {
    job->record.state = JobState::kCancelled;
    job->record.error = std::string(outcome.status().message());
  } else {
    job->record.state = JobState::kFailed;
    job->record.error = outcome.status().ToString();
  }
  LOG(INFO) << "job " << job->record.id << " (" << job->record.spec.kind << " "
            << job->record.spec.model << ") " << JobStateName(job->record.state)
            << (job->record.error.empty() ? "" : ": ") << job->record.error;
  ChangedLocked(job, true);
}

std::vector<std::string> JobManager::ResumeInterrupted(const Rebuild& rebuild, int max_restarts) {
  std::vector<JobRecord> offered;
  {
    absl::MutexLock lock(&mu_);
    for (auto& [id, job] : jobs_) {
      if (!job->record.interrupted || job->record.state != JobState::kFailed) continue;
      if (job->record.restarts >= max_restarts) {
        job->record.interrupted = false;
        job->record.error = absl::StrCat(job->record.error, "; not resumed: it was run again ",
                                         job->record.restarts, " times already");
        ChangedLocked(job.get(), true);
        continue;
      }
      offered.push_back(job->record);
    }
  }
  std::vector<std::string> resumed;
  for (const JobRecord& record : offered) {  // ascending ids: the oldest first
    absl::StatusOr<JobWork> work = rebuild(record);
    absl::MutexLock lock(&mu_);
    Job* job = jobs_.at(record.id).get();
    job->record.interrupted = false;
    if (!work.ok() || stop_) {
      job->record.error = absl::StrCat(job->record.error, "; not resumed: ",
                                       work.ok() ? "the server is stopping" : work.status().message());
      ChangedLocked(job, true);
      continue;
    }
    job->work = *std::move(work);
    job->record.state = JobState::kQueued;
    job->record.error.clear();
    job->record.started_ms = job->record.finished_ms = 0;
    ++job->record.restarts;
    job->cancel = false;
    queue_.push_back(job);
    LOG(INFO) << "job " << record.id << " (" << record.spec.kind << " " << record.spec.model
              << ") queued again after the restart (" << job->record.restarts << ")";
    ChangedLocked(job, true);
    resumed.push_back(record.id);
  }
  return resumed;
}

absl::StatusOr<JobRecord> JobManager::Get(const std::string& id) const {
  absl::MutexLock lock(&mu_);
  auto it = jobs_.find(id);
  if (it == jobs_.end()) return QuotingError(absl::StatusCode::kNotFound, "job '", id, "' not found");
  return it->second->record;
}

std::vector<JobRecord> JobManager::List() const {
  absl::MutexLock lock(&mu_);
  std::vector<JobRecord> out;
  for (auto it = jobs_.rbegin(); it != jobs_.rend(); ++it) out.push_back(it->second->record);
  return out;
}

absl::StatusOr<JobRecord> JobManager::Cancel(const std::string& id) {
  absl::MutexLock lock(&mu_);
  auto it = jobs_.find(id);
  if (it == jobs_.end()) return QuotingError(absl::StatusCode::kNotFound, "job '", id, "' not found");
  Job* job = it->second.get();
  if (IsFinal(job->record.state)) {
    return absl::FailedPreconditionError(
        absl::StrCat("job ", id, " already ended (", JobStateName(job->record.state), ")"));
  }
  job->cancel = true;
  if (job->record.state == JobState::kQueued) {
    queue_.erase(std::remove(queue_.begin(), queue_.end(), job), queue_.end());
    job->record.state = JobState::kCancelled;
    job->record.error = "cancelled before it started";
    job->record.finished_ms = NowMs();
    JobWork done = nullptr;
    done.swap(job->work);
    ChangedLocked(job, true);
    mu_.Unlock();
    done = nullptr;
    mu_.Lock();
  }
  return job->record;
}

absl::StatusOr<int64_t> JobManager::Subscribe(const std::string& id, Subscriber callback) {
  absl::MutexLock lock(&mu_);
  auto it = jobs_.find(id);
  if (it == jobs_.end()) return QuotingError(absl::StatusCode::kNotFound, "job '", id, "' not found");
  callback(it->second->record);
  if (IsFinal(it->second->record.state)) return 0;  // nothing more will come
  const int64_t token = next_token_++;
  subscribers_[token] = Subscription{id, std::move(callback)};
  return token;
}

void JobManager::Unsubscribe(int64_t token) {
  absl::MutexLock lock(&mu_);
  subscribers_.erase(token);
}

void JobManager::ChangedLocked(Job* job, bool persist) {
  ++job->record.revision;
  if (persist) {
    PersistLocked(job->record);
    job->last_persist = absl::Now();
  }
  const bool final_state = IsFinal(job->record.state);
  for (auto it = subscribers_.begin(); it != subscribers_.end();) {
    if (it->second.job != job->record.id) {
      ++it;
      continue;
    }
    it->second.callback(job->record);
    it = final_state ? subscribers_.erase(it) : std::next(it);
  }
}

void JobManager::PersistLocked(const JobRecord& record) {
  const std::string path = (fs::path(options_.dir) / (record.id + ".json")).string();
  absl::Status s = WriteFileAtomic(path, JobRecordToJson(record).dump(2) + "\n");
  if (!s.ok()) LOG(WARNING) << "cannot persist job " << record.id << ": " << s;
}

}  // namespace reds
