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

}  // namespace
}  // namespace reds
