// Dataset folders: JSON metadata, one PNG per camera and step, a shared LRU
// frame cache. Format: docs/DATASET_FORMAT.md.
#include "model/dataset.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <list>
#include <map>
#include <set>
#include <utility>

#include <glog/logging.h>
#include <nlohmann/json.hpp>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/synchronization/mutex.h"
#include "model/file_util.h"
#include "model/names.h"
#include "model/status_macros.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace reds {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

constexpr char kFormatName[] = "reds-dataset";
constexpr int kFormatVersion = 1;
constexpr char kManifestName[] = "manifest.json";
constexpr char kEpisodeMetaName[] = "episode.json";
constexpr char kIdPrefix[] = "ep_";

std::string FramePath(const std::string& episode_dir, const std::string& camera, int step) {
  return absl::StrFormat("%s/%s/%06d.png", episode_dir, camera, step);
}

// Safe single path component: [A-Za-z0-9_.-]+, not starting with '.'.
// The number of an id "ep_NNNNNN", or -1 for any other name.
int64_t IdNumber(const std::string& id) {
  if (id.rfind(kIdPrefix, 0) != 0) return -1;
  std::string digits = id.substr(sizeof(kIdPrefix) - 1);
  if (digits.empty() || digits.size() > 12) return -1;
  for (char c : digits) {
    if (c < '0' || c > '9') return -1;
  }
  int64_t n = 0;
  if (!absl::SimpleAtoi(digits, &n)) return -1;
  return n;
}

std::string EpisodeName(const EpisodeInfo& info) {
  return absl::StrCat("episode '", info.id, "'");
}

// ---------------------------------------------------------------- JSON ----

// The shortest decimal that reads back as `value`, as a double: JSON then
// holds 0.25 or 1.37 rather than float noise such as 1.3700000047683716,
// and parsing it and narrowing to float gives `value` again.
double ShortestFloatAsDouble(float value) {
  for (int digits = 1; digits < 9; ++digits) {
    double parsed = 0;
    if (absl::SimpleAtod(absl::StrFormat("%.*g", digits, value), &parsed) &&
        static_cast<float>(parsed) == value) {
      return parsed;
    }
  }
  return static_cast<double>(value);  // exact; always reads back
}

json EpisodeInfoToJson(const EpisodeInfo& info) {
  json j;
  j["id"] = info.id;
  j["task"] = info.task;
  j["instructions"] = info.instructions;
  j["cameras"] = info.cameras;
  j["num_steps"] = info.num_steps;
  j["height"] = info.height;
  j["width"] = info.width;
  j["labels"] = info.labels;
  j["failed_from"] = info.failed_from;
  j["success"] = info.success;
  j["source"] = EpisodeSourceName(info.source);
  // Optional: absent (not empty) without one, so older files rewrite to the
  // same bytes.
  if (!info.dense_reward.empty()) {
    json rewards = json::array();
    for (float r : info.dense_reward) rewards.push_back(ShortestFloatAsDouble(r));
    j["dense_reward"] = std::move(rewards);
  }
  return j;
}

absl::Status FieldError(const std::string& where, const char* field, const char* expected) {
  return absl::InvalidArgumentError(
      absl::StrCat(where, ": field '", field, "' is missing or not ", expected));
}

absl::Status GetString(const json& j, const char* field, const std::string& where,
                       std::string* out) {
  auto it = j.find(field);
  if (it == j.end() || !it->is_string()) return FieldError(where, field, "a string");
  *out = it->get<std::string>();
  return absl::OkStatus();
}

absl::Status GetInt(const json& j, const char* field, const std::string& where, int* out) {
  auto it = j.find(field);
  if (it == j.end() || !it->is_number_integer()) return FieldError(where, field, "an integer");
  int64_t v = it->get<int64_t>();
  if (v < INT32_MIN || v > INT32_MAX) return FieldError(where, field, "a 32-bit integer");
  *out = static_cast<int>(v);
  return absl::OkStatus();
}

absl::Status GetStringList(const json& j, const char* field, const std::string& where,
                           std::vector<std::string>* out) {
  auto it = j.find(field);
  if (it == j.end() || !it->is_array()) return FieldError(where, field, "a list of strings");
  out->clear();
  for (const json& e : *it) {
    if (!e.is_string()) return FieldError(where, field, "a list of strings");
    out->push_back(e.get<std::string>());
  }
  return absl::OkStatus();
}

absl::StatusOr<EpisodeInfo> EpisodeInfoFromJson(const json& j, const std::string& where) {
  if (!j.is_object()) return absl::InvalidArgumentError(absl::StrCat(where, ": not a JSON object"));
  EpisodeInfo info;
  RETURN_IF_ERROR(GetString(j, "id", where, &info.id));
  RETURN_IF_ERROR(GetString(j, "task", where, &info.task));
  RETURN_IF_ERROR(GetStringList(j, "instructions", where, &info.instructions));
  RETURN_IF_ERROR(GetStringList(j, "cameras", where, &info.cameras));
  RETURN_IF_ERROR(GetInt(j, "num_steps", where, &info.num_steps));
  RETURN_IF_ERROR(GetInt(j, "height", where, &info.height));
  RETURN_IF_ERROR(GetInt(j, "width", where, &info.width));
  RETURN_IF_ERROR(GetInt(j, "failed_from", where, &info.failed_from));
  auto labels = j.find("labels");
  if (labels == j.end() || !labels->is_array()) {
    return FieldError(where, "labels", "a list of integers");
  }
  for (const json& e : *labels) {
    if (!e.is_number_integer()) return FieldError(where, "labels", "a list of integers");
    int64_t v = e.get<int64_t>();
    if (v < INT32_MIN || v > INT32_MAX) return FieldError(where, "labels", "a list of integers");
    info.labels.push_back(static_cast<int>(v));
  }
  auto success = j.find("success");
  if (success == j.end() || !success->is_boolean()) return FieldError(where, "success", "a bool");
  info.success = success->get<bool>();
  std::string source;
  RETURN_IF_ERROR(GetString(j, "source", where, &source));
  absl::StatusOr<EpisodeSource> parsed = ParseEpisodeSource(source);
  if (!parsed.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(where, ": ", parsed.status().message()));
  }
  info.source = *parsed;
  auto dense = j.find("dense_reward");  // optional
  if (dense != j.end()) {
    if (!dense->is_array()) return FieldError(where, "dense_reward", "a list of numbers");
    for (const json& e : *dense) {
      if (!e.is_number()) return FieldError(where, "dense_reward", "a list of numbers");
      info.dense_reward.push_back(static_cast<float>(e.get<double>()));
    }
  }
  return info;
}

absl::StatusOr<json> ParseJson(const std::string& text, const std::string& where) {
  try {
    return json::parse(text);
  } catch (const json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(where, ": bad JSON: ", e.what()));
  }
}

// Parses a manifest and returns its episode ids (checked: safe, unique).
absl::StatusOr<std::vector<std::string>> ParseManifest(const std::string& text,
                                                       const std::string& path) {
  ASSIGN_OR_RETURN(json j, ParseJson(text, path));
  if (!j.is_object()) return absl::InvalidArgumentError(absl::StrCat(path, ": not a JSON object"));
  auto format = j.find("format");
  if (format == j.end() || !format->is_string() || format->get<std::string>() != kFormatName) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": 'format' must be \"", kFormatName, "\""));
  }
  auto version = j.find("format_version");
  if (version == j.end() || !version->is_number_integer() ||
      version->get<int64_t>() != kFormatVersion) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": unsupported 'format_version' (this build reads ", kFormatVersion,
                     ")"));
  }
  std::vector<std::string> ids;
  RETURN_IF_ERROR(GetStringList(j, "episodes", path, &ids));
  std::set<std::string> seen;
  for (const std::string& id : ids) {
    if (!IsSafeName(id)) {
      return absl::InvalidArgumentError(
          absl::StrCat(path, ": episode id '", id, "' is not a valid folder name"));
    }
    if (!seen.insert(id).second) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": episode '", id, "' listed twice"));
    }
  }
  return ids;
}

std::string ManifestText(const std::vector<std::string>& ids) {
  json j;
  j["format"] = kFormatName;
  j["format_version"] = kFormatVersion;
  j["episodes"] = ids;
  return j.dump(2) + "\n";
}

// ---------------------------------------------------------- frame cache ----

struct FrameKey {
  int episode;
  int camera;
  int step;
  bool operator==(const FrameKey& o) const {
    return episode == o.episode && camera == o.camera && step == o.step;
  }
  template <typename H>
  friend H AbslHashValue(H h, const FrameKey& k) {
    return H::combine(std::move(h), k.episode, k.camera, k.step);
  }
};

int64_t MatBytes(const cv::Mat& m) { return static_cast<int64_t>(m.total() * m.elemSize()); }

// Thread-safe LRU cache of decoded frames, bounded in bytes.
class FrameCache {
 public:
  explicit FrameCache(int64_t capacity_bytes) : capacity_bytes_(std::max<int64_t>(0, capacity_bytes)) {}

  // A copy of the cached frame, or an empty Mat on a miss.
  cv::Mat Lookup(const FrameKey& key) {
    absl::MutexLock lock(&mu_);
    auto it = index_.find(key);
    if (it == index_.end()) {
      ++misses_;
      return cv::Mat();
    }
    ++hits_;
    lru_.splice(lru_.begin(), lru_, it->second);  // most recently used first
    return it->second->second.clone();
  }

  // Stores `frame` (not copied; the caller must not modify it afterwards).
  void Insert(const FrameKey& key, cv::Mat frame) {
    const int64_t bytes = MatBytes(frame);
    if (bytes > capacity_bytes_) return;
    absl::MutexLock lock(&mu_);
    if (index_.contains(key)) return;  // another thread decoded it meanwhile
    while (bytes_ + bytes > capacity_bytes_ && !lru_.empty()) {
      bytes_ -= MatBytes(lru_.back().second);
      index_.erase(lru_.back().first);
      lru_.pop_back();
    }
    lru_.emplace_front(key, std::move(frame));
    index_[key] = lru_.begin();
    bytes_ += bytes;
  }

  FrameCacheStats Stats() const {
    absl::MutexLock lock(&mu_);
    FrameCacheStats s;
    s.capacity_bytes = capacity_bytes_;
    s.bytes = bytes_;
    s.entries = static_cast<int64_t>(lru_.size());
    s.hits = hits_;
    s.misses = misses_;
    return s;
  }

 private:
  using Entry = std::pair<FrameKey, cv::Mat>;
  const int64_t capacity_bytes_;
  mutable absl::Mutex mu_;
  std::list<Entry> lru_ ABSL_GUARDED_BY(mu_);
  absl::flat_hash_map<FrameKey, std::list<Entry>::iterator> index_ ABSL_GUARDED_BY(mu_);
  int64_t bytes_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t hits_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t misses_ ABSL_GUARDED_BY(mu_) = 0;
};

// ------------------------------------------------------------- reading ----

// Decodes and checks one frame file; DATA_LOSS on any problem.
absl::StatusOr<cv::Mat> DecodeFrame(const std::string& path, const EpisodeInfo& info,
                                    const std::string& camera, int step) {
  const std::string where =
      absl::StrCat(EpisodeName(info), " camera '", camera, "' step ", step);
  cv::Mat bgr;
  try {
    bgr = cv::imread(path, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception& e) {
    return absl::DataLossError(absl::StrCat(where, ": cannot decode ", path, ": ", e.what()));
  }
  if (bgr.empty()) {
    std::error_code ec;
    if (!fs::exists(path, ec)) {
      return absl::DataLossError(absl::StrCat(where, ": missing frame file ", path));
    }
    return absl::DataLossError(absl::StrCat(where, ": cannot decode ", path));
  }
  if (bgr.type() != CV_8UC3) {
    return absl::DataLossError(absl::StrFormat("%s: frame %s has %d channel(s) of depth %d, "
                                               "expected 3 channels of 8 bits",
                                               where, path, bgr.channels(), bgr.depth()));
  }
  if (bgr.rows != info.height || bgr.cols != info.width) {
    return absl::DataLossError(absl::StrFormat("%s: frame %s is %dx%d, expected %dx%d", where,
                                               path, bgr.rows, bgr.cols, info.height,
                                               info.width));
  }
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  return rgb;
}

class EpisodeImpl : public Episode {
 public:
  EpisodeImpl(EpisodeInfo info, std::string dir, int index, std::shared_ptr<FrameCache> cache)
      : info_(std::move(info)), dir_(std::move(dir)), index_(index), cache_(std::move(cache)) {}

  const EpisodeInfo& info() const override { return info_; }

  absl::StatusOr<cv::Mat> LoadFrame(int camera, int step) const override {
    if (camera < 0 || camera >= static_cast<int>(info_.cameras.size())) {
      return absl::InvalidArgumentError(absl::StrFormat(
          "%s: camera index %d out of range [0, %d)", EpisodeName(info_), camera,
          info_.cameras.size()));
    }
    if (step < 0 || step >= info_.num_steps) {
      return absl::InvalidArgumentError(absl::StrFormat("%s: step %d out of range [0, %d)",
                                                        EpisodeName(info_), step,
                                                        info_.num_steps));
    }
    const FrameKey key{index_, camera, step};
    cv::Mat cached = cache_->Lookup(key);
    if (!cached.empty()) return cached;
    const std::string& name = info_.cameras[camera];
    ASSIGN_OR_RETURN(cv::Mat frame, DecodeFrame(FramePath(dir_, name, step), info_, name, step));
    cache_->Insert(key, frame.clone());
    return frame;
  }

 private:
  const EpisodeInfo info_;
  const std::string dir_;  // the episode's folder
  const int index_;        // position in the dataset (cache key)
  const std::shared_ptr<FrameCache> cache_;
};

class DatasetImpl : public Dataset {
 public:
  DatasetImpl(std::string dir, std::vector<std::unique_ptr<EpisodeImpl>> episodes,
              std::string digest, std::shared_ptr<FrameCache> cache)
      : dir_(std::move(dir)),
        episodes_(std::move(episodes)),
        digest_(std::move(digest)),
        cache_(std::move(cache)) {
    for (int i = 0; i < static_cast<int>(episodes_.size()); ++i) {
      by_id_[episodes_[i]->info().id] = i;
    }
  }

  const std::string& dir() const override { return dir_; }
  int num_episodes() const override { return static_cast<int>(episodes_.size()); }
  const Episode& episode(int index) const override {
    CHECK_GE(index, 0);
    CHECK_LT(index, num_episodes());
    return *episodes_[index];
  }
  const std::string& digest() const override { return digest_; }
  int FindEpisode(const std::string& id) const override {
    auto it = by_id_.find(id);
    return it == by_id_.end() ? -1 : it->second;
  }
  FrameCacheStats frame_cache_stats() const override { return cache_->Stats(); }

 private:
  const std::string dir_;
  const std::vector<std::unique_ptr<EpisodeImpl>> episodes_;
  const std::string digest_;
  const std::shared_ptr<FrameCache> cache_;
  absl::flat_hash_map<std::string, int> by_id_;  // constant after construction
};

// Adds one file's name and bytes to a digest input, length-prefixed so that
// different splits of the same bytes hash differently.
void AppendDigestPart(const std::string& name, const std::string& bytes, std::string* out) {
  absl::StrAppend(out, name, "\n", bytes.size(), "\n", bytes, "\n");
}

// ------------------------------------------------------------- writing ----

absl::Status CheckFrames(const EpisodeInfo& info,
                         const std::vector<std::vector<cv::Mat>>& frames) {
  if (frames.size() != info.cameras.size()) {
    return absl::InvalidArgumentError(
        absl::StrFormat("%s: frames for %d camera(s) given, info lists %d", EpisodeName(info),
                        frames.size(), info.cameras.size()));
  }
  for (size_t c = 0; c < frames.size(); ++c) {
    if (static_cast<int>(frames[c].size()) != info.num_steps) {
      return absl::InvalidArgumentError(absl::StrFormat(
          "%s camera '%s': %d frame(s), expected num_steps = %d (cameras must have equal "
          "length)",
          EpisodeName(info), info.cameras[c], frames[c].size(), info.num_steps));
    }
    for (int t = 0; t < info.num_steps; ++t) {
      const cv::Mat& f = frames[c][t];
      if (f.empty() || f.type() != CV_8UC3) {
        return absl::InvalidArgumentError(absl::StrFormat(
            "%s camera '%s' step %d: frame must be CV_8UC3 (3-channel 8-bit RGB), got %d "
            "channel(s) of depth %d",
            EpisodeName(info), info.cameras[c], t, f.empty() ? 0 : f.channels(), f.depth()));
      }
      if (f.rows != info.height || f.cols != info.width) {
        return absl::InvalidArgumentError(absl::StrFormat(
            "%s camera '%s' step %d: frame is %dx%d, expected %dx%d", EpisodeName(info),
            info.cameras[c], t, f.rows, f.cols, info.height, info.width));
      }
    }
  }
  return absl::OkStatus();
}

// Flushes everything written under `dir` to disk (one syncfs call instead of
// an fsync per frame). Best effort.
void SyncFilesystemOf(const std::string& dir) {
  int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY);
  if (fd < 0) return;
  ::syncfs(fd);
  ::close(fd);
}

absl::Status WriteEpisodeFiles(const std::string& staging, const EpisodeInfo& info,
                               const std::vector<std::vector<cv::Mat>>& frames) {
  std::error_code ec;
  std::vector<int> params = {cv::IMWRITE_PNG_COMPRESSION, 3};
  std::vector<uchar> png;
  cv::Mat bgr;
  for (size_t c = 0; c < frames.size(); ++c) {
    const std::string cam_dir = absl::StrCat(staging, "/", info.cameras[c]);
    fs::create_directory(cam_dir, ec);
    if (ec) return absl::InternalError(absl::StrCat("cannot create ", cam_dir, ": ", ec.message()));
    for (int t = 0; t < info.num_steps; ++t) {
      const std::string path = FramePath(staging, info.cameras[c], t);
      try {
        cv::cvtColor(frames[c][t], bgr, cv::COLOR_RGB2BGR);
        if (!cv::imencode(".png", bgr, png, params)) {
          return absl::InternalError(absl::StrCat("cannot encode ", path));
        }
      } catch (const cv::Exception& e) {
        return absl::InternalError(absl::StrCat("cannot encode ", path, ": ", e.what()));
      }
      RETURN_IF_ERROR(WriteFile(
          path, absl::string_view(reinterpret_cast<const char*>(png.data()), png.size())));
    }
  }
  return WriteFileAtomic(absl::StrCat(staging, "/", kEpisodeMetaName),
                         EpisodeInfoToJson(info).dump(2) + "\n");
}

class MergedEpisode : public Episode {
 public:
  MergedEpisode(const Episode* inner, std::string id) : inner_(inner), info_(inner->info()) {
    info_.id = std::move(id);
  }
  const EpisodeInfo& info() const override { return info_; }
  absl::StatusOr<cv::Mat> LoadFrame(int camera, int step) const override {
    return inner_->LoadFrame(camera, step);
  }

 private:
  const Episode* const inner_;
  EpisodeInfo info_;
};

class MergedDataset : public Dataset {
 public:
  explicit MergedDataset(std::vector<std::unique_ptr<Dataset>> parts) : parts_(std::move(parts)) {
    std::string digests;
    for (size_t p = 0; p < parts_.size(); ++p) {
      if (p > 0) dir_ += "+";
      dir_ += parts_[p]->dir();
      digests += parts_[p]->digest();
      for (int i = 0; i < parts_[p]->num_episodes(); ++i) {
        const Episode& e = parts_[p]->episode(i);
        std::string id = absl::StrCat(p, ".", e.info().id);
        by_id_[id] = static_cast<int>(episodes_.size());
        episodes_.push_back(std::make_unique<MergedEpisode>(&e, std::move(id)));
      }
    }
    digest_ = Sha256Hex(digests);
  }
  const std::string& dir() const override { return dir_; }
  int num_episodes() const override { return static_cast<int>(episodes_.size()); }
  const Episode& episode(int index) const override {
    CHECK_GE(index, 0);
    CHECK_LT(index, num_episodes());
    return *episodes_[index];
  }
  const std::string& digest() const override { return digest_; }
  int FindEpisode(const std::string& id) const override {
    auto it = by_id_.find(id);
    return it == by_id_.end() ? -1 : it->second;
  }
  FrameCacheStats frame_cache_stats() const override {
    FrameCacheStats total;
    for (const auto& part : parts_) {
      const FrameCacheStats s = part->frame_cache_stats();
      total.capacity_bytes += s.capacity_bytes;
      total.bytes += s.bytes;
      total.entries += s.entries;
      total.hits += s.hits;
      total.misses += s.misses;
    }
    return total;
  }

 private:
  const std::vector<std::unique_ptr<Dataset>> parts_;
  std::vector<std::unique_ptr<MergedEpisode>> episodes_;
  std::map<std::string, int> by_id_;
  std::string dir_;
  std::string digest_;
};

class DatasetWriterImpl : public DatasetWriter {
 public:
  DatasetWriterImpl(std::string dir, std::vector<std::string> ids, int64_t next_number)
      : dir_(std::move(dir)), ids_(std::move(ids)), next_number_(next_number) {
    for (const std::string& id : ids_) known_.insert(id);
  }

  absl::StatusOr<std::string> Add(EpisodeInfo info,
                                  const std::vector<std::vector<cv::Mat>>& frames) override {
    if (info.id.empty()) {
      do {
        info.id = absl::StrFormat("%s%06d", kIdPrefix, next_number_++);
      } while (known_.count(info.id) > 0);
    }
    RETURN_IF_ERROR(ValidateEpisodeInfo(info));
    if (known_.count(info.id) > 0) {
      return absl::AlreadyExistsError(
          absl::StrCat(EpisodeName(info), " already exists in ", dir_));
    }
    RETURN_IF_ERROR(CheckFrames(info, frames));

    const std::string final_dir = absl::StrCat(dir_, "/", info.id);
    ASSIGN_OR_RETURN(std::string staging, MakeStagingDir(final_dir));
    absl::Status s = WriteEpisodeFiles(staging, info, frames);
    if (s.ok()) {
      SyncFilesystemOf(staging);
      s = CommitStagingDir(staging, final_dir);
    }
    if (!s.ok()) {
      std::error_code ec;
      fs::remove_all(staging, ec);
      return s;
    }
    std::vector<std::string> ids = ids_;
    ids.push_back(info.id);
    RETURN_IF_ERROR(WriteFileAtomic(absl::StrCat(dir_, "/", kManifestName), ManifestText(ids)));
    ids_ = std::move(ids);
    known_.insert(info.id);
    int64_t n = IdNumber(info.id);
    if (n >= next_number_) next_number_ = n + 1;
    return info.id;
  }

  int num_episodes() const override { return static_cast<int>(ids_.size()); }

 private:
  const std::string dir_;
  std::vector<std::string> ids_;  // the manifest's episodes, in order
  std::set<std::string> known_;   // ids_ as a set
  int64_t next_number_;           // next candidate for a fresh ep_ id
};

}  // namespace

absl::StatusOr<std::unique_ptr<Dataset>> MergeDatasets(std::vector<std::unique_ptr<Dataset>> parts) {
  if (parts.empty()) return absl::InvalidArgumentError("no datasets to merge");
  for (const auto& part : parts) {
    if (part == nullptr) return absl::InvalidArgumentError("a dataset to merge is null");
  }
  if (parts.size() == 1) return std::move(parts[0]);
  return std::unique_ptr<Dataset>(new MergedDataset(std::move(parts)));
}

// ------------------------------------------------------------ public API ----

const char* EpisodeSourceName(EpisodeSource source) {
  switch (source) {
    case EpisodeSource::kExpert:
      return "expert";
    case EpisodeSource::kRollout:
      return "rollout";
    case EpisodeSource::kRelabelled:
      return "relabelled";
  }
  return "unknown";
}

absl::StatusOr<EpisodeSource> ParseEpisodeSource(const std::string& name) {
  if (name == "expert") return EpisodeSource::kExpert;
  if (name == "rollout") return EpisodeSource::kRollout;
  if (name == "relabelled") return EpisodeSource::kRelabelled;
  return absl::InvalidArgumentError(absl::StrCat(
      "unknown episode source '", name, "' (expected expert, rollout or relabelled)"));
}

bool operator==(const EpisodeInfo& a, const EpisodeInfo& b) {
  return a.id == b.id && a.task == b.task && a.instructions == b.instructions &&
         a.cameras == b.cameras && a.num_steps == b.num_steps && a.height == b.height &&
         a.width == b.width && a.labels == b.labels && a.failed_from == b.failed_from &&
         a.success == b.success && a.source == b.source && a.dense_reward == b.dense_reward;
}

absl::Status ValidateEpisodeInfo(const EpisodeInfo& info) {
  const std::string name = EpisodeName(info);
  auto bad = [&name](const std::string& what) {
    return absl::InvalidArgumentError(absl::StrCat(name, ": ", what));
  };
  if (!info.id.empty() && !IsSafeName(info.id)) {
    return bad("id must be a folder name of [A-Za-z0-9_.-] not starting with '.'");
  }
  if (info.instructions.empty()) return bad("no subtask instructions");
  for (size_t i = 0; i < info.instructions.size(); ++i) {
    if (info.instructions[i].empty()) return bad(absl::StrCat("instruction ", i, " is empty"));
  }
  if (info.cameras.empty()) return bad("no cameras");
  std::set<std::string> cameras;
  for (const std::string& cam : info.cameras) {
    if (!IsSafeName(cam)) {
      return bad(absl::StrCat("camera name '", cam,
                              "' must be a folder name of [A-Za-z0-9_.-] not starting with '.'"));
    }
    if (!cameras.insert(cam).second) return bad(absl::StrCat("duplicate camera '", cam, "'"));
  }
  if (info.num_steps < 1) return bad(absl::StrCat("num_steps = ", info.num_steps, " (must be >= 1)"));
  if (info.height < 1 || info.width < 1) {
    return bad(absl::StrCat("frame size ", info.height, "x", info.width, " (must be >= 1x1)"));
  }
  if (static_cast<int>(info.labels.size()) != info.num_steps) {
    return bad(absl::StrCat(info.labels.size(), " labels for num_steps = ", info.num_steps));
  }
  const int m = info.num_subtasks();
  int last = kUnlabelled;
  for (int t = 0; t < info.num_steps; ++t) {
    const int label = info.labels[t];
    if (label < kUnlabelled || label >= m) {
      return bad(absl::StrCat("step ", t, ": label ", label, " out of range [-1, ", m, ")"));
    }
    if (label == kUnlabelled) continue;
    if (info.source == EpisodeSource::kExpert && label < last) {
      return bad(absl::StrCat("step ", t, ": label ", label, " after ", last,
                              " (expert labels must be non-decreasing)"));
    }
    last = label;
  }
  if (info.failed_from < -1 || info.failed_from >= info.num_steps) {
    return bad(absl::StrCat("failed_from = ", info.failed_from, " out of range [-1, ",
                            info.num_steps, ")"));
  }
  if (!info.dense_reward.empty()) {
    if (static_cast<int>(info.dense_reward.size()) != info.num_steps) {
      return bad(absl::StrCat(info.dense_reward.size(), " dense rewards for num_steps = ",
                              info.num_steps, " (give one per step or none)"));
    }
    for (int t = 0; t < info.num_steps; ++t) {
      if (!std::isfinite(info.dense_reward[t])) {
        return bad(absl::StrCat("step ", t, ": dense reward ", info.dense_reward[t],
                                " is not finite"));
      }
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<Dataset>> Dataset::Open(const std::string& dir,
                                                       const DatasetOptions& options) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    return absl::NotFoundError(absl::StrCat("no dataset folder ", dir));
  }
  const std::string manifest_path = absl::StrCat(dir, "/", kManifestName);
  ASSIGN_OR_RETURN(std::string manifest, ReadFile(manifest_path));
  ASSIGN_OR_RETURN(std::vector<std::string> ids, ParseManifest(manifest, manifest_path));

  std::string digest_input;
  AppendDigestPart(kManifestName, manifest, &digest_input);
  auto cache = std::make_shared<FrameCache>(options.frame_cache_bytes);
  std::vector<std::unique_ptr<EpisodeImpl>> episodes;
  episodes.reserve(ids.size());
  for (const std::string& id : ids) {
    const std::string ep_dir = absl::StrCat(dir, "/", id);
    const std::string meta_path = absl::StrCat(ep_dir, "/", kEpisodeMetaName);
    absl::StatusOr<std::string> meta = ReadFile(meta_path);
    if (!meta.ok()) {
      if (absl::IsNotFound(meta.status())) {
        return absl::DataLossError(
            absl::StrCat("episode '", id, "' is in the manifest but has no ", meta_path));
      }
      return meta.status();
    }
    const std::string where = absl::StrCat("episode '", id, "' (", meta_path, ")");
    ASSIGN_OR_RETURN(json j, ParseJson(*meta, where));
    ASSIGN_OR_RETURN(EpisodeInfo info, EpisodeInfoFromJson(j, where));
    if (info.id != id) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, ": id '", info.id, "' does not match its folder"));
    }
    RETURN_IF_ERROR(ValidateEpisodeInfo(info));
    for (const std::string& cam : info.cameras) {
      for (int t = 0; t < info.num_steps; ++t) {
        const std::string path = FramePath(ep_dir, cam, t);
        if (!fs::is_regular_file(path, ec)) {
          return absl::DataLossError(absl::StrCat(EpisodeName(info), " camera '", cam,
                                                  "' step ", t, ": missing frame file ", path));
        }
        if (options.verify_all_frames) {
          RETURN_IF_ERROR(DecodeFrame(path, info, cam, t).status());
        }
      }
    }
    AppendDigestPart(absl::StrCat(id, "/", kEpisodeMetaName), *meta, &digest_input);
    const int index = static_cast<int>(episodes.size());
    episodes.push_back(std::make_unique<EpisodeImpl>(std::move(info), ep_dir, index, cache));
  }
  return std::unique_ptr<Dataset>(
      new DatasetImpl(dir, std::move(episodes), Sha256Hex(digest_input), std::move(cache)));
}

absl::StatusOr<std::unique_ptr<DatasetWriter>> DatasetWriter::Create(const std::string& dir) {
  std::error_code ec;
  if (fs::exists(dir, ec) && !fs::is_directory(dir, ec)) {
    return absl::FailedPreconditionError(absl::StrCat(dir, " exists and is not a folder"));
  }
  fs::create_directories(dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", dir, ": ", ec.message()));
  const std::string manifest_path = absl::StrCat(dir, "/", kManifestName);
  std::vector<std::string> ids;
  if (fs::exists(manifest_path, ec)) {
    ASSIGN_OR_RETURN(std::string text, ReadFile(manifest_path));
    ASSIGN_OR_RETURN(ids, ParseManifest(text, manifest_path));
  } else {
    RETURN_IF_ERROR(WriteFileAtomic(manifest_path, ManifestText(ids)));
  }
  // Fresh ids continue after the largest ep_ number listed or lying on disk
  // (an episode folder left by a crash before its manifest update).
  int64_t largest = -1;
  for (const std::string& id : ids) largest = std::max(largest, IdNumber(id));
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    largest = std::max(largest, IdNumber(it->path().filename().string()));
  }
  return std::unique_ptr<DatasetWriter>(new DatasetWriterImpl(dir, std::move(ids), largest + 1));
}

}  // namespace reds
