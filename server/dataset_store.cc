#include "server/dataset_store.h"

#include <algorithm>
#include <filesystem>
#include <random>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "glog/logging.h"
#include "model/names.h"
#include "model/status_macros.h"

namespace reds {
namespace fs = std::filesystem;

namespace {

constexpr char kUploadPrefix[] = ".upload-";

std::string RandomTag() {
  static thread_local std::mt19937_64 rng(std::random_device{}());
  return absl::StrCat(absl::Hex(rng(), absl::kZeroPad16));
}

int64_t FolderBytes(const fs::path& dir) {
  int64_t total = 0;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    std::error_code size_ec;
    if (it->is_regular_file(size_ec)) {
      const auto size = it->file_size(size_ec);
      if (!size_ec) total += static_cast<int64_t>(size);
    }
  }
  return total;
}

}  // namespace

absl::StatusOr<std::unique_ptr<DatasetStore>> DatasetStore::Open(const std::string& root,
                                                                int64_t max_bytes) {
  if (root.empty()) return absl::InvalidArgumentError("empty data root");
  std::error_code ec;
  fs::create_directories(root, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create the data root: ", ec.message()));
  for (fs::directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.rfind(kUploadPrefix, 0) == 0 || name.rfind(".deleting-", 0) == 0 ||
        name.rfind(".scratch-", 0) == 0) {
      LOG(INFO) << "removing an unfinished upload or delete: " << name;
      std::error_code rm_ec;
      fs::remove_all(it->path(), rm_ec);
    }
  }
  if (ec) return absl::InternalError(absl::StrCat("cannot read the data root: ", ec.message()));
  return std::unique_ptr<DatasetStore>(new DatasetStore(root, max_bytes));
}

DatasetStore::~DatasetStore() = default;

int64_t DatasetStore::StoredBytes() const {
  absl::MutexLock lock(&mu_);
  int64_t total = 0;
  std::error_code ec;
  for (fs::directory_iterator it(root_, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (IsSafeName(name)) {  // a committed dataset: its summary is cached
      absl::StatusOr<DatasetSummaryInfo> summary = SummaryLocked(name);
      if (summary.ok()) total += summary->bytes;
    } else if (name.rfind(kUploadPrefix, 0) == 0 || name.rfind(".scratch-", 0) == 0) {
      total += FolderBytes(it->path());
    }
  }
  return total;
}

absl::Status DatasetStore::CheckQuota() const {
  if (max_bytes_ <= 0) return absl::OkStatus();
  const int64_t stored = StoredBytes();
  if (stored <= max_bytes_) return absl::OkStatus();
  return absl::ResourceExhaustedError(absl::StrCat(
      "tenant quota: the datasets hold ", stored, " bytes, over the ", max_bytes_,
      " this tenant may store (--tenant_max_dataset_bytes); delete datasets to make room"));
}

absl::StatusOr<std::string> DatasetStore::MakeScratchDir() {
  const fs::path dir = fs::path(root_) / absl::StrCat(".scratch-", RandomTag());
  std::error_code ec;
  if (!fs::create_directory(dir, ec) || ec) {
    return absl::InternalError(absl::StrCat("cannot create a scratch folder: ", ec.message()));
  }
  return dir.string();
}

std::string DatasetStore::PathOf(const std::string& name) const {
  return (fs::path(root_) / name).string();
}

bool DatasetStore::ExistsLocked(const std::string& name) const {
  std::error_code ec;
  return fs::is_directory(fs::path(root_) / name, ec);
}

absl::StatusOr<std::unique_ptr<DatasetStore::Upload>> DatasetStore::BeginUpload(
    const std::string& name) {
  RETURN_IF_ERROR(ValidateName("dataset", name));
  absl::MutexLock lock(&mu_);
  if (ExistsLocked(name)) {
    return absl::AlreadyExistsError(absl::StrCat(
        "dataset '", name, "' already exists (datasets are immutable: upload under a new name)"));
  }
  if (uploading_.count(name) > 0) {
    return absl::AlreadyExistsError(absl::StrCat("dataset '", name, "' is being uploaded"));
  }
  const std::string staging =
      (fs::path(root_) / absl::StrCat(kUploadPrefix, name, "-", RandomTag())).string();
  ASSIGN_OR_RETURN(std::unique_ptr<DatasetWriter> writer, DatasetWriter::Create(staging));
  uploading_.insert(name);
  return std::unique_ptr<Upload>(new Upload(this, name, staging, std::move(writer)));
}

DatasetStore::Upload::Upload(DatasetStore* store, std::string name, std::string staging,
                             std::unique_ptr<DatasetWriter> writer)
    : store_(store), name_(std::move(name)), staging_(std::move(staging)),
      writer_(std::move(writer)) {}

DatasetStore::Upload::~Upload() {
  if (done_) return;
  std::error_code ec;
  fs::remove_all(staging_, ec);
  store_->Finish(name_);
}

absl::Status DatasetStore::Upload::Commit() {
  if (done_) return absl::FailedPreconditionError("the upload is already finished");
  done_ = true;
  absl::Status status;
  if (writer_->num_episodes() == 0) {
    status = absl::InvalidArgumentError(
        absl::StrCat("dataset '", name_, "': an upload needs at least one episode"));
  } else {
    absl::MutexLock lock(&store_->mu_);
    std::error_code ec;
    fs::rename(staging_, store_->PathOf(name_), ec);
    if (ec) {
      status = absl::InternalError(
          absl::StrCat("cannot commit dataset '", name_, "': ", ec.message()));
    }
  }
  writer_.reset();
  if (!status.ok()) {
    std::error_code ec;
    fs::remove_all(staging_, ec);
  }
  store_->Finish(name_);
  return status;
}

void DatasetStore::Finish(const std::string& name) {
  absl::MutexLock lock(&mu_);
  uploading_.erase(name);
}

absl::StatusOr<std::shared_ptr<DatasetStore::Pins>> DatasetStore::Pin(
    const std::vector<std::string>& names, const std::string& holder) {
  absl::MutexLock lock(&mu_);
  for (const std::string& name : names) {
    RETURN_IF_ERROR(ValidateName("dataset", name));
    if (!ExistsLocked(name)) {
      return absl::NotFoundError(absl::StrCat("dataset '", name, "' not found"));
    }
  }
  for (const std::string& name : names) pins_[name].insert(holder);
  return std::shared_ptr<Pins>(new Pins(this, names, holder));
}

DatasetStore::Pins::~Pins() { store_->Unpin(names_, holder_); }

void DatasetStore::Unpin(const std::vector<std::string>& names, const std::string& holder) {
  absl::MutexLock lock(&mu_);
  for (const std::string& name : names) {
    auto it = pins_.find(name);
    if (it == pins_.end()) continue;
    auto h = it->second.find(holder);
    if (h != it->second.end()) it->second.erase(h);
    if (it->second.empty()) pins_.erase(it);
  }
}

absl::StatusOr<DatasetSummaryInfo> DatasetStore::SummaryLocked(const std::string& name) const {
  DatasetSummaryInfo summary;
  auto cached = summaries_.find(name);
  if (cached != summaries_.end()) {
    summary = cached->second;
  } else {
    ASSIGN_OR_RETURN(std::unique_ptr<Dataset> data, Dataset::Open(PathOf(name)));
    summary.name = name;
    summary.episodes = data->num_episodes();
    std::set<std::string> tasks;
    for (int i = 0; i < data->num_episodes(); ++i) {
      const EpisodeInfo& info = data->episode(i).info();
      summary.steps += info.num_steps;
      tasks.insert(info.task);
      ++summary.sources[EpisodeSourceName(info.source)];
      if (i == 0) {
        summary.cameras = info.cameras;
        summary.frame_size = info.height;
      }
    }
    summary.tasks.assign(tasks.begin(), tasks.end());
    summary.bytes = FolderBytes(PathOf(name));
    summaries_[name] = summary;
  }
  summary.used_by.clear();
  auto pins = pins_.find(name);
  if (pins != pins_.end()) {
    std::set<std::string> holders(pins->second.begin(), pins->second.end());
    summary.used_by.assign(holders.begin(), holders.end());
  }
  return summary;
}

std::vector<DatasetSummaryInfo> DatasetStore::List() const {
  std::vector<std::string> names;
  std::error_code ec;
  for (fs::directory_iterator it(root_, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    std::error_code dir_ec;
    if (IsSafeName(name) && it->is_directory(dir_ec)) names.push_back(name);
  }
  std::sort(names.begin(), names.end());
  std::vector<DatasetSummaryInfo> out;
  absl::MutexLock lock(&mu_);
  for (const std::string& name : names) {
    absl::StatusOr<DatasetSummaryInfo> summary = SummaryLocked(name);
    if (summary.ok()) {
      out.push_back(*std::move(summary));
    } else {
      LOG(WARNING) << "dataset " << name << " unreadable: " << summary.status();
    }
  }
  return out;
}

absl::StatusOr<DatasetSummaryInfo> DatasetStore::Get(const std::string& name) const {
  RETURN_IF_ERROR(ValidateName("dataset", name));
  absl::MutexLock lock(&mu_);
  if (!ExistsLocked(name)) return absl::NotFoundError(absl::StrCat("dataset '", name, "' not found"));
  return SummaryLocked(name);
}

absl::Status DatasetStore::Delete(const std::string& name) {
  RETURN_IF_ERROR(ValidateName("dataset", name));
  fs::path aside;
  {
    absl::MutexLock lock(&mu_);
    if (!ExistsLocked(name)) {
      return absl::NotFoundError(absl::StrCat("dataset '", name, "' not found"));
    }
    auto pins = pins_.find(name);
    if (pins != pins_.end() && !pins->second.empty()) {
      std::set<std::string> holders(pins->second.begin(), pins->second.end());
      return absl::FailedPreconditionError(absl::StrCat(
          "dataset '", name, "' is in use by ", absl::StrJoin(holders, ", "),
          ": cancel or wait for those jobs first"));
    }
    aside = fs::path(root_) / absl::StrCat(".deleting-", name, "-", RandomTag());
    std::error_code ec;
    fs::rename(PathOf(name), aside, ec);
    if (ec) return absl::InternalError(absl::StrCat("cannot delete dataset '", name, "': ", ec.message()));
    summaries_.erase(name);
  }
  std::error_code ec;
  fs::remove_all(aside, ec);
  if (ec) LOG(WARNING) << "dataset " << name << ": leftover files in " << aside << ": " << ec.message();
  return absl::OkStatus();
}

}  // namespace reds
