#include "model/internal/feature_cache.h"

#include <openssl/evp.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/file_util.h"
#include "model/status_macros.h"
#include "nlohmann/json.hpp"

namespace reds {
namespace fs = std::filesystem;

namespace {

// File layout: 8-byte magic, the width as little-endian int64, then the
// width float32 values (the machine's byte order: caches are local).
constexpr char kMagic[8] = {'R', 'E', 'D', 'S', 'F', 'C', '1', '\n'};
constexpr int64_t kHeaderBytes = 16;
constexpr int kFormat = 1;

std::string Hex(const uint8_t* data, size_t n) {
  static const char* digits = "0123456789abcdef";
  std::string out(2 * n, '0');
  for (size_t i = 0; i < n; ++i) {
    out[2 * i] = digits[data[i] >> 4];
    out[2 * i + 1] = digits[data[i] & 15];
  }
  return out;
}

}  // namespace

absl::StatusOr<std::string> FeatureCacheNamespace(const std::string& encoder_path, int input_size,
                                                  const std::string& normalisation,
                                                  const std::string& pooling, int64_t width) {
  absl::StatusOr<std::string> digest = Sha256File(encoder_path);
  if (!digest.ok()) {
    return absl::Status(digest.status().code(),
                        absl::StrCat("feature cache: cannot read the encoder: ",
                                     digest.status().message()));
  }
  const nlohmann::json description = {{"format", kFormat},        {"encoder_sha256", *digest},
                                      {"input_size", input_size}, {"normalisation", normalisation},
                                      {"pooling", pooling},       {"width", width}};
  return description.dump();
}

size_t FrameFeatureCache::KeyHash::operator()(const Key& k) const {
  size_t h;
  std::memcpy(&h, k.data(), sizeof(h));
  return h;
}

absl::StatusOr<std::shared_ptr<FrameFeatureCache>> FrameFeatureCache::Create(
    FeatureCacheOptions options) {
  if (options.width <= 0) return absl::InvalidArgumentError("feature cache: width must be positive");
  std::string folder;
  if (!options.dir.empty()) {
    if (options.name_space.empty()) {
      return absl::InvalidArgumentError("feature cache: a disk folder needs a namespace");
    }
    // The folder: the namespace's digest (its first 128 bits), with the
    // namespace written beside the features for whoever looks.
    const std::string digest = Sha256Hex(options.name_space).substr(0, 32);
    folder = (fs::path(options.dir) / digest).string();
    std::error_code ec;
    fs::create_directories(folder, ec);
    if (ec) {
      return absl::InvalidArgumentError(absl::StrCat("feature cache folder ", options.dir,
                                                     " cannot be created: ", ec.message()));
    }
    absl::Status written = WriteFileAtomic((fs::path(folder) / "namespace.json").string(),
                                           nlohmann::json::parse(options.name_space).dump(2) + "\n");
    if (!written.ok()) {
      return absl::InvalidArgumentError(absl::StrCat("feature cache folder ", options.dir,
                                                     " cannot be written: ", written.message()));
    }
  }
  return std::shared_ptr<FrameFeatureCache>(new FrameFeatureCache(std::move(options), folder));
}

FrameFeatureCache::Key FrameFeatureCache::KeyOf(const torch::Tensor& frame) {
  // The pixels as float32 in (3, S, S) row-major order, whatever the
  // caller's memory format, and the shape: equal frames get equal keys on
  // every path (training batches, validation and calibration scoring).
  const torch::Tensor x = frame.to(torch::kFloat32).contiguous();
  const int64_t shape[3] = {x.size(0), x.size(1), x.size(2)};
  Key key;
  unsigned int len = 0;
  EVP_MD_CTX* ctx = EVP_MD_CTX_new();
  CHECK(ctx != nullptr);
  CHECK_EQ(EVP_DigestInit_ex(ctx, EVP_sha256(), nullptr), 1);
  CHECK_EQ(EVP_DigestUpdate(ctx, shape, sizeof(shape)), 1);
  CHECK_EQ(EVP_DigestUpdate(ctx, x.data_ptr<float>(), static_cast<size_t>(x.numel()) * sizeof(float)), 1);
  CHECK_EQ(EVP_DigestFinal_ex(ctx, key.data(), &len), 1);
  EVP_MD_CTX_free(ctx);
  CHECK_EQ(len, key.size());
  return key;
}

std::string FrameFeatureCache::PathOf(const Key& key) const {
  const std::string hex = Hex(key.data(), key.size());
  return (fs::path(folder_) / hex.substr(0, 2) / (hex + ".f32")).string();
}

bool FrameFeatureCache::ReadDisk(const Key& key, torch::Tensor* row) const {
  const std::string path = PathOf(key);
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) return false;
  const int64_t width = options_.width;
  const int64_t expected = kHeaderBytes + width * static_cast<int64_t>(sizeof(float));
  if (static_cast<int64_t>(in.tellg()) != expected) return false;  // torn or foreign: a miss
  in.seekg(0);
  char header[kHeaderBytes];
  in.read(header, kHeaderBytes);
  int64_t stored_width = 0;
  std::memcpy(&stored_width, header + 8, sizeof(stored_width));
  if (!in || std::memcmp(header, kMagic, sizeof(kMagic)) != 0 || stored_width != width) return false;
  torch::Tensor out = torch::empty({width}, torch::kFloat32);
  in.read(reinterpret_cast<char*>(out.data_ptr<float>()), width * static_cast<int64_t>(sizeof(float)));
  if (!in) return false;
  *row = std::move(out);
  return true;
}

void FrameFeatureCache::WriteDisk(const Key& key, const torch::Tensor& row) {
  {
    absl::MutexLock lock(&mu_);
    if (stats_.disk_failed) return;
  }
  const std::string path = PathOf(key);
  const int64_t width = options_.width;
  std::string bytes(static_cast<size_t>(kHeaderBytes + width * static_cast<int64_t>(sizeof(float))), '\0');
  std::memcpy(bytes.data(), kMagic, sizeof(kMagic));
  std::memcpy(bytes.data() + 8, &width, sizeof(width));
  const torch::Tensor x = row.to(torch::kFloat32).contiguous();
  std::memcpy(bytes.data() + kHeaderBytes, x.data_ptr<float>(), static_cast<size_t>(width) * sizeof(float));
  // Written aside and renamed: readers see a whole file or none. Not
  // fsynced (a file lost to a crash is a miss, and a torn one fails the
  // size check).
  std::error_code ec;
  fs::create_directories(fs::path(path).parent_path(), ec);
  thread_local std::mt19937_64 rng{std::random_device{}()};
  const std::string tmp = absl::StrCat(path, ".tmp-", rng());
  absl::Status status = ec ? absl::InternalError(ec.message()) : WriteFile(tmp, bytes);
  if (status.ok()) {
    fs::rename(tmp, path, ec);
    if (ec) status = absl::InternalError(absl::StrCat("cannot rename ", tmp, ": ", ec.message()));
  }
  absl::MutexLock lock(&mu_);
  if (status.ok()) {
    ++stats_.disk_writes;
    return;
  }
  fs::remove(tmp, ec);
  if (!stats_.disk_failed) {
    LOG(WARNING) << "feature cache: writing to " << folder_ << " failed (" << status.message()
                 << "); features are kept in memory only from now on";
  }
  stats_.disk_failed = true;
}

void FrameFeatureCache::Remember(const Key& key, const torch::Tensor& row) {
  const int64_t bytes = row.numel() * static_cast<int64_t>(row.element_size());
  absl::MutexLock lock(&mu_);
  if (rows_.count(key) != 0) return;
  if (stats_.memory_bytes + bytes > options_.memory_budget_bytes) {
    stats_.memory_full = true;
    return;
  }
  rows_.emplace(key, row);
  stats_.memory_bytes += bytes;
  stats_.memory_frames = static_cast<int64_t>(rows_.size());
}

torch::Tensor FrameFeatureCache::Features(
    const torch::Tensor& frames, const std::function<torch::Tensor(const torch::Tensor&)>& compute) {
  torch::NoGradGuard no_grad;
  const int64_t n = frames.size(0);
  std::vector<Key> keys(static_cast<size_t>(n));
  std::vector<torch::Tensor> rows(static_cast<size_t>(n));
  std::vector<int64_t> missing;
  // Equal frames inside one batch (a window's left padding repeats its first
  // frame) are computed once: the first of them stands for the others.
  std::unordered_map<Key, int64_t, KeyHash> first_missing;
  std::vector<std::pair<int64_t, int64_t>> duplicates;  // (frame, the frame it repeats)
  for (int64_t i = 0; i < n; ++i) {
    const Key key = KeyOf(frames[i]);
    keys[static_cast<size_t>(i)] = key;
    {
      absl::MutexLock lock(&mu_);
      auto it = rows_.find(key);
      if (it != rows_.end()) {
        rows[static_cast<size_t>(i)] = it->second;
        ++stats_.memory_hits;
        continue;
      }
    }
    auto dup = first_missing.find(key);
    if (dup != first_missing.end()) {
      duplicates.emplace_back(i, dup->second);
      continue;
    }
    torch::Tensor row;
    if (!folder_.empty() && ReadDisk(key, &row)) {
      rows[static_cast<size_t>(i)] = row;
      Remember(key, row);
      absl::MutexLock lock(&mu_);
      ++stats_.disk_hits;
      continue;
    }
    first_missing.emplace(key, i);
    missing.push_back(i);
  }
  if (!missing.empty()) {
    const torch::Tensor computed =
        compute(frames.index_select(0, torch::tensor(missing, torch::kInt64)));
    TORCH_CHECK(computed.dim() == 2 && computed.size(0) == static_cast<int64_t>(missing.size()) &&
                    computed.size(1) == options_.width,
                "feature cache: the encoder gave ", computed.sizes(), " for ", missing.size(),
                " frames of width ", options_.width);
    for (size_t j = 0; j < missing.size(); ++j) {
      const int64_t i = missing[j];
      torch::Tensor row = computed[static_cast<int64_t>(j)].clone();
      rows[static_cast<size_t>(i)] = row;
      Remember(keys[static_cast<size_t>(i)], row);
      if (!folder_.empty()) WriteDisk(keys[static_cast<size_t>(i)], row);
    }
    absl::MutexLock lock(&mu_);
    stats_.encoded += static_cast<int64_t>(missing.size());
  }
  for (const auto& [i, of] : duplicates) rows[static_cast<size_t>(i)] = rows[static_cast<size_t>(of)];
  return torch::stack(rows);
}

FeatureCacheStats FrameFeatureCache::stats() const {
  absl::MutexLock lock(&mu_);
  return stats_;
}

absl::StatusOr<std::shared_ptr<FrameFeatureCache>> MakeTrainingFeatureCache(
    const ArchitectureOptions& arch, const TrainOptions& train, int64_t width) {
  if (train.frozen_feature_cache_mb <= 0 && train.frozen_feature_cache_dir.empty()) {
    return std::shared_ptr<FrameFeatureCache>();
  }
  FeatureCacheOptions options;
  options.memory_budget_bytes = int64_t{train.frozen_feature_cache_mb} << 20;
  options.width = width;
  options.dir = train.frozen_feature_cache_dir;
  if (!options.dir.empty()) {
    ASSIGN_OR_RETURN(options.name_space,
                     FeatureCacheNamespace(arch.encoder_path, arch.encoder_input_size,
                                           arch.encoder_normalisation, arch.encoder_pooling,
                                           options.width));
  }
  ASSIGN_OR_RETURN(std::shared_ptr<FrameFeatureCache> cache, FrameFeatureCache::Create(options));
  LOG(INFO) << "frozen encoder: each distinct frame is encoded once (features kept in memory up to "
            << train.frozen_feature_cache_mb << " MiB"
            << (options.dir.empty() ? "" : absl::StrCat(" and in ", cache->folder()))
            << "; no shift or colour jitter before the encoder)";
  return cache;
}

void LogFeatureCacheStats(const FrameFeatureCache& cache) {
  const FeatureCacheStats s = cache.stats();
  LOG(INFO) << "frozen-encoder feature cache: " << s.encoded << " frames encoded, "
            << s.memory_hits << " memory hits, " << s.disk_hits << " disk hits, "
            << s.disk_writes << " written to disk; " << s.memory_frames << " frames ("
            << (s.memory_bytes >> 20) << " MiB) in memory"
            << (s.memory_full ? " (budget reached: later frames were read from disk or encoded at every use)" : "")
            << (s.disk_failed ? "; disk writes failed and stopped" : "");
}

}  // namespace reds
