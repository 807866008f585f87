// Fuzz target: dataset loading (model/dataset.h). A one-episode dataset
// with valid frames is written once; each input replaces either its
// episode.json (first byte even) or the dataset's manifest.json (odd), and
// Dataset::Open reads it (JSON, every field's type and range, labels,
// failure and dense-reward columns, frame files) and loads a frame. Any input
// must give a dataset or a status.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "glog/logging.h"
#include "model/dataset.h"
#include "model/file_util.h"
#include "opencv2/core.hpp"

namespace {

struct Fixture {
  std::string dir, episode_json, manifest_json;
};

const Fixture& Base() {
  static const Fixture* fixture = [] {
    auto* f = new Fixture;
    f->dir = std::filesystem::temp_directory_path() / ("reds_fuzz_episode_" + std::to_string(::getpid()));
    std::filesystem::remove_all(f->dir);
    auto writer = reds::DatasetWriter::Create(f->dir);
    CHECK(writer.ok()) << writer.status();
    reds::EpisodeInfo info;
    info.task = "push";
    info.instructions = {"reach", "push"};
    info.cameras = {"front"};
    info.height = info.width = 8;
    info.num_steps = 3;
    info.labels = {0, 1, 1};
    std::vector<std::vector<cv::Mat>> frames(1);
    for (int t = 0; t < 3; ++t) frames[0].push_back(cv::Mat(8, 8, CV_8UC3, cv::Scalar(t, 2 * t, 3)));
    auto id = (*writer)->Add(info, frames);
    CHECK(id.ok()) << id.status();
    f->episode_json = *reds::ReadFile(f->dir + "/" + *id + "/episode.json");
    f->manifest_json = *reds::ReadFile(f->dir + "/manifest.json");
    return f;
  }();
  return *fixture;
}

void Write(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const Fixture& f = Base();
  if (size < 1) return 0;
  const std::string input(reinterpret_cast<const char*>(data) + 1, size - 1);
  const bool episode = (data[0] & 1) == 0;
  Write(f.dir + "/ep_000000/episode.json", episode ? input : f.episode_json);
  Write(f.dir + "/manifest.json", episode ? f.manifest_json : input);
  auto ds = reds::Dataset::Open(f.dir);
  if (ds.ok() && (*ds)->num_episodes() > 0) {
    const reds::Episode& e = (*ds)->episode(0);
    if (e.info().num_steps > 0 && !e.info().cameras.empty()) (void)e.LoadFrame(0, e.info().num_steps - 1);
  }
  return 0;
}
