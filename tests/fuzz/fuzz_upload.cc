// Fuzz target: the UploadEpisodes stream's protocol (server/episode_upload.h,
// the state machine the gRPC reactor drives) on a real dataset store. The
// input is a sequence of length-prefixed serialized
// reds.v1.UploadEpisodesRequest messages (start, headers, steps, commit in
// any order and with any content: names, tasks, instructions, cameras,
// labels, failure steps, dense rewards, raw or encoded frames), handled until
// the first error as the reactor does. The oracle: a committed upload is a
// dataset the model library opens, with the episodes the commit reported;
// an upload that ends any other way leaves nothing in the store (no
// dataset, no staging folder). No crash, leak or undefined behaviour.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>

#include "glog/logging.h"
#include "google/protobuf/stubs/logging.h"
#include "model/dataset.h"
#include "server/dataset_store.h"
#include "server/episode_upload.h"

namespace {

reds::DatasetStore& Store() {
  static reds::DatasetStore* store = [] {
    FLAGS_minloglevel = 2;
    google::protobuf::SetLogHandler(nullptr);  // invalid UTF-8 in most inputs' strings
    const std::string root =
        std::filesystem::temp_directory_path() / ("reds_fuzz_upload_" + std::to_string(::getpid()));
    std::filesystem::remove_all(root);
    auto made = reds::DatasetStore::Open(root);
    CHECK(made.ok()) << made.status();
    return made->release();
  }();
  return *store;
}

// Nothing but committed datasets under the root: no staging folder left.
void CheckNoStaging(const std::string& root) {
  for (const auto& entry : std::filesystem::directory_iterator(root)) {
    const std::string name = entry.path().filename().string();
    CHECK(name.rfind(".upload-", 0) != 0) << "a staging folder was left behind: " << name;
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  reds::DatasetStore& store = Store();
  reds::EpisodeRules rules;
  rules.max_frame_bytes = 64 << 10;  // small frames keep an input fast
  std::string committed_name;
  int committed_episodes = -1;
  {
    reds::UploadSession session(&store, rules);
    size_t at = 0;
    for (int message = 0; message < 32 && at + 2 <= size; ++message) {
      const size_t length = std::min<size_t>(size - at - 2, data[at] | (data[at + 1] << 8));
      at += 2;
      reds::v1::UploadEpisodesRequest request;
      const bool parsed = request.ParseFromArray(data + at, static_cast<int>(length));
      at += length;
      if (!parsed) continue;
      if (!session.Handle(request).ok()) break;  // the stream ends with that status
      if (session.committed()) {
        committed_name = session.summary().name;
        committed_episodes = session.summary().episodes;
        break;
      }
    }
  }  // the session ends: an uncommitted upload is removed here
  CheckNoStaging(store.root());
  if (committed_name.empty()) {
    CHECK(store.List().empty()) << "an uncommitted upload left a dataset";
    return 0;
  }
  auto dataset = reds::Dataset::Open(store.PathOf(committed_name));
  CHECK(dataset.ok()) << "a committed upload does not open: " << dataset.status();
  CHECK_EQ((*dataset)->num_episodes(), committed_episodes);
  CHECK_GT(committed_episodes, 0);
  CHECK(store.Delete(committed_name).ok());
  return 0;
}
