// Conversion of API frames (reds.v1.Frame: raw RGB or PNG/JPEG bytes) into
// the model's StepFrames (CV_8UC3 RGB, frame_size x frame_size, model camera
// order), with the checks that give every malformed frame its own
// INVALID_ARGUMENT message (wrong shape, wrong byte count, undecodable,
// missing / unknown / repeated camera) and RESOURCE_EXHAUSTED for a frame
// over the size limit. Raw frames are wrapped without copying: the returned
// Mats alias the request, which must outlive them.
//
// Thread safety: thread-safe (no shared state).
#ifndef REDS_SERVER_FRAMES_H_
#define REDS_SERVER_FRAMES_H_

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "google/protobuf/repeated_field.h"
#include "model/reward_model.h"
#include "reds/v1/reward.pb.h"

namespace reds {

// What decodes one frame, with DecodeFrame's contract (below). The server
// uses DecodeFrame; tests inject their own (ServerOptions::frame_decoder).
using FrameDecoder = std::function<absl::StatusOr<cv::Mat>(
    const v1::Frame& frame, const std::string& camera, int frame_size, int64_t max_frame_bytes)>;

// How a request's cameras map onto the model's.
struct CameraLayout {
  std::vector<std::string> names;  // the request's camera order (positional frames)
  std::vector<int> model_index;    // names[i] is model camera model_index[i]
  int frame_size = 0;
  int64_t max_frame_bytes = 0;     // per frame (raw or encoded); 0 = no limit
  FrameDecoder decoder;            // empty: DecodeFrame
};

// `requested` must be exactly the model's cameras in any order (empty: the
// model's). INVALID_ARGUMENT for a name that breaks the name rule
// (model/names.h), and naming the unknown, repeated or missing camera.
absl::StatusOr<CameraLayout> MakeCameraLayout(
    const google::protobuf::RepeatedPtrField<std::string>& requested,
    const std::vector<std::string>& model_cameras, int frame_size, int64_t max_frame_bytes);

// One frame to an RGB Mat of frame_size x frame_size.
absl::StatusOr<cv::Mat> DecodeFrame(const v1::Frame& frame, const std::string& camera,
                                    int frame_size, int64_t max_frame_bytes);

// One step's frames into `out` (model camera order), each decoded with the
// layout's decoder. Messages name the camera (and, through `what`, e.g.
// "step 3", the step).
absl::Status ConvertStep(const v1::StepFrames& frames, const CameraLayout& layout,
                         const std::string& what, StepFrames* out);

// What the first bytes of an encoded frame are. kCorrupt: a PNG or JPEG
// signature without a readable header (no IHDR, a size of 0 or over
// 2^31 - 1, no start-of-frame): such bytes "could not be decoded".
enum class ImageHeader { kNotAnImage, kCorrupt, kPng, kJpeg };

// Width and height (> 0) from a PNG or JPEG header without decoding; both 0
// unless kPng or kJpeg.
ImageHeader PeekImageHeader(const std::string& bytes, int* width, int* height);
// PeekImageHeader is kPng or kJpeg.
bool PeekImageSize(const std::string& bytes, int* width, int* height);

}  // namespace reds

#endif  // REDS_SERVER_FRAMES_H_
