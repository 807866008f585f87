#include "sim/internal/renderer.h"

#include <EGL/egl.h>
#include <EGL/eglext.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <mutex>

#include <glog/logging.h>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "opencv2/core.hpp"
#include "sim/internal/mujoco_util.h"

namespace reds {
namespace {

struct EglState {
  EGLDisplay display = EGL_NO_DISPLAY;
  EGLConfig config = nullptr;
  bool has_config = false;
  absl::Status status;
};

// The process-wide EGL display (initialised once, never terminated).
const EglState& GetEgl() {
  static EglState* state = [] {
    auto* s = new EglState();
    // Mesa's software rasteriser (llvmpipe) splits every frame over a thread
    // per core by default. The suite's frames are small (64-224 px) and the
    // renderer shares the machine with the reward model, so the threads cost
    // more than they give: rendering on the calling thread alone is faster
    // (docs/BENCHMARKS.md, "Rendering") and leaves the other cores to the
    // model, with bit-identical images. A value the user set is kept. Read
    // once, when the driver loads below.
    setenv("LP_NUM_THREADS", "0", /*overwrite=*/0);
    auto get_platform_display = reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(
        eglGetProcAddress("eglGetPlatformDisplayEXT"));
    if (get_platform_display == nullptr) {
      s->status = absl::UnavailableError("EGL: eglGetPlatformDisplayEXT is missing");
      return s;
    }
    s->display = get_platform_display(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr);
    EGLint major = 0, minor = 0;
    if (s->display == EGL_NO_DISPLAY || !eglInitialize(s->display, &major, &minor)) {
      s->status = absl::UnavailableError(absl::StrFormat(
          "EGL: cannot initialise a surfaceless Mesa display (error 0x%x)", eglGetError()));
      return s;
    }
    const EGLint attributes[] = {EGL_RED_SIZE,   8, EGL_GREEN_SIZE,   8,
                                 EGL_BLUE_SIZE,  8, EGL_ALPHA_SIZE,   8,
                                 EGL_DEPTH_SIZE, 24, EGL_STENCIL_SIZE, 8,
                                 EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_NONE};
    EGLint count = 0;
    if (eglChooseConfig(s->display, attributes, &s->config, 1, &count) && count > 0) {
      s->has_config = true;
    }
    if (!eglBindAPI(EGL_OPENGL_API)) {
      s->status = absl::UnavailableError("EGL: desktop OpenGL is not available");
      return s;
    }
    LOG(INFO) << "EGL " << major << "." << minor << " surfaceless display ready";
    return s;
  }();
  return *state;
}

}  // namespace

absl::StatusOr<std::unique_ptr<Renderer>> Renderer::Create(const mjModel* model, int size,
                                                           bool shadows) {
  InstallMujocoHandlers();
  const EglState& egl = GetEgl();
  if (!egl.status.ok()) return egl.status;
  if (size > model->vis.global.offwidth || size > model->vis.global.offheight) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "image size %d exceeds the scene's offscreen buffer (%dx%d)", size,
        model->vis.global.offwidth, model->vis.global.offheight));
  }
  eglBindAPI(EGL_OPENGL_API);
  EGLContext context = eglCreateContext(egl.display, egl.has_config ? egl.config : EGL_NO_CONFIG_KHR,
                                        EGL_NO_CONTEXT, nullptr);
  if (context == EGL_NO_CONTEXT) {
    return absl::UnavailableError(
        absl::StrFormat("EGL: cannot create an OpenGL context (error 0x%x)", eglGetError()));
  }
  std::unique_ptr<Renderer> renderer(new Renderer());
  renderer->egl_context_ = context;
  renderer->size_ = size;
  if (!eglMakeCurrent(egl.display, EGL_NO_SURFACE, EGL_NO_SURFACE, context)) {
    return absl::UnavailableError(
        absl::StrFormat("EGL: cannot make the context current (error 0x%x)", eglGetError()));
  }
  mjv_defaultScene(&renderer->scene_);
  mjv_defaultOption(&renderer->option_);
  mjr_defaultContext(&renderer->context_);
  TakeMujocoMessage();
  mjv_makeScene(model, &renderer->scene_, 2000);
  renderer->scene_made_ = true;
  // The shadow map only needs to be a few times the image size: a 1024 map
  // for a 64 px image costs 4x the frame time. mjr_makeContext reads the
  // size from the model, which is shared and immutable, so it gets a shallow
  // copy of the struct (same arrays, read only) with another shadowsize.
  mjModel sized = *model;
  sized.vis.quality.shadowsize = std::clamp(4 * size, 256, 1024);
  mjr_makeContext(&sized, &renderer->context_, mjFONTSCALE_50);
  renderer->context_made_ = true;
  std::string message = TakeMujocoMessage();
  if (!message.empty()) return absl::InternalError(message);
  mjr_setBuffer(mjFB_OFFSCREEN, &renderer->context_);
  if (renderer->context_.currentBuffer != mjFB_OFFSCREEN) {
    return absl::InternalError("MuJoCo: the offscreen framebuffer is not available");
  }
  renderer->scene_.flags[mjRND_SHADOW] = shadows ? 1 : 0;
  renderer->scene_.flags[mjRND_SKYBOX] = 1;
  renderer->buffer_.resize(static_cast<size_t>(size) * size * 3);
  return renderer;
}

Renderer::~Renderer() {
  const EglState& egl = GetEgl();
  if (egl_context_ != nullptr) {
    eglMakeCurrent(egl.display, EGL_NO_SURFACE, EGL_NO_SURFACE, egl_context_);
  }
  if (context_made_) mjr_freeContext(&context_);
  if (scene_made_) mjv_freeScene(&scene_);
  if (egl_context_ != nullptr) {
    eglMakeCurrent(egl.display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
    eglDestroyContext(egl.display, egl_context_);
  }
}

absl::StatusOr<cv::Mat> Renderer::Render(const mjModel* model, mjData* data,
                                         const mjvCamera& camera, const RenderTweaks& tweaks) {
  const EglState& egl = GetEgl();
  if (eglGetCurrentContext() != egl_context_ &&
      !eglMakeCurrent(egl.display, EGL_NO_SURFACE, EGL_NO_SURFACE, egl_context_)) {
    return absl::InternalError(absl::StrFormat(
        "EGL: cannot make the context current on this thread (error 0x%x); an environment "
        "with cameras must stay on one thread",
        eglGetError()));
  }
  mjvCamera cam = camera;
  mjv_updateScene(model, data, &option_, nullptr, &cam, mjCAT_ALL, &scene_);
  // Per-render tweaks on the abstract scene.
  if (!tweaks.hidden_bodies.empty()) {
    int kept = 0;
    for (int i = 0; i < scene_.ngeom; ++i) {
      const mjvGeom& g = scene_.geoms[i];
      bool hide = false;
      if (g.objtype == mjOBJ_GEOM && g.objid >= 0 && g.objid < model->ngeom) {
        int body = model->geom_bodyid[g.objid];
        for (int b : tweaks.hidden_bodies) hide |= (b == body);
      }
      if (!hide) scene_.geoms[kept++] = g;
    }
    scene_.ngeom = kept;
  }
  for (const auto& [geom, rgba] : tweaks.geom_rgba) {
    for (int i = 0; i < scene_.ngeom; ++i) {
      mjvGeom& g = scene_.geoms[i];
      if (g.objtype == mjOBJ_GEOM && g.objid == geom) std::memcpy(g.rgba, rgba.data(), sizeof(g.rgba));
    }
  }
  for (int i = 0; i < scene_.nlight; ++i) {
    mjvLight& light = scene_.lights[i];
    for (int k = 0; k < 3; ++k) {
      light.diffuse[k] *= tweaks.light_scale * tweaks.light_tint[k];
      if (!light.headlight) light.dir[k] += tweaks.light_dir_offset[k];
    }
  }
  mjrRect viewport = {0, 0, size_, size_};
  mjr_render(viewport, &scene_, &context_);
  mjr_readPixels(buffer_.data(), nullptr, viewport, &context_);
  std::string message = TakeMujocoMessage();
  if (!message.empty()) return absl::InternalError(message);
  // MuJoCo returns rows bottom-up: flip into a fresh top-down image.
  cv::Mat image(size_, size_, CV_8UC3);
  const size_t row = static_cast<size_t>(size_) * 3;
  for (int y = 0; y < size_; ++y) {
    std::memcpy(image.ptr<unsigned char>(y), buffer_.data() + (size_ - 1 - y) * row, row);
  }
  return image;
}

}  // namespace reds
