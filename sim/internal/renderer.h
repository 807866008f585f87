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
  // `tile_meshes` (kFast only): each large box of the model is drawn as one
  // mesh carrying its tiles' faces, one draw call instead of 16; false draws
  // the 16 tile boxes (the form the mesh must reproduce; tests compare them).
  static absl::StatusOr<std::unique_ptr<Renderer>> Create(const mjModel* model, int size,
                                                          bool shadows, bool fast,
                                                          bool tile_meshes = true);
  ~Renderer();

  // Model geoms drawn as a tile mesh (kFast with tile_meshes; 0 otherwise).
  int tile_mesh_geoms() const;

  // Renders `camera` into a fresh (size x size) CV_8UC3 RGB image.
  absl::StatusOr<cv::Mat> Render(const mjModel* model, mjData* data, const mjvCamera& camera,
                                 const RenderTweaks& tweaks);

 private:
  Renderer() = default;
  // kFast: replaces every large box of the abstract scene by its tile mesh
  // (tile_meshes_) or by 4 x 4 tile boxes.
  void TileLargeBoxes();

  // The tile meshes appended to the model's meshes for mjr_makeContext only
  // (the model itself stays untouched): their arrays, laid out as mjModel's.
  struct TileMeshes {
    std::vector<int> geom_mesh;  // per model geom: its tile mesh's id, or -1
    std::vector<int> vertadr, vertnum, texcoordadr, faceadr, facenum, graphadr;
    std::vector<float> vert, normal;
    std::vector<int> face;
  };
  // Appends the tile mesh of a box of half-sizes `size` (tiled along axes a
  // and b) to `meshes`; returns its mesh id.
  static int AppendTileMesh(const float size[3], int a, int b, TileMeshes* meshes);
  TileMeshes tile_meshes_;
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
