// Fuzz target: frame decoding (server/frames.h). The first byte picks what
// the rest is: a serialized reds.v1.StepFrames converted for a two-camera
// layout; raw pixels with a fuzzed shape; or encoded bytes (PNG/JPEG or
// anything) decoded and their header peeked. Every outcome must be a value
// or a status: no crash, leak, overflow or undefined behaviour.
#include <cstddef>
#include <cstdint>
#include <string>

#include "server/frames.h"

namespace {
constexpr int kSize = 16;
constexpr int64_t kMaxBytes = 1 << 20;
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 3) return 0;
  const uint8_t mode = data[0] % 3;
  const std::string rest(reinterpret_cast<const char*>(data) + 3, size - 3);
  if (mode == 0) {
    reds::v1::StepFrames frames;
    if (!frames.ParseFromString(rest)) return 0;
    google::protobuf::RepeatedPtrField<std::string> requested;
    if (data[1] & 1) {
      requested.Add("wrist");
      requested.Add("front");
    }
    auto layout = reds::MakeCameraLayout(requested, {"front", "wrist"}, kSize, kMaxBytes);
    if (!layout.ok()) return 0;
    reds::StepFrames out;
    (void)reds::ConvertStep(frames, *layout, "step 0", &out);
    return 0;
  }
  reds::v1::Frame frame;
  frame.set_camera("front");
  if (mode == 1) {
    reds::v1::RawImage* raw = frame.mutable_raw();
    raw->set_height(static_cast<int8_t>(data[1]));  // negative sizes too
    raw->set_width(static_cast<int8_t>(data[2]));
    raw->set_channels(data[1] & 0x80 ? 4 : 3);
    raw->set_data(rest);
  } else {
    frame.set_encoded(rest);
    int w = 0, h = 0;
    (void)reds::PeekImageHeader(rest, &w, &h);
  }
  (void)reds::DecodeFrame(frame, "front", kSize, kMaxBytes);
  return 0;
}
