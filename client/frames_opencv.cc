#include "client/frames_opencv.h"

#include <vector>

#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace reds {

v1::Frame RawFrame(const cv::Mat& rgb, const std::string& camera) {
  v1::Frame frame;
  frame.set_camera(camera);
  v1::RawImage* raw = frame.mutable_raw();
  raw->set_height(rgb.rows);
  raw->set_width(rgb.cols);
  raw->set_channels(rgb.channels());
  cv::Mat contiguous = rgb.isContinuous() ? rgb : rgb.clone();
  raw->set_data(reinterpret_cast<const char*>(contiguous.data),
                contiguous.total() * contiguous.elemSize());
  return frame;
}

v1::Frame PngFrame(const cv::Mat& rgb, const std::string& camera) {
  v1::Frame frame;
  frame.set_camera(camera);
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<unsigned char> bytes;
  cv::imencode(".png", bgr, bytes);
  frame.set_encoded(std::string(bytes.begin(), bytes.end()));
  return frame;
}

}  // namespace reds
