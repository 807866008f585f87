// Fuzz target: the Score stream protocol on the in-process server core
// (server/scoring.h, the state machine the gRPC reactor drives) with a real
// tiny model. The input is a sequence of length-prefixed serialized
// reds.v1.ScoreRequest messages (start, step, reset, candidates in any order
// and with any content: names, cameras, instructions, options, frames); each
// is handled as score_stream.cc does, a step that passes the checks is scored
// through RewardModel::ScoreStreamSteps, candidates through
// ScoreProtocol::ScoreCandidates. Every message must end in a reply or a
// status: no crash, leak, or undefined behaviour, whatever the order.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "glog/logging.h"
#include "google/protobuf/stubs/logging.h"
#include "model/artefact.h"
#include "model/options.h"
#include "server/model_servable.h"
#include "server/scoring.h"
#include "server/version_registry.h"
#include "tests/server/server_test_util.h"

namespace {

reds::VersionRegistry& Registry() {
  static reds::VersionRegistry* registry = [] {
    FLAGS_minloglevel = 2;
    // Protobuf logs every string field with invalid UTF-8 at ERROR; most
    // fuzzed inputs have one, and writing the line cost most of the run.
    google::protobuf::SetLogHandler(nullptr);
    const std::string root =
        std::filesystem::temp_directory_path() / ("reds_fuzz_score_" + std::to_string(::getpid()));
    std::filesystem::remove_all(root);
    // The server tests' tiny model (2 cameras, 16x16 frames, task "stack").
    const reds::ModelManifest manifest = reds::testing_util::TinyManifest();
    absl::Status written = reds::WriteInitialModel(manifest, 1, root + "/tiny/1");
    CHECK(written.ok()) << written;
    reds::RegistryOptions options;
    options.root = root;
    options.poll_interval = absl::ZeroDuration();
    auto made = reds::VersionRegistry::Create(options, std::make_unique<reds::RewardModelLoader>());
    CHECK(made.ok()) << made.status();
    CHECK((*made)->Start().ok());
    return made->release();
  }();
  return *registry;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  reds::VersionRegistry& registry = Registry();
  reds::ScoreProtocol protocol;
  reds::RequestLimits limits;
  size_t at = 0;
  for (int message = 0; message < 16 && at + 2 <= size; ++message) {
    const size_t length = std::min<size_t>(size - at - 2, data[at] | (data[at + 1] << 8));
    at += 2;
    reds::v1::ScoreRequest request;
    const bool parsed = request.ParseFromArray(data + at, static_cast<int>(length));
    at += length;
    if (!parsed) continue;
    switch (request.kind_case()) {
      case reds::v1::ScoreRequest::kStart: {
        reds::v1::SessionStarted started;
        if (!protocol.Start(registry, request.start(), message + 1, 4096, absl::Seconds(60), &started,
                            limits)
                 .ok()) {
          return 0;  // the stream ends with that status
        }
        break;
      }
      case reds::v1::ScoreRequest::kStep: {
        if (!protocol.CheckStep(request.step()).ok()) return 0;
        reds::StepFrames frames;
        if (!protocol.ConvertFrames(request.step(), &frames).ok()) break;  // in-stream error
        std::vector<reds::RewardModel::StreamStep> steps = {{protocol.session(), &frames}};
        std::vector<absl::StatusOr<reds::StepScore>> results;
        reds::ScoreTiming timing;
        if (!protocol.model()->ScoreStreamSteps(steps, &results, &timing).ok()) break;
        if (results.size() == 1 && results[0].ok()) {
          reds::v1::StepResult reply;
          protocol.Scored(*results[0], &reply);
        }
        break;
      }
      case reds::v1::ScoreRequest::kReset:
        if (!protocol.Reset().ok()) return 0;
        break;
      case reds::v1::ScoreRequest::kCandidates: {
        if (!protocol.open()) return 0;  // the stream ends (FAILED_PRECONDITION)
        // Small bounds keep an input fast; refusals are in-stream errors.
        reds::RequestLimits small = limits;
        small.max_candidates = 4;
        small.max_unary_steps = 16;
        reds::v1::CandidatesResult result;
        int64_t steps = 0;
        (void)protocol.ScoreCandidates(request.candidates(), small, &result, &steps);
        break;
      }
      default:
        return 0;
    }
  }
  return 0;
}
