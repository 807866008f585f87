// Tests of the API-frame conversion: raw and PNG/JPEG frames, camera
// mapping, and the exact error of every malformed frame.
#include "server/frames.h"

#include <vector>

#include "client/frames_opencv.h"
#include "client/reward_client.h"
#include "gtest/gtest.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace reds {
namespace {

cv::Mat Gradient(int size) {
  cv::Mat m(size, size, CV_8UC3);
  for (int y = 0; y < size; ++y) {
    for (int x = 0; x < size; ++x) m.at<cv::Vec3b>(y, x) = cv::Vec3b(x * 4, y * 4, 200);
  }
  return m;
}

google::protobuf::RepeatedPtrField<std::string> Names(std::vector<std::string> names) {
  google::protobuf::RepeatedPtrField<std::string> out;
  for (auto& n : names) *out.Add() = n;
  return out;
}

TEST(FramesTest, RawFrameAliasesTheRequest) {
  const cv::Mat rgb = Gradient(16);
  v1::Frame frame = RawFrame(rgb);
  auto mat = DecodeFrame(frame, "front", 16, 0);
  ASSERT_TRUE(mat.ok()) << mat.status();
  EXPECT_EQ(mat->data, reinterpret_cast<const uchar*>(frame.raw().data().data()));
  EXPECT_EQ(cv::norm(*mat, rgb, cv::NORM_INF), 0);
}

TEST(FramesTest, PngDecodesToRgbExactlyAndJpegApproximately) {
  const cv::Mat rgb = Gradient(16);
  auto png = DecodeFrame(PngFrame(rgb), "front", 16, 0);
  ASSERT_TRUE(png.ok()) << png.status();
  EXPECT_EQ(cv::norm(*png, rgb, cv::NORM_INF), 0) << "channel order must be R-G-B";
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<uchar> bytes;
  cv::imencode(".jpg", bgr, bytes, {cv::IMWRITE_JPEG_QUALITY, 100});
  v1::Frame jpeg;
  jpeg.set_encoded(std::string(bytes.begin(), bytes.end()));
  int w = 0, h = 0;
  EXPECT_TRUE(PeekImageSize(jpeg.encoded(), &w, &h));
  EXPECT_EQ(w, 16);
  EXPECT_EQ(h, 16);
  auto decoded = DecodeFrame(jpeg, "front", 16, 0);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_LT(cv::norm(*decoded, rgb, cv::NORM_INF), 20);
  // Red stays in channel 0.
  EXPECT_NEAR(decoded->at<cv::Vec3b>(0, 0)[2], 200, 10);
}

TEST(FramesTest, MalformedFramesGetExactCodes) {
  const cv::Mat rgb = Gradient(16);
  EXPECT_EQ(DecodeFrame(RawFrame(Gradient(8)), "c", 16, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  v1::Frame truncated = RawFrame(rgb);
  truncated.mutable_raw()->mutable_data()->pop_back();
  EXPECT_EQ(DecodeFrame(truncated, "c", 16, 0).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(DecodeFrame(RawFrame(rgb), "c", 16, 100).status().code(),
            absl::StatusCode::kResourceExhausted);
  v1::Frame png = PngFrame(Gradient(32));
  auto wrong_size = DecodeFrame(png, "c", 16, 0);
  EXPECT_EQ(wrong_size.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(wrong_size.status().message().find("32x32"), std::string::npos);
  v1::Frame empty;
  EXPECT_EQ(DecodeFrame(empty, "c", 16, 0).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(FramesTest, CameraLayoutAndStepConversion) {
  const std::vector<std::string> model = {"front", "wrist"};
  EXPECT_EQ(MakeCameraLayout(Names({"front", "front"}), model, 16, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(MakeCameraLayout(Names({"side", "front"}), model, 16, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  auto layout = MakeCameraLayout(Names({"wrist", "front"}), model, 16, 0);
  ASSERT_TRUE(layout.ok());
  const cv::Mat a = Gradient(16);
  const cv::Mat b = cv::Mat(16, 16, CV_8UC3, cv::Scalar(1, 2, 3));
  v1::StepFrames step;
  *step.add_frames() = RawFrame(a);  // positional: wrist
  *step.add_frames() = RawFrame(b);  // positional: front
  StepFrames out;
  ASSERT_TRUE(ConvertStep(step, *layout, "step 0", &out).ok());
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(cv::norm(out[0], b, cv::NORM_INF), 0);  // model order: front first
  EXPECT_EQ(cv::norm(out[1], a, cv::NORM_INF), 0);
  v1::StepFrames named;
  *named.add_frames() = RawFrame(a, "wrist");
  *named.add_frames() = RawFrame(b, "wrist");
  absl::Status twice = ConvertStep(named, *layout, "step 4", &out);
  EXPECT_EQ(twice.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(twice.message().find("step 4: two frames for camera 'wrist'"), std::string::npos);
  v1::StepFrames three = step;
  *three.add_frames() = RawFrame(a);
  EXPECT_EQ(ConvertStep(three, *layout, "s", &out).code(), absl::StatusCode::kInvalidArgument);
}

// Issue 12: a PNG signature followed by garbage was reported with negative
// sizes ("-1629999847x-1730691372").
TEST(FramesTest, ASignatureWithoutAValidHeaderCannotBeDecoded) {
  const std::string png = PngFrame(Gradient(16)).encoded();
  std::vector<std::string> corrupt;
  std::string garbage = png.substr(0, 8);
  for (int i = 0; i < 200; ++i) garbage.push_back(static_cast<char>(0x9e + i * 37));
  corrupt.push_back(garbage);
  corrupt.push_back(png.substr(0, 8));                         // the signature alone
  std::string zero = png;
  for (int i = 16; i < 20; ++i) zero[static_cast<size_t>(i)] = 0;  // width 0
  corrupt.push_back(zero);
  std::string huge = png;
  huge[16] = static_cast<char>(0x80);                           // width over 2^31 - 1
  corrupt.push_back(huge);
  corrupt.push_back(std::string("\xff\xd8\xff\xe0") + std::string(40, '\x01'));  // JPEG, no frame
  for (const std::string& bytes : corrupt) {
    v1::Frame frame;
    frame.set_encoded(bytes);
    int w = -1, h = -1;
    EXPECT_EQ(PeekImageHeader(bytes, &w, &h), ImageHeader::kCorrupt);
    EXPECT_EQ(w, 0);
    EXPECT_EQ(h, 0);
    EXPECT_FALSE(PeekImageSize(bytes, &w, &h));
    absl::Status s = DecodeFrame(frame, "front", 16, 0).status();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(s.message().find("could not be decoded"), std::string::npos) << s;
    EXPECT_EQ(s.message().find('-'), std::string::npos) << "no negative sizes: " << s;
  }
  int w = 0, h = 0;
  EXPECT_EQ(PeekImageHeader(png, &w, &h), ImageHeader::kPng);
  EXPECT_EQ(w, 16);
  EXPECT_EQ(PeekImageHeader("hello", &w, &h), ImageHeader::kNotAnImage);
}

// Camera names follow the name rule; an unknown one in a step is quoted short.
TEST(FramesTest, CameraNamesAreBoundedInEveryMessage) {
  const std::vector<std::string> model = {"front", "wrist"};
  const std::string long_name(10000, 'c');
  absl::Status layout = MakeCameraLayout(Names({long_name, "front"}), model, 16, 0).status();
  EXPECT_EQ(layout.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_LT(layout.message().size(), 400u) << layout;
  EXPECT_EQ(MakeCameraLayout(Names({"../x", "front"}), model, 16, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  auto ok = MakeCameraLayout(Names({}), model, 16, 0);
  ASSERT_TRUE(ok.ok());
  v1::StepFrames step;
  *step.add_frames() = RawFrame(Gradient(16), long_name);
  StepFrames out;
  absl::Status unknown = ConvertStep(step, *ok, "step 0", &out);
  EXPECT_EQ(unknown.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_LT(unknown.message().size(), 400u) << unknown;
  EXPECT_NE(unknown.message().find("step 0: unknown camera 'ccc"), std::string::npos);
}

}  // namespace
}  // namespace reds
