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

// glBindTexture / glTexParameteri, looked up through EGL: the library links EGL
// only (no libGL).
using BindTextureFn = void (*)(unsigned target, unsigned texture);
using TexParameteriFn = void (*)(unsigned target, unsigned name, int value);
constexpr unsigned kGlTextureCubeMap = 0x8513;
constexpr unsigned kGlTextureMinFilter = 0x2801;
constexpr int kGlLinear = 0x2601;

// kFast: a box is tiled when two of its half-sizes are at least this (metres).
constexpr float kTileHalfSize = 0.2f;
constexpr int kTiles = 4;  // per tiled side: the reference quads per box face

// The axes a box of half-sizes `size` is tiled along (its two longest), or
// false when it is too small to tile.
bool TiledAxes(const float size[3], int* a, int* b) {
  int shortest = 0;
  for (int k = 1; k < 3; ++k) {
    if (size[k] < size[shortest]) shortest = k;
  }
  *a = shortest == 0 ? 1 : 0;
  *b = shortest == 2 ? 1 : 2;
  return size[*a] >= kTileHalfSize && size[*b] >= kTileHalfSize;
}

}  // namespace

int Renderer::AppendTileMesh(const float size[3], int a, int b, TileMeshes* meshes) {
  // The faces the tiles show from outside: each face of the box split into
  // kTiles along every tiled axis in its plane, one normal per face (the
  // vertices of a face are its own), counter-clockwise seen from outside.
  const int id = static_cast<int>(meshes->vertadr.size());
  const int first_vertex = static_cast<int>(meshes->vert.size() / 3);
  meshes->vertadr.push_back(first_vertex);
  meshes->faceadr.push_back(static_cast<int>(meshes->face.size() / 3));
  meshes->texcoordadr.push_back(-1);
  meshes->graphadr.push_back(-1);
  int vertices = 0;
  int triangles = 0;
  for (int k = 0; k < 3; ++k) {
    for (int sign : {1, -1}) {
      // (U, V, normal) right-handed: U x V = sign * e_k.
      const int u = sign > 0 ? (k + 1) % 3 : (k + 2) % 3;
      const int v = sign > 0 ? (k + 2) % 3 : (k + 1) % 3;
      const int nu = (u == a || u == b) ? kTiles : 1;
      const int nv = (v == a || v == b) ? kTiles : 1;
      const int base = vertices;
      for (int i = 0; i <= nu; ++i) {
        for (int j = 0; j <= nv; ++j) {
          float p[3];
          p[k] = sign * size[k];
          // Where a tile's edge lies: the tile centre's offset minus its half-size.
          p[u] = size[u] * (2.0f * i - nu) / nu;
          p[v] = size[v] * (2.0f * j - nv) / nv;
          float n[3] = {0, 0, 0};
          n[k] = static_cast<float>(sign);
          meshes->vert.insert(meshes->vert.end(), p, p + 3);
          meshes->normal.insert(meshes->normal.end(), n, n + 3);
          ++vertices;
        }
      }
      // Each quad split along its (i + 1, j) - (i, j + 1) diagonal, as the
      // tile boxes' faces are drawn: the other diagonal moves the table's
      // interpolated shading by 0.1-0.3 grey levels.
      auto at = [&](int i, int j) { return base + i * (nv + 1) + j; };
      for (int i = 0; i < nu; ++i) {
        for (int j = 0; j < nv; ++j) {
          const int quad[2][3] = {{at(i, j), at(i + 1, j), at(i, j + 1)},
                                  {at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)}};
          for (const auto& t : quad) meshes->face.insert(meshes->face.end(), t, t + 3);
          triangles += 2;
        }
      }
    }
  }
  meshes->vertnum.push_back(vertices);
  meshes->facenum.push_back(triangles);
  return id;
}

absl::StatusOr<std::unique_ptr<Renderer>> Renderer::Create(const mjModel* model, int size,
                                                           bool shadows, bool fast,
                                                           bool tile_meshes) {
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
  // The offscreen buffer only needs the frame: a larger one costs clears and
  // resolves of pixels never read (the frames are bit-identical).
  sized.vis.global.offwidth = size;
  sized.vis.global.offheight = size;
  if (fast) {
    // One quad per box face (TileLargeBoxes keeps the table's lighting grid)
    // and half the slices and stacks of the reference's round geoms.
    sized.vis.quality.numquads = 1;
    sized.vis.quality.numslices = 14;
    sized.vis.quality.numstacks = 8;
  }
  if (fast && tile_meshes) {
    // The model's own meshes first (their ids stay), then one tile mesh per
    // large box geom; `sized` points at the copies, the model is untouched.
    TileMeshes& meshes = renderer->tile_meshes_;
    const int nmesh = model->nmesh;
    meshes.vertadr.assign(model->mesh_vertadr, model->mesh_vertadr + nmesh);
    meshes.vertnum.assign(model->mesh_vertnum, model->mesh_vertnum + nmesh);
    meshes.texcoordadr.assign(model->mesh_texcoordadr, model->mesh_texcoordadr + nmesh);
    meshes.faceadr.assign(model->mesh_faceadr, model->mesh_faceadr + nmesh);
    meshes.facenum.assign(model->mesh_facenum, model->mesh_facenum + nmesh);
    meshes.graphadr.assign(model->mesh_graphadr, model->mesh_graphadr + nmesh);
    meshes.vert.assign(model->mesh_vert, model->mesh_vert + 3 * model->nmeshvert);
    meshes.normal.assign(model->mesh_normal, model->mesh_normal + 3 * model->nmeshvert);
    meshes.face.assign(model->mesh_face, model->mesh_face + 3 * model->nmeshface);
    meshes.geom_mesh.assign(model->ngeom, -1);
    for (int g = 0; g < model->ngeom; ++g) {
      if (model->geom_type[g] != mjGEOM_BOX) continue;
      const float half[3] = {static_cast<float>(model->geom_size[3 * g]),
                             static_cast<float>(model->geom_size[3 * g + 1]),
                             static_cast<float>(model->geom_size[3 * g + 2])};
      int a = 0, b = 0;
      if (TiledAxes(half, &a, &b)) meshes.geom_mesh[g] = AppendTileMesh(half, a, b, &meshes);
    }
    if (static_cast<int>(meshes.vertadr.size()) > nmesh) {
      sized.nmesh = static_cast<int>(meshes.vertadr.size());
      sized.nmeshvert = static_cast<int>(meshes.vert.size() / 3);
      sized.nmeshface = static_cast<int>(meshes.face.size() / 3);
      sized.mesh_vertadr = meshes.vertadr.data();
      sized.mesh_vertnum = meshes.vertnum.data();
      sized.mesh_texcoordadr = meshes.texcoordadr.data();
      sized.mesh_faceadr = meshes.faceadr.data();
      sized.mesh_facenum = meshes.facenum.data();
      sized.mesh_graphadr = meshes.graphadr.data();
      sized.mesh_vert = meshes.vert.data();
      sized.mesh_normal = meshes.normal.data();
      sized.mesh_face = meshes.face.data();
    }
  }
  mjr_makeContext(&sized, &renderer->context_, mjFONTSCALE_50);
  renderer->context_made_ = true;
  std::string message = TakeMujocoMessage();
  if (!message.empty()) return absl::InternalError(message);
  mjr_setBuffer(mjFB_OFFSCREEN, &renderer->context_);
  if (renderer->context_.currentBuffer != mjFB_OFFSCREEN) {
    return absl::InternalError("MuJoCo: the offscreen framebuffer is not available");
  }
  // The skybox is magnified (a 32 px texture over the frame), where a
  // mipmapped minification filter only costs llvmpipe a level-of-detail
  // computation per pixel: plain linear filtering gives bit-identical frames.
  auto bind_texture = reinterpret_cast<BindTextureFn>(eglGetProcAddress("glBindTexture"));
  auto tex_parameteri = reinterpret_cast<TexParameteriFn>(eglGetProcAddress("glTexParameteri"));
  if (bind_texture != nullptr && tex_parameteri != nullptr) {
    for (int t = 0; t < renderer->context_.ntexture; ++t) {
      if (renderer->context_.textureType[t] != mjTEXTURE_SKYBOX) continue;
      bind_texture(kGlTextureCubeMap, renderer->context_.texture[t]);
      tex_parameteri(kGlTextureCubeMap, kGlTextureMinFilter, kGlLinear);
      bind_texture(kGlTextureCubeMap, 0);
    }
  }
  renderer->fast_ = fast;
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
  if (fast_) TileLargeBoxes();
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

int Renderer::tile_mesh_geoms() const {
  return static_cast<int>(std::count_if(tile_meshes_.geom_mesh.begin(), tile_meshes_.geom_mesh.end(),
                                        [](int mesh) { return mesh >= 0; }));
}

void Renderer::TileLargeBoxes() {
  // MuJoCo lights per vertex, so a box face's shading follows its quad grid.
  // Splitting a large box into kTiles x kTiles boxes along its two longest
  // axes puts the vertices of its two large faces where the reference's
  // numquads = 4 grid had them, at one quad per tile face.
  // A box of the model with a tile mesh is drawn as that mesh (one draw
  // call; MuJoCo's mesh display lists are 2 per mesh, the mesh's own first).
  const int count = scene_.ngeom;
  for (int i = 0; i < count; ++i) {
    const mjvGeom g = scene_.geoms[i];
    if (g.type != mjGEOM_BOX) continue;
    int a = 0, b = 0;
    if (!TiledAxes(g.size, &a, &b)) continue;
    if (g.objtype == mjOBJ_GEOM && g.objid >= 0 &&
        g.objid < static_cast<int>(tile_meshes_.geom_mesh.size()) &&
        tile_meshes_.geom_mesh[g.objid] >= 0) {
      scene_.geoms[i].type = mjGEOM_MESH;
      scene_.geoms[i].dataid = 2 * tile_meshes_.geom_mesh[g.objid];
      continue;
    }
    if (scene_.ngeom + kTiles * kTiles - 1 > scene_.maxgeom) return;  // no room: untiled
    for (int u = 0; u < kTiles; ++u) {
      for (int v = 0; v < kTiles; ++v) {
        mjvGeom tile = g;
        tile.size[a] = g.size[a] / kTiles;
        tile.size[b] = g.size[b] / kTiles;
        float offset[3] = {0, 0, 0};  // in the box's frame
        offset[a] = g.size[a] * (2.0f * u + 1.0f - kTiles) / kTiles;
        offset[b] = g.size[b] * (2.0f * v + 1.0f - kTiles) / kTiles;
        for (int k = 0; k < 3; ++k) {
          tile.pos[k] = g.pos[k] + g.mat[3 * k] * offset[0] + g.mat[3 * k + 1] * offset[1] +
                        g.mat[3 * k + 2] * offset[2];
        }
        if (u == 0 && v == 0) {
          scene_.geoms[i] = tile;
        } else {
          scene_.geoms[scene_.ngeom++] = tile;
        }
      }
    }
  }
}

}  // namespace reds
