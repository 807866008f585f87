// Headless rendering of a MuJoCo scene with Mesa through EGL surfaceless
// contexts. One Renderer owns one OpenGL context, one mjrContext and one
// mjvScene. Not thread-safe: use a Renderer from one thread (its context is
// made current on the calling thread at each Render).
#ifndef REDS_SIM_INTERNAL_RENDERER_H_
#define REDS_SIM_INTERNAL_RENDERER_H_

#include <array>
#include <memory>
#include <vector>

#include <mujoco/mujoco.h>

#include "absl/status/statusor.h"
#include "opencv2/core.hpp"

namespace reds {

// Per-render tweaks applied to the abstract scene after mjv_updateScene (the
// model stays untouched, so it can be shared).
struct RenderTweaks {
  std::vector<int> hidden_bodies;         // geoms of these bodies are not drawn
  std::vector<std::pair<int, std::array<float, 4>>> geom_rgba;  // (geom id, rgba)
  float light_scale = 1.0f;               // multiplies every light's diffuse
  std::array<float, 3> light_tint = {1, 1, 1};
  std::array<float, 3> light_dir_offset = {0, 0, 0};
};

class Renderer {
 public:
  // UNAVAILABLE if no EGL display/context can be created; INTERNAL if MuJoCo
  // fails to set up its context. `size` <= the model's offscreen size.
  // `fast`: SimRenderDetail::kFast (sim/sim.h), coarser tessellation.
  static absl::StatusOr<std::unique_ptr<Renderer>> Create(const mjModel* model, int size,
                                                          bool shadows, bool fast);
  ~Renderer();

  // Renders `camera` into a fresh (size x size) CV_8UC3 RGB image.
  absl::StatusOr<cv::Mat> Render(const mjModel* model, mjData* data, const mjvCamera& camera,
                                 const RenderTweaks& tweaks);

 private:
  Renderer() = default;
  // kFast: replaces every large box of the abstract scene by 4 x 4 tiles.
  void TileLargeBoxes();
  void* egl_context_ = nullptr;  // EGLContext
  int size_ = 0;
  bool fast_ = false;
  mjvScene scene_;
  mjvOption option_;
  mjrContext context_;
  bool scene_made_ = false;
  bool context_made_ = false;
  std::vector<unsigned char> buffer_;  // (size * size * 3) bottom-up RGB
};

}  // namespace reds

#endif  // REDS_SIM_INTERNAL_RENDERER_H_
