#include "server/version_registry.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <set>
#include <system_error>

#include "absl/random/distributions.h"
#include "absl/strings/match.h"
#include "absl/time/clock.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "glog/logging.h"
#include "model/file_util.h"
#include "model/names.h"
#include "model/status_macros.h"
#include "nlohmann/json.hpp"

namespace reds {
namespace fs = std::filesystem;

namespace {

}  // namespace

bool ParseVersionFolder(const std::string& name, int64_t* version) {
  if (name.empty() || name.size() > 18) return false;
  for (char c : name) {
    if (!std::isdigit(static_cast<unsigned char>(c))) return false;
  }
  return absl::SimpleAtoi(name, version) && *version > 0;
}

namespace {

}  // namespace

std::set<int64_t> DesiredVersions(const VersionPolicy& policy, const std::set<int64_t>& on_disk) {
  std::set<int64_t> out;
  switch (policy.kind) {
    case VersionPolicy::Kind::kAll:
      out = on_disk;
      break;
    case VersionPolicy::Kind::kLatest: {
      int n = 0;
      for (auto it = on_disk.rbegin(); it != on_disk.rend() && n < policy.latest; ++it, ++n) {
        out.insert(*it);
      }
      break;
    }
    case VersionPolicy::Kind::kSpecific:
      for (int64_t v : policy.versions) {
        if (on_disk.count(v)) out.insert(v);
      }
      break;
  }
  return out;
}

std::set<int64_t> VersionsToUnload(const std::set<int64_t>& wanted,
                                   const std::map<int64_t, VersionState>& states) {
  bool any_ready = false;
  bool any_loading = false;
  for (int64_t v : wanted) {
    auto it = states.find(v);
    if (it == states.end()) continue;
    any_ready |= it->second == VersionState::kReady;
    any_loading |= it->second == VersionState::kLoading;
  }
  std::set<int64_t> out;
  if (!any_ready || any_loading) return out;
  for (const auto& [v, state] : states) {
    if (wanted.count(v) == 0 && state == VersionState::kReady) out.insert(v);
  }
  return out;
}

namespace {

struct DiskModel {
  std::set<int64_t> versions;
  std::optional<std::map<std::string, int64_t>> labels;  // nullopt: keep the old labels
  std::optional<RolloutInfo> rollout;                     // nullopt: keep the old state
};

std::optional<RolloutInfo> ReadRollout(const fs::path& file, const std::string& model) {
  std::error_code ec;
  if (!fs::exists(file, ec)) return RolloutInfo{};
  std::ifstream in(file);
  nlohmann::json json = nlohmann::json::parse(in, nullptr, /*allow_exceptions=*/false);
  if (json.is_discarded() || !json.is_object()) {
    LOG(WARNING) << "model " << model << ": rollout.json unreadable, rollout unchanged";
    return std::nullopt;
  }
  RolloutInfo rollout;
  const nlohmann::json share = json.value("canary_share", nlohmann::json(0.0));
  if (share.is_number() && share.get<double>() > 0 && share.get<double>() < 1) {
    rollout.canary_share = share.get<double>();
  }
  const nlohmann::json previous = json.value("previous", nlohmann::json::object());
  if (previous.is_object()) {
    for (auto it = previous.begin(); it != previous.end(); ++it) {
      if (it.value().is_number_integer() && it.value().get<int64_t>() > 0) {
        rollout.previous[it.key()] = it.value().get<int64_t>();
      }
    }
  }
  return rollout;
}

// splitmix64: consecutive session ids spread uniformly.
uint64_t Mix(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

std::optional<std::map<std::string, int64_t>> ReadLabels(const fs::path& file,
                                                         const std::string& model) {
  std::error_code ec;
  if (!fs::exists(file, ec)) return std::map<std::string, int64_t>{};
  std::ifstream in(file);
  nlohmann::json json;
  try {
    in >> json;
  } catch (const nlohmann::json::exception& e) {
    LOG(WARNING) << "model " << model << ": labels.json unreadable, labels unchanged: "
                 << e.what();
    return std::nullopt;
  }
  if (!json.is_object()) {
    LOG(WARNING) << "model " << model << ": labels.json is not an object, labels unchanged";
    return std::nullopt;
  }
  std::map<std::string, int64_t> labels;
  for (auto it = json.begin(); it != json.end(); ++it) {
    if (!IsSafeName(it.key())) {
      LOG(WARNING) << "model " << model << ": label '" << QuoteForMessage(it.key())
                   << "' breaks the name rule, ignored";
      continue;
    }
    if (!it.value().is_number_integer() || it.value().get<int64_t>() <= 0) {
      LOG(WARNING) << "model " << model << ": label '" << it.key()
                   << "' is not a positive version number, ignored";
      continue;
    }
    labels[it.key()] = it.value().get<int64_t>();
  }
  return labels;
}

absl::StatusOr<std::map<std::string, DiskModel>> ScanRoot(const std::string& root) {
  std::map<std::string, DiskModel> out;
  std::error_code ec;
  fs::directory_iterator it(root, ec);
  if (ec) return absl::UnavailableError(absl::StrCat("cannot read the repository: ", ec.message()));
  for (const fs::directory_entry& entry : it) {
    const std::string name = entry.path().filename().string();
    std::error_code dir_ec;
    if (!IsSafeName(name) || !entry.is_directory(dir_ec)) continue;
    DiskModel model;
    fs::directory_iterator vit(entry.path(), dir_ec);
    if (dir_ec) continue;
    for (const fs::directory_entry& ventry : vit) {
      int64_t version = 0;
      std::error_code v_ec;
      if (ParseVersionFolder(ventry.path().filename().string(), &version) &&
          ventry.is_directory(v_ec)) {
        model.versions.insert(version);
      }
    }
    model.labels = ReadLabels(entry.path() / "labels.json", name);
    model.rollout = ReadRollout(entry.path() / "rollout.json", name);
    out.emplace(name, std::move(model));
  }
  return out;
}

}  // namespace

absl::StatusOr<VersionPolicy> ParseVersionPolicy(const std::string& text) {
  VersionPolicy policy;
  if (text == "all") {
    policy.kind = VersionPolicy::Kind::kAll;
    return policy;
  }
  if (text == "latest") return policy;
  if (absl::StartsWith(text, "latest:")) {
    int n = 0;
    if (!absl::SimpleAtoi(text.substr(7), &n) || n < 1) {
      return absl::InvalidArgumentError(
          absl::StrCat("version policy '", text, "': latest:N needs N >= 1"));
    }
    policy.latest = n;
    return policy;
  }
  if (absl::StartsWith(text, "specific:")) {
    policy.kind = VersionPolicy::Kind::kSpecific;
    for (absl::string_view part : absl::StrSplit(text.substr(9), ',', absl::SkipEmpty())) {
      int64_t v = 0;
      if (!absl::SimpleAtoi(part, &v) || v <= 0) {
        return absl::InvalidArgumentError(
            absl::StrCat("version policy '", text, "': '", part, "' is not a version > 0"));
      }
      policy.versions.push_back(v);
    }
    if (policy.versions.empty()) {
      return absl::InvalidArgumentError(
          absl::StrCat("version policy '", text, "': specific: needs at least one version"));
    }
    return policy;
  }
  return absl::InvalidArgumentError(absl::StrCat(
      "version policy '", text, "': expected latest, latest:N, all or specific:V1,V2"));
}

std::string VersionPolicyToString(const VersionPolicy& policy) {
  switch (policy.kind) {
    case VersionPolicy::Kind::kAll:
      return "all";
    case VersionPolicy::Kind::kLatest:
      return absl::StrCat("latest:", policy.latest);
    case VersionPolicy::Kind::kSpecific:
      return absl::StrCat("specific:", absl::StrJoin(policy.versions, ","));
  }
  return "?";
}

const char* VersionStateName(VersionState state) {
  switch (state) {
    case VersionState::kLoading:
      return "loading";
    case VersionState::kReady:
      return "ready";
    case VersionState::kFailed:
      return "failed";
    case VersionState::kUnloaded:
      return "unloaded";
  }
  return "?";
}

absl::StatusOr<std::unique_ptr<VersionRegistry>> VersionRegistry::Create(
    RegistryOptions options, std::unique_ptr<ServableLoader> loader) {
  if (options.root.empty()) return absl::InvalidArgumentError("empty repository folder");
  if (loader == nullptr) return absl::InvalidArgumentError("no loader");
  if (options.policy.kind == VersionPolicy::Kind::kLatest && options.policy.latest < 1) {
    return absl::InvalidArgumentError("version policy latest:N needs N >= 1");
  }
  if (options.max_load_attempts < 1) options.max_load_attempts = 1;
  std::error_code ec;
  if (!options.root_may_be_missing && !fs::is_directory(options.root, ec)) {
    return absl::NotFoundError(
        absl::StrCat("repository folder ", options.root, " does not exist"));
  }
  return std::unique_ptr<VersionRegistry>(
      new VersionRegistry(std::move(options), std::move(loader)));
}

VersionRegistry::VersionRegistry(RegistryOptions options, std::unique_ptr<ServableLoader> loader)
    : options_(std::move(options)), loader_(std::move(loader)) {}

VersionRegistry::~VersionRegistry() { Stop(); }

absl::Status VersionRegistry::Start() {
  absl::Status status = PollNow();
  if (options_.poll_interval > absl::ZeroDuration()) {
    thread_ = std::thread([this] { PollLoop(); });
  }
  return status;
}

void VersionRegistry::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stop_ = true;
  }
  if (thread_.joinable()) thread_.join();
}

void VersionRegistry::PollLoop() {
  absl::MutexLock lock(&mu_);
  while (!stop_) {
    mu_.AwaitWithTimeout(absl::Condition(&stop_), options_.poll_interval);
    if (stop_) break;
    mu_.Unlock();
    absl::Status status = PollNow();
    if (!status.ok()) LOG(WARNING) << "repository poll: " << status;
    mu_.Lock();
  }
}

absl::Status VersionRegistry::PollNow() {
  absl::MutexLock poll_lock(&poll_mu_);
  int64_t labels_generation = 0;
  {
    absl::MutexLock lock(&mu_);
    labels_generation = labels_generation_;
  }
  std::error_code missing_ec;
  absl::StatusOr<std::map<std::string, DiskModel>> disk =
      options_.root_may_be_missing && !fs::exists(options_.root, missing_ec)
          ? std::map<std::string, DiskModel>()
          : ScanRoot(options_.root);
  if (!disk.ok()) return disk.status();

  struct LoadJob {
    std::string model;
    int64_t version;
  };
  {
    absl::MutexLock lock(&mu_);
    // Models whose folder vanished: drop them (pinned servables stay alive).
    for (auto it = models_.begin(); it != models_.end();) {
      if (disk->count(it->first) == 0) {
        LOG(INFO) << "model " << it->first << " removed from the repository";
        it = models_.erase(it);
      } else {
        ++it;
      }
    }
    for (auto& [name, on_disk] : *disk) {
      Model& model = models_[name];
      if (labels_generation == labels_generation_) {
        if (on_disk.labels.has_value()) model.labels = *on_disk.labels;
        if (on_disk.rollout.has_value()) model.rollout = *on_disk.rollout;
      }
      for (auto it = model.versions.begin(); it != model.versions.end();) {
        if (on_disk.versions.count(it->first) == 0) {
          LOG(INFO) << "model " << name << " version " << it->first << " removed";
          it = model.versions.erase(it);
        } else {
          ++it;
        }
      }
    }
  }
  // Rounds: a wanted version that fails makes the next older one wanted
  // (latest:N counts versions that did not fail), so repeat until no new
  // load is due. Each version is tried at most once per PollNow.
  std::map<std::string, std::set<int64_t>> desired;
  std::set<std::pair<std::string, int64_t>> tried;
  for (int round = 0; round < 8; ++round) {
    std::vector<LoadJob> jobs;
    {
      absl::MutexLock lock(&mu_);
      if (stop_) break;
      for (auto& [name, on_disk] : *disk) {
        Model& model = models_[name];
        auto failed = [&model](int64_t v) {
          auto it = model.versions.find(v);
          return it != model.versions.end() && it->second.state == VersionState::kFailed;
        };
        std::set<int64_t> healthy;
        for (int64_t v : on_disk.versions) {
          if (!failed(v)) healthy.insert(v);
        }
        std::set<int64_t>& want = desired[name];
        want = DesiredVersions(options_.policy, healthy);
        // Failed versions the policy would want get retried (bounded).
        std::set<int64_t> candidates = want;
        const std::set<int64_t> unfiltered = DesiredVersions(options_.policy, on_disk.versions);
        for (int64_t v : on_disk.versions) {
          if (!failed(v)) continue;
          const bool eligible = options_.policy.kind == VersionPolicy::Kind::kLatest
                                    ? (want.empty() || v > *want.begin() || unfiltered.count(v))
                                    : unfiltered.count(v) > 0;
          if (eligible) candidates.insert(v);
        }
        for (int64_t v : candidates) {
          if (tried.count({name, v})) continue;
          Version& version = model.versions[v];
          const bool retry = version.state == VersionState::kFailed &&
                             version.attempts < options_.max_load_attempts;
          const bool fresh = version.attempts == 0 && version.state == VersionState::kLoading;
          const bool reload = version.state == VersionState::kUnloaded;
          if (reload) version = Version();
          if (fresh || retry || reload) {
            jobs.push_back({name, v});
            tried.insert({name, v});
          }
        }
      }
    }
    if (jobs.empty()) break;
    // Newest first, so a new version becomes ready as early as possible.
    std::sort(jobs.begin(), jobs.end(), [](const LoadJob& a, const LoadJob& b) {
      return a.model != b.model ? a.model < b.model : a.version > b.version;
    });
    for (const LoadJob& job : jobs) {
      {
        absl::MutexLock lock(&mu_);
        if (stop_) break;
      }
      const std::string dir =
          (fs::path(options_.root) / job.model / std::to_string(job.version)).string();
      LOG(INFO) << "loading model " << job.model << " version " << job.version;
      absl::StatusOr<std::shared_ptr<const Servable>> loaded = absl::InternalError("not loaded");
      try {
        loaded = loader_->Load(job.model, job.version, dir);
      } catch (const std::exception& e) {
        loaded = absl::InternalError(absl::StrCat("the loader threw: ", e.what()));
      } catch (...) {
        loaded = absl::InternalError("the loader threw");
      }
      if (loaded.ok() && *loaded == nullptr) loaded = absl::InternalError("loader returned null");
      absl::MutexLock lock(&mu_);
      auto model_it = models_.find(job.model);
      if (model_it == models_.end()) continue;
      auto version_it = model_it->second.versions.find(job.version);
      if (version_it == model_it->second.versions.end()) continue;
      Version& version = version_it->second;
      ++version.attempts;
      if (loaded.ok()) {
        version.state = VersionState::kReady;
        version.error.clear();
        version.servable = *loaded;
        version.description = version.servable->DescribeJson();
        LOG(INFO) << "model " << job.model << " version " << job.version << " ready";
      } else {
        version.state = VersionState::kFailed;
        version.error = loaded.status().ToString();  // scrubbed by the adapter
        LOG(WARNING) << "model " << job.model << " version " << job.version
                     << " failed to load (attempt " << version.attempts << "): "
                     << loaded.status();
      }
    }
  }
  // Unload ready versions the policy no longer wants (VersionsToUnload:
  // only once a wanted version is ready and none is still loading).
  absl::MutexLock lock(&mu_);
  for (auto& [name, model] : models_) {
    std::map<int64_t, VersionState> states;
    for (const auto& [v, version] : model.versions) states[v] = version.state;
    for (int64_t v : VersionsToUnload(desired[name], states)) {
      LOG(INFO) << "unloading model " << name << " version " << v;
      if (!options_.list_unloaded) {
        model.versions.erase(v);
        continue;
      }
      Version& version = model.versions[v];
      version.state = VersionState::kUnloaded;
      version.servable.reset();
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<ServableHandle> VersionRegistry::Resolve(const std::string& model_name,
                                                        int64_t version,
                                                        const std::string& label_in,
                                                        uint64_t routing_key) const {
  std::string label = label_in;
  // The name rule first: every message below quotes a safe name only.
  RETURN_IF_ERROR(ValidateName("model", model_name));
  if (!label.empty()) RETURN_IF_ERROR(ValidateName("label", label));
  if (version > 0 && !label.empty()) {
    return absl::InvalidArgumentError("give a version or a label, not both");
  }
  if (version < 0) return absl::InvalidArgumentError("version must be > 0");
  absl::MutexLock lock(&mu_);
  auto model_it = models_.find(model_name);
  if (model_it == models_.end() || model_it->second.versions.empty()) {
    return absl::NotFoundError(absl::StrCat("model '", model_name, "' not found"));
  }
  const Model& model = model_it->second;
  if (model.rollout.canary_share > 0 && version <= 0 && (label.empty() || label == kStableLabel)) {
    // The canary split: route by the key, fall back to the side that is ready.
    auto stable = model.labels.find(kStableLabel);
    auto canary = model.labels.find(kCanaryLabel);
    auto ready = [&model](std::map<std::string, int64_t>::const_iterator it) {
      if (it == model.labels.end()) return false;
      auto v = model.versions.find(it->second);
      return v != model.versions.end() && v->second.state == VersionState::kReady;
    };
    if (routing_key == 0) routing_key = absl::Uniform<uint64_t>(bitgen_);
    const bool to_canary =
        static_cast<double>(Mix(routing_key) % 1000000) < model.rollout.canary_share * 1e6;
    auto chosen = to_canary ? canary : stable;
    if (!ready(chosen)) chosen = to_canary ? stable : canary;
    if (ready(chosen)) {
      auto v = model.versions.find(chosen->second);
      return ServableHandle{model_name, v->first, v->second.servable};
    }
  }
  if (!label.empty()) {
    auto label_it = model.labels.find(label);
    if (label_it == model.labels.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat("model '", model_name, "' has no label '", label, "'"));
    }
    auto it = model.versions.find(label_it->second);
    if (it == model.versions.end() || it->second.state != VersionState::kReady) {
      return absl::FailedPreconditionError(absl::StrCat("label '", label, "' of model '",
                                                        model_name, "' names version ",
                                                        label_it->second,
                                                        ", which is not ready"));
    }
    return ServableHandle{model_name, it->first, it->second.servable};
  }
  if (version > 0) {
    auto it = model.versions.find(version);
    if (it == model.versions.end() || it->second.state == VersionState::kUnloaded) {
      return absl::NotFoundError(
          absl::StrCat("model '", model_name, "' has no version ", version, " loaded"));
    }
    switch (it->second.state) {
      case VersionState::kReady:
        return ServableHandle{model_name, version, it->second.servable};
      case VersionState::kLoading:
        return absl::UnavailableError(
            absl::StrCat("model '", model_name, "' version ", version, " is still loading"));
      default:
        return absl::FailedPreconditionError(absl::StrCat(
            "model '", model_name, "' version ", version, " failed to load: ", it->second.error));
    }
  }
  bool loading = false;
  for (auto it = model.versions.rbegin(); it != model.versions.rend(); ++it) {
    if (it->second.state == VersionState::kReady) {
      return ServableHandle{model_name, it->first, it->second.servable};
    }
    loading |= it->second.state == VersionState::kLoading;
  }
  if (loading) {
    return absl::UnavailableError(
        absl::StrCat("model '", model_name, "' has no ready version yet (loading)"));
  }
  return absl::FailedPreconditionError(
      absl::StrCat("model '", model_name, "' has no ready version (every version failed)"));
}

ModelInfo VersionRegistry::InfoLocked(const std::string& name, const Model& model) const {
  ModelInfo info;
  info.name = name;
  info.labels = model.labels;
  info.rollout = model.rollout;
  for (const auto& [v, version] : model.versions) {
    VersionInfo vi;
    vi.version = v;
    vi.state = version.state;
    vi.error = version.error;
    vi.load_attempts = version.attempts;
    if (version.state == VersionState::kReady) {
      vi.description = version.description;
      info.default_version = v;
    }
    info.versions.push_back(std::move(vi));
  }
  return info;
}

absl::StatusOr<ModelInfo> VersionRegistry::ChangeRollout(const std::string& model_name,
                                                        const std::string& who,
                                                        const std::string& action,
                                                        const RolloutChange& change) {
  absl::MutexLock write_lock(&label_write_mu_);
  std::map<std::string, int64_t> labels;
  RolloutInfo rollout;
  RolloutInfo old_rollout;
  nlohmann::json audit = nlohmann::json::object();
  RETURN_IF_ERROR(ValidateName("model", model_name));
  {
    absl::MutexLock lock(&mu_);
    auto it = models_.find(model_name);
    if (it == models_.end()) {
      return absl::NotFoundError(absl::StrCat("model '", model_name, "' not found"));
    }
    labels = it->second.labels;
    rollout = it->second.rollout;
    old_rollout = rollout;
    RETURN_IF_ERROR(change(it->second, &labels, &rollout, &audit));
  }
  const fs::path dir = fs::path(options_.root) / model_name;
  nlohmann::json labels_json = nlohmann::json::object();
  for (const auto& [label, version] : labels) labels_json[label] = version;
  nlohmann::json previous = nlohmann::json::object();
  for (const auto& [label, version] : rollout.previous) previous[label] = version;
  const nlohmann::json rollout_json = {{"canary_share", rollout.canary_share}, {"previous", previous}};
  auto write_labels = [&] {
    return WriteFileAtomic((dir / "labels.json").string(), labels_json.dump(2) + "\n");
  };
  auto write_rollout = [&] {
    return WriteFileAtomic((dir / "rollout.json").string(), rollout_json.dump(2) + "\n");
  };
  const bool split_ends = old_rollout.canary_share > 0 && rollout.canary_share == 0;
  if (split_ends) {
    RETURN_IF_ERROR(write_rollout());
    RETURN_IF_ERROR(write_labels());
  } else {
    RETURN_IF_ERROR(write_labels());
    RETURN_IF_ERROR(write_rollout());
  }
  audit["time"] = absl::FormatTime(absl::RFC3339_sec, absl::Now(), absl::UTCTimeZone());
  audit["who"] = who.empty() ? "anonymous" : who;
  audit["action"] = action;
  AppendAudit(model_name, audit);
  absl::MutexLock lock(&mu_);
  ++labels_generation_;
  auto it = models_.find(model_name);
  if (it == models_.end()) return absl::NotFoundError(absl::StrCat("model '", model_name, "' removed"));
  it->second.labels = labels;
  it->second.rollout = rollout;
  return InfoLocked(model_name, it->second);
}

absl::StatusOr<ModelInfo> VersionRegistry::SetLabel(const std::string& model_name,
                                                   const std::string& label, int64_t version,
                                                   const std::string& who) {
  RETURN_IF_ERROR(ValidateName("label", label));
  return ChangeRollout(model_name, who, "set_label",
                       [&](const Model& model, std::map<std::string, int64_t>* labels,
                           RolloutInfo* rollout, nlohmann::json* audit) -> absl::Status {
    RETURN_IF_ERROR(ReadyVersion(model_name, model, version));
    auto old = labels->find(label);
    if (old != labels->end() && old->second != version) rollout->previous[label] = old->second;
    (*audit)["label"] = label;
    (*audit)["version"] = version;
    if (old != labels->end()) (*audit)["previous"] = old->second;
    (*labels)[label] = version;
    return absl::OkStatus();
  });
}

absl::StatusOr<ModelInfo> VersionRegistry::DeleteLabel(const std::string& model_name,
                                                      const std::string& label,
                                                      const std::string& who) {
  RETURN_IF_ERROR(ValidateName("label", label));
  return ChangeRollout(model_name, who, "delete_label",
                       [&](const Model&, std::map<std::string, int64_t>* labels,
                           RolloutInfo* rollout, nlohmann::json* audit) -> absl::Status {
    auto old = labels->find(label);
    if (old == labels->end()) {
      return absl::NotFoundError(absl::StrCat("model '", model_name, "' has no label '", label, "'"));
    }
    if (rollout->canary_share > 0 && (label == kStableLabel || label == kCanaryLabel)) {
      return absl::FailedPreconditionError(absl::StrCat(
          "label '", label, "' is part of the canary split of model '", model_name,
          "': promote or roll back first"));
    }
    (*audit)["label"] = label;
    (*audit)["previous"] = old->second;
    rollout->previous[label] = old->second;
    labels->erase(old);
    return absl::OkStatus();
  });
}

absl::StatusOr<ModelInfo> VersionRegistry::StartCanary(const std::string& model_name,
                                                      int64_t version, double share,
                                                      const std::string& who) {
  if (!(share > 0 && share < 1)) {
    return absl::InvalidArgumentError(
        absl::StrCat("canary share ", share, " is not in (0, 1)"));
  }
  return ChangeRollout(model_name, who, "start_canary",
                       [&](const Model& model, std::map<std::string, int64_t>* labels,
                           RolloutInfo* rollout, nlohmann::json* audit) -> absl::Status {
    auto stable = labels->find(kStableLabel);
    if (stable == labels->end()) {
      return absl::FailedPreconditionError(absl::StrCat(
          "model '", model_name, "' has no 'stable' label: label the version in service first"));
    }
    RETURN_IF_ERROR(ReadyVersion(model_name, model, stable->second));
    RETURN_IF_ERROR(ReadyVersion(model_name, model, version));
    if (stable->second == version) {
      return absl::FailedPreconditionError(
          absl::StrCat("version ", version, " is already the stable version"));
    }
    auto old = labels->find(kCanaryLabel);
    if (old != labels->end() && old->second != version) rollout->previous[kCanaryLabel] = old->second;
    (*labels)[kCanaryLabel] = version;
    rollout->canary_share = share;
    (*audit)["version"] = version;
    (*audit)["stable"] = stable->second;
    (*audit)["share"] = share;
    return absl::OkStatus();
  });
}

absl::StatusOr<ModelInfo> VersionRegistry::Promote(const std::string& model_name,
                                                  const std::string& who) {
  return ChangeRollout(model_name, who, "promote",
                       [&](const Model& model, std::map<std::string, int64_t>* labels,
                           RolloutInfo* rollout, nlohmann::json* audit) -> absl::Status {
    auto canary = labels->find(kCanaryLabel);
    if (rollout->canary_share <= 0 || canary == labels->end()) {
      return absl::FailedPreconditionError(
          absl::StrCat("model '", model_name, "' has no canary split to promote"));
    }
    RETURN_IF_ERROR(ReadyVersion(model_name, model, canary->second));
    const int64_t version = canary->second;
    auto stable = labels->find(kStableLabel);
    if (stable != labels->end()) {
      rollout->previous[kStableLabel] = stable->second;
      (*audit)["previous"] = stable->second;
    }
    (*labels)[kStableLabel] = version;
    rollout->previous[kCanaryLabel] = version;
    labels->erase(kCanaryLabel);
    rollout->canary_share = 0;
    (*audit)["version"] = version;
    return absl::OkStatus();
  });
}

absl::StatusOr<ModelInfo> VersionRegistry::Rollback(const std::string& model_name,
                                                   const std::string& label_in,
                                                   const std::string& who) {
  const std::string label = label_in.empty() ? kStableLabel : label_in;
  RETURN_IF_ERROR(ValidateName("label", label));
  return ChangeRollout(model_name, who, "rollback",
                       [&](const Model& model, std::map<std::string, int64_t>* labels,
                           RolloutInfo* rollout, nlohmann::json* audit) -> absl::Status {
    if (rollout->canary_share > 0) {
      auto canary = labels->find(kCanaryLabel);
      if (canary != labels->end()) {
        rollout->previous[kCanaryLabel] = canary->second;
        (*audit)["canary"] = canary->second;
        labels->erase(canary);
      }
      rollout->canary_share = 0;
      (*audit)["ended_split"] = true;
      return absl::OkStatus();
    }
    auto previous = rollout->previous.find(label);
    if (previous == rollout->previous.end()) {
      return absl::FailedPreconditionError(absl::StrCat(
          "label '", label, "' of model '", model_name, "' has no earlier version to roll back to"));
    }
    RETURN_IF_ERROR(ReadyVersion(model_name, model, previous->second));
    const int64_t target = previous->second;
    auto current = labels->find(label);
    if (current != labels->end()) {
      rollout->previous[label] = current->second;
      (*audit)["from"] = current->second;
    } else {
      rollout->previous.erase(label);
    }
    (*labels)[label] = target;
    (*audit)["label"] = label;
    (*audit)["version"] = target;
    return absl::OkStatus();
  });
}

absl::Status VersionRegistry::ReadyVersion(const std::string& model_name, const Model& model,
                                           int64_t version) {
  auto v = model.versions.find(version);
  if (v == model.versions.end()) {
    return absl::NotFoundError(absl::StrCat("model '", model_name, "' has no version ", version));
  }
  if (v->second.state != VersionState::kReady) {
    return absl::FailedPreconditionError(absl::StrCat(
        "model '", model_name, "' version ", version, " is ", VersionStateName(v->second.state),
        ", not ready: a label may only name a ready version"));
  }
  return absl::OkStatus();
}

void VersionRegistry::AppendAudit(const std::string& model, const nlohmann::json& entry) const {
  const fs::path file = fs::path(options_.root) / model / "audit.log";
  std::ofstream out(file, std::ios::app);
  out << entry.dump() << "\n";
  out.flush();
  if (!out) LOG(WARNING) << "model " << model << ": cannot append to the audit log";
}

std::vector<ModelInfo> VersionRegistry::ListModels() const {
  absl::MutexLock lock(&mu_);
  std::vector<ModelInfo> out;
  for (const auto& [name, model] : models_) out.push_back(InfoLocked(name, model));
  return out;
}

absl::StatusOr<ModelInfo> VersionRegistry::GetModel(const std::string& name) const {
  RETURN_IF_ERROR(ValidateName("model", name));
  absl::MutexLock lock(&mu_);
  auto it = models_.find(name);
  if (it == models_.end()) return absl::NotFoundError(absl::StrCat("model '", name, "' not found"));
  return InfoLocked(name, it->second);
}

int VersionRegistry::ReadyVersionCount() const {
  absl::MutexLock lock(&mu_);
  int n = 0;
  for (const auto& [name, model] : models_) {
    for (const auto& [v, version] : model.versions) n += version.state == VersionState::kReady;
  }
  return n;
}

}  // namespace reds
