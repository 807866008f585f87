#include "server/frames.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "model/names.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace reds {

absl::StatusOr<CameraLayout> MakeCameraLayout(
    const google::protobuf::RepeatedPtrField<std::string>& requested,
    const std::vector<std::string>& model_cameras, int frame_size, int64_t max_frame_bytes) {
  CameraLayout layout;
  layout.frame_size = frame_size;
  layout.max_frame_bytes = max_frame_bytes;
  if (requested.empty()) {
    layout.names = model_cameras;
    for (size_t i = 0; i < model_cameras.size(); ++i) layout.model_index.push_back(static_cast<int>(i));
    return layout;
  }
  std::vector<bool> seen(model_cameras.size(), false);
  for (const std::string& name : requested) {
    // The name rule first: every message below quotes a safe name only.
    if (absl::Status valid = ValidateName("camera", name); !valid.ok()) return valid;
    auto it = std::find(model_cameras.begin(), model_cameras.end(), name);
    if (it == model_cameras.end()) {
      return absl::InvalidArgumentError(absl::StrCat("unknown camera '", name,
                                                     "': the model's cameras are [",
                                                     absl::StrJoin(model_cameras, ", "), "]"));
    }
    const int index = static_cast<int>(it - model_cameras.begin());
    if (seen[index]) {
      return absl::InvalidArgumentError(absl::StrCat("camera '", name, "' listed twice"));
    }
    seen[index] = true;
    layout.names.push_back(name);
    layout.model_index.push_back(index);
  }
  for (size_t i = 0; i < model_cameras.size(); ++i) {
    if (!seen[i]) {
      return absl::InvalidArgumentError(
          absl::StrCat("missing camera '", model_cameras[i], "': the model needs [",
                       absl::StrJoin(model_cameras, ", "), "]"));
    }
  }
  return layout;
}

ImageHeader PeekImageHeader(const std::string& bytes, int* width, int* height) {
  const auto* b = reinterpret_cast<const unsigned char*>(bytes.data());
  const size_t n = bytes.size();
  *width = *height = 0;
  // PNG: 8-byte signature, then the IHDR chunk (length 13, "IHDR", w, h),
  // each dimension 1 .. 2^31 - 1 (PNG specification).
  static const unsigned char kPng[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (n >= 8 && std::equal(kPng, kPng + 8, b)) {
    static const unsigned char kIhdr[8] = {0, 0, 0, 13, 'I', 'H', 'D', 'R'};
    if (n < 24 || !std::equal(kIhdr, kIhdr + 8, b + 8)) return ImageHeader::kCorrupt;
    const uint32_t w = (uint32_t{b[16]} << 24) | (uint32_t{b[17]} << 16) | (uint32_t{b[18]} << 8) | b[19];
    const uint32_t h = (uint32_t{b[20]} << 24) | (uint32_t{b[21]} << 16) | (uint32_t{b[22]} << 8) | b[23];
    if (w == 0 || h == 0 || w > 0x7fffffffu || h > 0x7fffffffu) return ImageHeader::kCorrupt;
    *width = static_cast<int>(w);
    *height = static_cast<int>(h);
    return ImageHeader::kPng;
  }
  // JPEG: walk the markers to the first start-of-frame.
  if (n >= 2 && b[0] == 0xFF && b[1] == 0xD8) {
    size_t i = 2;
    while (i + 9 < n) {
      if (b[i] != 0xFF) return ImageHeader::kCorrupt;
      const unsigned char marker = b[i + 1];
      if (marker == 0xFF) {
        ++i;
        continue;
      }
      const size_t len = (size_t{b[i + 2]} << 8) | b[i + 3];
      const bool sof = marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 &&
                       marker != 0xCC;
      if (sof) {
        const int h = (b[i + 5] << 8) | b[i + 6];
        const int w = (b[i + 7] << 8) | b[i + 8];
        if (w == 0 || h == 0) return ImageHeader::kCorrupt;
        *width = w;
        *height = h;
        return ImageHeader::kJpeg;
      }
      if (len < 2) return ImageHeader::kCorrupt;
      i += 2 + len;
    }
    return ImageHeader::kCorrupt;
  }
  return ImageHeader::kNotAnImage;
}

bool PeekImageSize(const std::string& bytes, int* width, int* height) {
  const ImageHeader header = PeekImageHeader(bytes, width, height);
  return header == ImageHeader::kPng || header == ImageHeader::kJpeg;
}

absl::StatusOr<cv::Mat> DecodeFrame(const v1::Frame& frame, const std::string& camera,
                                    int frame_size, int64_t max_frame_bytes) {
  switch (frame.image_case()) {
    case v1::Frame::kRaw: {
      const v1::RawImage& raw = frame.raw();
      if (max_frame_bytes > 0 && static_cast<int64_t>(raw.data().size()) > max_frame_bytes) {
        return absl::ResourceExhaustedError(absl::StrCat("camera '", camera, "': frame of ",
                                                         raw.data().size(),
                                                         " bytes is over the limit of ",
                                                         max_frame_bytes));
      }
      if (raw.channels() != 3) {
        return absl::InvalidArgumentError(absl::StrCat(
            "camera '", camera, "': raw frame has ", raw.channels(), " channels, expected 3 (RGB)"));
      }
      if (raw.height() != frame_size || raw.width() != frame_size) {
        return absl::InvalidArgumentError(absl::StrCat(
            "camera '", camera, "': frame is ", raw.height(), "x", raw.width(),
            " (height x width), the model expects ", frame_size, "x", frame_size));
      }
      const int64_t expected = int64_t{frame_size} * frame_size * 3;
      if (static_cast<int64_t>(raw.data().size()) != expected) {
        return absl::InvalidArgumentError(absl::StrCat("camera '", camera, "': raw frame has ",
                                                       raw.data().size(), " bytes, expected ",
                                                       expected, " (", frame_size, "x",
                                                       frame_size, "x3)"));
      }
      // Aliases the request (the model only reads it).
      return cv::Mat(frame_size, frame_size, CV_8UC3,
                     const_cast<char*>(raw.data().data()));
    }
    case v1::Frame::kEncoded: {
      const std::string& bytes = frame.encoded();
      if (max_frame_bytes > 0 && static_cast<int64_t>(bytes.size()) > max_frame_bytes) {
        return absl::ResourceExhaustedError(absl::StrCat("camera '", camera, "': image of ",
                                                         bytes.size(),
                                                         " bytes is over the limit of ",
                                                         max_frame_bytes));
      }
      int width = 0;
      int height = 0;
      switch (PeekImageHeader(bytes, &width, &height)) {
        case ImageHeader::kNotAnImage:
          return absl::InvalidArgumentError(
              absl::StrCat("camera '", camera, "': image bytes are not a PNG or JPEG file"));
        case ImageHeader::kCorrupt:
          return absl::InvalidArgumentError(absl::StrCat(
              "camera '", camera,
              "': image could not be decoded (corrupt PNG/JPEG header: no valid size)"));
        default:
          break;
      }
      if (width != frame_size || height != frame_size) {
        return absl::InvalidArgumentError(absl::StrCat(
            "camera '", camera, "': image is ", height, "x", width,
            " (height x width), the model expects ", frame_size, "x", frame_size));
      }
      // OpenCV reports errors by exceptions (cv::Exception, std::bad_alloc):
      // none leaves this function.
      cv::Mat bgr;
      try {
        cv::Mat buffer(1, static_cast<int>(bytes.size()), CV_8UC1,
                       const_cast<char*>(bytes.data()));
        bgr = cv::imdecode(buffer, cv::IMREAD_COLOR);
      } catch (const std::exception& e) {
        bgr = cv::Mat();
      }
      if (bgr.empty()) {
        return absl::InvalidArgumentError(
            absl::StrCat("camera '", camera, "': image could not be decoded (corrupt PNG/JPEG)"));
      }
      if (bgr.rows != frame_size || bgr.cols != frame_size || bgr.type() != CV_8UC3) {
        return absl::InvalidArgumentError(absl::StrCat("camera '", camera, "': decoded image is ",
                                                       bgr.rows, "x", bgr.cols,
                                                       ", the model expects ", frame_size, "x",
                                                       frame_size));
      }
      cv::Mat rgb;
      try {
        cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
      } catch (const std::exception& e) {
        return absl::InternalError(
            absl::StrCat("camera '", camera, "': colour conversion failed: ", e.what()));
      }
      return rgb;
    }
    default:
      return absl::InvalidArgumentError(
          absl::StrCat("camera '", camera, "': frame has neither raw nor encoded data"));
  }
}

absl::Status ConvertStep(const v1::StepFrames& frames, const CameraLayout& layout,
                         const std::string& what, StepFrames* out) {
  const size_t num_cameras = layout.names.size();
  out->assign(num_cameras, cv::Mat());
  std::vector<bool> filled(num_cameras, false);
  for (int i = 0; i < frames.frames_size(); ++i) {
    const v1::Frame& frame = frames.frames(i);
    size_t slot = 0;
    if (frame.camera().empty()) {
      if (static_cast<size_t>(i) >= num_cameras) {
        return absl::InvalidArgumentError(absl::StrCat(what, ": ", frames.frames_size(),
                                                       " frames for ", num_cameras, " cameras"));
      }
      slot = static_cast<size_t>(i);
    } else {
      auto it = std::find(layout.names.begin(), layout.names.end(), frame.camera());
      if (it == layout.names.end()) {
        return QuotingError(absl::StatusCode::kInvalidArgument,
                            absl::StrCat(what, ": unknown camera '"), frame.camera(), "'");
      }
      slot = static_cast<size_t>(it - layout.names.begin());
    }
    if (filled[slot]) {
      return absl::InvalidArgumentError(
          absl::StrCat(what, ": two frames for camera '", layout.names[slot], "'"));
    }
    absl::StatusOr<cv::Mat> mat =
        layout.decoder != nullptr
            ? layout.decoder(frame, layout.names[slot], layout.frame_size, layout.max_frame_bytes)
            : DecodeFrame(frame, layout.names[slot], layout.frame_size, layout.max_frame_bytes);
    if (!mat.ok()) return PrefixStatus(absl::StrCat(what, ": "), mat.status());
    (*out)[static_cast<size_t>(layout.model_index[slot])] = std::move(*mat);
    filled[slot] = true;
  }
  for (size_t i = 0; i < num_cameras; ++i) {
    if (!filled[i]) {
      return absl::InvalidArgumentError(
          absl::StrCat(what, ": missing frame for camera '", layout.names[i], "'"));
    }
  }
  return absl::OkStatus();
}

}  // namespace reds
