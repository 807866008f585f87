// OpenCV helpers for the proto-level client (client/reward_client.h): a
// cv::Mat as a raw or PNG-encoded v1::Frame. Kept apart so that the client
// library itself needs no OpenCV.
#ifndef REDS_CLIENT_FRAMES_OPENCV_H_
#define REDS_CLIENT_FRAMES_OPENCV_H_

#include <string>

#include "opencv2/core.hpp"
#include "reds/v1/reward.pb.h"

namespace reds {

// `rgb` is CV_8UC3 in R-G-B order.
v1::Frame RawFrame(const cv::Mat& rgb, const std::string& camera = "");
// PNG-encodes `rgb` (converted to BGR for OpenCV) into Frame.encoded.
v1::Frame PngFrame(const cv::Mat& rgb, const std::string& camera = "");

}  // namespace reds

#endif  // REDS_CLIENT_FRAMES_OPENCV_H_
