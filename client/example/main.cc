// reward_loop SERVER MODEL: streams 20 grey frames per camera and prints the reward.
#include <cstdio>
#include <vector>

#include "reds/client.h"

int main(int argc, char** argv) {
  if (argc != 3) return std::fprintf(stderr, "usage: reward_loop HOST:PORT MODEL\n"), 2;
  auto client = reds::client::Client::Connect(argv[1], {});
  if (!client.ok()) return std::fprintf(stderr, "%s\n", client.status().ToString().c_str()), 1;
  reds::client::SessionConfig config;
  config.model = argv[2];
  auto session = (*client)->OpenSession(config);
  if (!session.ok()) return std::fprintf(stderr, "%s\n", session.status().ToString().c_str()), 1;
  const int size = (*session)->info().frame_size;
  std::vector<unsigned char> pixels(size * size * 3, 128);  // your camera image here
  std::vector<reds::client::ImageView> frames;
  for (const auto& camera : (*session)->info().cameras) {
    frames.push_back({pixels.data(), size, size, 0, reds::client::PixelFormat::kRGB, camera});
  }
  for (int t = 0; t < 20; ++t) {
    auto reply = (*session)->Step(frames);
    if (!reply.ok()) return std::fprintf(stderr, "%s\n", reply.status().ToString().c_str()), 1;
    std::printf("step %lld reward %.3f subtask %d\n", static_cast<long long>(reply->step),
                reply->reward, reply->subtask);
  }
  return (*session)->Close().ok() ? 0 : 1;
}
