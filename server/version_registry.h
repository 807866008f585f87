// The versioned model repository, independent of the ML framework and of
// gRPC: it scans a folder <root>/<model>/<version>/ (numeric version
// folders), loads the versions a VersionPolicy selects through a
// ServableLoader in a background thread, and hands out shared pointers to
// ready versions. A version is served only once its loader (load + warm-up)
// succeeded; a new version is loaded before the version it replaces is
// unloaded; a version that fails to load is reported as FAILED (with the
// reason) while the others keep serving. Labels ("stable", "canary") name
// versions through <root>/<model>/labels.json ({"stable": 3}), re-read on
// every poll.
//
// Thread safety: all public methods are thread-safe. The loader is called
// from the registry's thread (or the caller of PollNow) without locks held.
#ifndef REDS_SERVER_VERSION_REGISTRY_H_
#define REDS_SERVER_VERSION_REGISTRY_H_

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/random/random.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "nlohmann/json.hpp"

namespace reds {

// A loaded, immutable model version. The server's implementation wraps a
// shared_ptr<const RewardModel>; tests use fakes.
class Servable {
 public:
  virtual ~Servable() = default;
  // A JSON description (the manifest) for ModelService; may be empty.
  virtual std::string DescribeJson() const { return ""; }
};

// Loads one version folder (and warms it up). Called without locks held,
// possibly for several versions one after the other; must be thread-safe.
class ServableLoader {
 public:
  virtual ~ServableLoader() = default;
  virtual absl::StatusOr<std::shared_ptr<const Servable>> Load(const std::string& model,
                                                               int64_t version,
                                                               const std::string& dir) = 0;
};

// Which versions of a model are loaded.
struct VersionPolicy {
  enum class Kind { kLatest, kAll, kSpecific };
  Kind kind = Kind::kLatest;
  int latest = 1;                  // kLatest: the N highest version numbers
  std::vector<int64_t> versions;   // kSpecific: exactly these
};
// "latest" (= latest:1), "latest:N", "all", "specific:1,3". INVALID_ARGUMENT otherwise.
absl::StatusOr<VersionPolicy> ParseVersionPolicy(const std::string& text);
std::string VersionPolicyToString(const VersionPolicy& policy);

enum class VersionState { kLoading, kReady, kFailed, kUnloaded };
const char* VersionStateName(VersionState state);  // "loading", ...

// A numeric version folder name ("1", "42"; > 0, at most 18 digits).
bool ParseVersionFolder(const std::string& name, int64_t* version);

// The registry's decisions as pure functions (tested alone):
// the versions `policy` wants among `on_disk` (the registry passes the
// versions that did not fail, so latest:N counts healthy versions) ...
std::set<int64_t> DesiredVersions(const VersionPolicy& policy, const std::set<int64_t>& on_disk);
// ... and the ready versions to unload: those not wanted, but only once a
// wanted version is ready and none is still loading (load before unload).
std::set<int64_t> VersionsToUnload(const std::set<int64_t>& wanted,
                                   const std::map<int64_t, VersionState>& states);

struct VersionInfo {
  int64_t version = 0;
  VersionState state = VersionState::kLoading;
  std::string error;       // FAILED: the load error (may hold paths: scrub before sending)
  int load_attempts = 0;
  std::string description;  // Servable::DescribeJson() (READY)
};

// A model's rollout state beyond its labels: a canary split sends a share of
// the new sessions that ask for the default or "stable" version to the
// "canary" label's version (by a hash of the session's routing key).
// Persisted in <root>/<model>/rollout.json.
struct RolloutInfo {
  double canary_share = 0;                  // 0 = no split
  std::map<std::string, int64_t> previous;  // label -> the version it named before
};

struct ModelInfo {
  std::string name;
  std::vector<VersionInfo> versions;      // ascending
  std::map<std::string, int64_t> labels;  // label -> version
  int64_t default_version = 0;            // latest ready; 0 = none
  RolloutInfo rollout;
};

inline constexpr char kStableLabel[] = "stable";
inline constexpr char kCanaryLabel[] = "canary";

// A ready version, pinned for as long as the handle lives.
struct ServableHandle {
  std::string model;
  int64_t version = 0;
  std::shared_ptr<const Servable> servable;
};

struct RegistryOptions {
  std::string root;                     // the repository folder
  VersionPolicy policy;
  // 0 or negative: no background polling (PollNow only; used by tests).
  absl::Duration poll_interval = absl::Seconds(2);
  // Loads per version before it stays FAILED (one per poll).
  int max_load_attempts = 3;
  // Keep UNLOADED versions listed (ModelService shows what was unloaded).
  bool list_unloaded = true;
  // The root may not exist yet (a tenant's folder that a scoring replica
  // cannot make on a read-only repository): no model until it appears.
  bool root_may_be_missing = false;
};

class VersionRegistry {
 public:
  // INVALID_ARGUMENT for an empty root or a bad policy; NOT_FOUND if the
  // root folder does not exist.
  static absl::StatusOr<std::unique_ptr<VersionRegistry>> Create(
      RegistryOptions options, std::unique_ptr<ServableLoader> loader);
  ~VersionRegistry();  // Stops the thread; pinned servables stay alive.

  // Scans and loads synchronously once (the initial load), then starts the
  // background poll thread when poll_interval > 0. Never fails for a bad
  // version (that version is FAILED); errors only for an unreadable root.
  absl::Status Start();
  // One synchronous scan + load + unload round (what the thread does).
  absl::Status PollNow();
  void Stop();

  // The version a request asks for. version > 0 and a non-empty label are
  // exclusive (INVALID_ARGUMENT if both). A model name or label that breaks
  // the name rule (model/names.h) is INVALID_ARGUMENT, as in every method
  // here that takes a model name. Errors: NOT_FOUND (unknown model
  // or version), INVALID_ARGUMENT (unknown label), FAILED_PRECONDITION (the
  // label's version is not ready; the version failed; no version ready and
  // none loading), UNAVAILABLE (the version, or every version, is still
  // loading; retry).
  //
  // With a canary split active, a request for no version or for "stable" is
  // routed: the canary's version when (splitmix64(routing_key) mod 10^6) <
  // share x 10^6, else stable's; routing_key 0 = a random draw (unary calls).
  // A routed side that is not ready falls back to the other one.
  absl::StatusOr<ServableHandle> Resolve(const std::string& model, int64_t version,
                                         const std::string& label,
                                         uint64_t routing_key = 0) const;

  // Points `label` of `model` at `version`, which must be READY
  // (FAILED_PRECONDITION otherwise; NOT_FOUND for an unknown model or
  // version; INVALID_ARGUMENT for a bad label name). labels.json is rewritten
  // atomically and the change appended to <root>/<model>/audit.log (one JSON
  // object per line: time, who, action, label, version, previous). Returns
  // the model afterwards.
  absl::StatusOr<ModelInfo> SetLabel(const std::string& model, const std::string& label,
                                     int64_t version, const std::string& who);
  // Removes a label (NOT_FOUND if the model has no such label).
  absl::StatusOr<ModelInfo> DeleteLabel(const std::string& model, const std::string& label,
                                        const std::string& who);
  // Starts (or changes) a canary split: label "canary" -> `version` (READY),
  // share in (0, 1). FAILED_PRECONDITION without a ready "stable" label or
  // when `version` is stable's; INVALID_ARGUMENT for a share out of range.
  absl::StatusOr<ModelInfo> StartCanary(const std::string& model, int64_t version, double share,
                                        const std::string& who);
  // Ends the split with the canary as the new stable (FAILED_PRECONDITION
  // without a split): stable -> canary's version, the canary label removed.
  absl::StatusOr<ModelInfo> Promote(const std::string& model, const std::string& who);
  // With a split: ends it, stable unchanged, the canary label removed.
  // Without one: `label` (default "stable") goes back to the version it named
  // before its last change (FAILED_PRECONDITION if none or not ready).
  absl::StatusOr<ModelInfo> Rollback(const std::string& model, const std::string& label,
                                     const std::string& who);

  std::vector<ModelInfo> ListModels() const;
  // NOT_FOUND; INVALID_ARGUMENT for a name that breaks the name rule.
  absl::StatusOr<ModelInfo> GetModel(const std::string& name) const;
  int ReadyVersionCount() const;

 private:
  struct Version {
    VersionState state = VersionState::kLoading;
    std::string error;
    int attempts = 0;
    std::shared_ptr<const Servable> servable;
    std::string description;
  };
  struct Model {
    std::map<int64_t, Version> versions;
    std::map<std::string, int64_t> labels;
    RolloutInfo rollout;
  };

  VersionRegistry(RegistryOptions options, std::unique_ptr<ServableLoader> loader);
  void PollLoop();
  // One rollout change: `change` edits a copy of the model's labels and
  // rollout (under the lock, may refuse); the result is written to disk
  // (labels.json and rollout.json, each atomically; a split is written after
  // its labels when it starts and before them when it ends, so a crash in
  // between never leaves a split without its labels), audited, and applied.
  using RolloutChange = std::function<absl::Status(const Model& model,
                                                   std::map<std::string, int64_t>* labels,
                                                   RolloutInfo* rollout, nlohmann::json* audit)>;
  absl::StatusOr<ModelInfo> ChangeRollout(const std::string& model, const std::string& who,
                                          const std::string& action, const RolloutChange& change);
  void AppendAudit(const std::string& model, const nlohmann::json& entry) const;
  static absl::Status ReadyVersion(const std::string& model_name, const Model& model,
                                   int64_t version);
  ModelInfo InfoLocked(const std::string& name, const Model& model) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const RegistryOptions options_;
  const std::unique_ptr<ServableLoader> loader_;
  absl::Mutex poll_mu_;  // serialises PollNow rounds (held while loading)
  absl::Mutex label_write_mu_;  // serialises label writers (never held while loading)

  mutable absl::Mutex mu_;
  std::map<std::string, Model> models_ ABSL_GUARDED_BY(mu_);
  mutable absl::BitGen bitgen_ ABSL_GUARDED_BY(mu_);  // routing of unary calls
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  // Bumped by every label write: a poll that read labels.json before a write
  // does not put the old labels back.
  int64_t labels_generation_ ABSL_GUARDED_BY(mu_) = 0;
  std::thread thread_;
};

}  // namespace reds

#endif  // REDS_SERVER_VERSION_REGISTRY_H_
