// Segmented demonstration datasets: episodes of multi-camera RGB frames with a
// per-step subtask label, stored as a folder of PNG frames plus JSON metadata.
// The on-disk format is specified in docs/DATASET_FORMAT.md.
//
// Thread safety: an opened Dataset / Episode is immutable except for its frame
// cache, which is internally synchronised; LoadFrame may be called from any
// number of threads. DatasetWriter is not thread-safe.
#ifndef REDS_MODEL_DATASET_H_
#define REDS_MODEL_DATASET_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "opencv2/core.hpp"

namespace reds {

// Where an episode came from.
enum class EpisodeSource { kExpert, kRollout, kRelabelled };
const char* EpisodeSourceName(EpisodeSource source);  // "expert", ...
absl::StatusOr<EpisodeSource> ParseEpisodeSource(const std::string& name);

// Per-step label value for a step without a subtask label.
inline constexpr int kUnlabelled = -1;

// Everything about an episode except its pixels.
struct EpisodeInfo {
  std::string id;    // folder name inside the dataset, e.g. "ep_000003"
  std::string task;  // e.g. "drawer_open"
  // Ordered subtask instructions x_0..x_{m-1}; m >= 1, none empty.
  std::vector<std::string> instructions;
  std::vector<std::string> cameras;  // e.g. {"front", "wrist"}; >= 1, unique
  int num_steps = 0;                 // T >= 1 frames per camera
  int height = 0;                    // frame size, the same for every frame
  int width = 0;
  // (T) subtask index psi_t in [0, m) or kUnlabelled. Must be non-decreasing
  // over the labelled steps of an expert episode.
  std::vector<int> labels;
  // First step of a failure phase (every step >= failed_from is failed), or
  // -1 when the episode has none.
  int failed_from = -1;
  bool success = false;
  EpisodeSource source = EpisodeSource::kExpert;
  // (T) hand-engineered dense reward per step, or empty when the source has
  // none (e.g. the staged distance reward of the MuJoCo suite, docs/SIM.md).
  // Every value finite.
  std::vector<float> dense_reward;

  int num_subtasks() const { return static_cast<int>(instructions.size()); }
  bool failed_at(int step) const { return failed_from >= 0 && step >= failed_from; }
};

// Field-by-field equality (all fields, including id).
bool operator==(const EpisodeInfo& a, const EpisodeInfo& b);
inline bool operator!=(const EpisodeInfo& a, const EpisodeInfo& b) { return !(a == b); }

// Checks the invariants documented on EpisodeInfo. Errors are
// INVALID_ARGUMENT and name the episode (and the step where one applies).
// Also checks num_steps, height, width >= 1 and that the id (if not empty:
// an empty id means "not assigned yet") and the camera names are safe folder
// names: non-empty, only [A-Za-z0-9_.-], not starting with '.'.
absl::Status ValidateEpisodeInfo(const EpisodeInfo& info);

// An episode of an opened dataset. Frames are decoded lazily from PNG and kept
// in the dataset's shared, size-bounded cache.
class Episode {
 public:
  virtual ~Episode() = default;
  virtual const EpisodeInfo& info() const = 0;
  // The RGB frame (height x width, CV_8UC3, R-G-B channel order) of camera
  // index `camera` at `step`. INVALID_ARGUMENT for an index out of range;
  // DATA_LOSS for a missing or undecodable file or one of the wrong size or
  // channel count (the message names episode, camera and step). The returned
  // Mat owns its pixels (it never aliases the cache); the caller may modify it.
  virtual absl::StatusOr<cv::Mat> LoadFrame(int camera, int step) const = 0;
};

// Counters of a dataset's shared frame cache (a snapshot).
struct FrameCacheStats {
  int64_t capacity_bytes = 0;  // DatasetOptions::frame_cache_bytes
  int64_t bytes = 0;           // decoded bytes held now (<= capacity_bytes)
  int64_t entries = 0;         // frames held now
  int64_t hits = 0;            // LoadFrame calls answered from the cache
  int64_t misses = 0;          // LoadFrame calls that decoded a file
};

struct DatasetOptions {
  // Upper bound on decoded frames kept in memory (bytes). 0 disables caching.
  int64_t frame_cache_bytes = int64_t{2} << 30;
  // Decode and check every frame at open time (slow; off by default: frames
  // are checked when they are first loaded).
  bool verify_all_frames = false;
};

class Dataset {
 public:
  // Opens a dataset folder: reads and validates the manifest and every
  // episode's metadata (see ValidateEpisodeInfo) and checks that every frame
  // file exists. NOT_FOUND if `dir` or its manifest does not exist;
  // INVALID_ARGUMENT for malformed or inconsistent metadata (naming episode
  // and step); DATA_LOSS for missing frame files.
  static absl::StatusOr<std::unique_ptr<Dataset>> Open(const std::string& dir,
                                                       const DatasetOptions& options = {});

  virtual ~Dataset() = default;
  virtual const std::string& dir() const = 0;
  virtual int num_episodes() const = 0;
  virtual const Episode& episode(int index) const = 0;
  // SHA-256 (hex) over the manifest and all episode metadata files: identifies
  // the training data of a model.
  virtual const std::string& digest() const = 0;
  // Index of the episode with this id, or -1.
  virtual int FindEpisode(const std::string& id) const = 0;
  virtual FrameCacheStats frame_cache_stats() const = 0;
};

// One dataset made of several opened ones, in order (e.g. demonstrations
// plus relabelled rollouts, trained on together). Episode ids become
// "<i>.<id>" (i = the part's position) so they stay distinct; frames are read
// from the parts, which the view owns. The digest covers every part's digest
// in order. INVALID_ARGUMENT for no parts; one part is returned unchanged.
absl::StatusOr<std::unique_ptr<Dataset>> MergeDatasets(std::vector<std::unique_ptr<Dataset>> parts);

// Writes a dataset folder episode by episode. Each episode is written into a
// temporary folder and renamed into place; the manifest is rewritten
// atomically after every episode, so a crash leaves a valid dataset holding
// the episodes finished so far. Appends to an existing dataset at `dir`.
class DatasetWriter {
 public:
  // Creates `dir` (and an empty manifest) if needed; INVALID_ARGUMENT if an
  // existing manifest is malformed.
  static absl::StatusOr<std::unique_ptr<DatasetWriter>> Create(const std::string& dir);
  virtual ~DatasetWriter() = default;

  // frames[c][t] is the RGB frame (CV_8UC3, R-G-B) of camera c at step t.
  // `info.id` may be empty: a fresh id is assigned. Validates `info` and the
  // frames' sizes first; nothing is written on error (INVALID_ARGUMENT for
  // bad info or frames, ALREADY_EXISTS for an id already in the dataset).
  // Fresh ids are ep_%06d, one past the largest ep_ number in the manifest or
  // on disk. Returns the id used.
  virtual absl::StatusOr<std::string> Add(EpisodeInfo info,
                                          const std::vector<std::vector<cv::Mat>>& frames) = 0;
  virtual int num_episodes() const = 0;
};

}  // namespace reds

#endif  // REDS_MODEL_DATASET_H_
