// The renderer's fast detail draws each large box (the table) as one mesh
// carrying its tiles' faces instead of 16 tile boxes: the frames must stay
// those of the tiles (the form docs/RESULTS.md measured a model on).
#include <memory>
#include <string>

#include <gtest/gtest.h>
#include <mujoco/mujoco.h>

#include "opencv2/core.hpp"
#include "sim/internal/mujoco_util.h"
#include "sim/internal/renderer.h"
#include "sim/internal/scene.h"

namespace reds {
namespace {

struct DataDeleter {
  void operator()(mjData* d) const { mj_deleteData(d); }
};

// The suite's front camera moved to another view of the table.
mjvCamera Camera(double azimuth, double elevation, double distance) {
  mjvCamera cam = FrontCamera();
  cam.distance = distance;
  cam.azimuth = azimuth;
  cam.elevation = elevation;
  return cam;
}

double MeanAbsoluteDifference(const cv::Mat& a, const cv::Mat& b) {
  return cv::norm(a, b, cv::NORM_L1) / (a.total() * a.channels());
}

TEST(SimRendererTest, TileMeshesDrawTheTilesFrames) {
  for (const std::string object : {"drawer", "cube", "peg"}) {
    auto model = LoadModelFromXmlString(BuildSceneXml(object));
    ASSERT_TRUE(model.ok()) << model.status();
    std::unique_ptr<mjData, DataDeleter> data(mj_makeData(model->get()));
    mj_forward(model->get(), data.get());
    for (const bool shadows : {true, false}) {
      for (const int size : {64, 128}) {
        auto meshes = Renderer::Create(model->get(), size, shadows, /*fast=*/true);
        auto tiles = Renderer::Create(model->get(), size, shadows, /*fast=*/true,
                                      /*tile_meshes=*/false);
        ASSERT_TRUE(meshes.ok() && tiles.ok()) << meshes.status() << tiles.status();
        // The table, and only it, is drawn as a mesh by the one and not the other.
        ASSERT_EQ((*meshes)->tile_mesh_geoms(), 1) << object;
        ASSERT_EQ((*tiles)->tile_mesh_geoms(), 0) << object;
        // The suite's front view, a view from low on the table's side (its
        // side faces) and one from below (its bottom face).
        for (const mjvCamera& camera :
             {Camera(90, -38, 0.72), Camera(20, -8, 1.1), Camera(135, 25, 1.4)}) {
          auto a = (*meshes)->Render(model->get(), data.get(), camera, {});
          auto b = (*tiles)->Render(model->get(), data.get(), camera, {});
          ASSERT_TRUE(a.ok() && b.ok()) << a.status() << b.status();
          // The same pixels but for a few where the tile boxes leave a crack
          // between two tiles (their side faces show through; the mesh has
          // none): measured 0-5 pixels of a 64 or 128 px frame.
          cv::Mat differs;
          cv::compare(*a, *b, differs, cv::CMP_NE);
          const int pixels = cv::countNonZero(differs.reshape(1));
          EXPECT_LE(pixels, 3 * 12) << object << " size " << size << " shadows " << shadows
                                    << " azimuth " << camera.azimuth;
          EXPECT_LT(MeanAbsoluteDifference(*a, *b), 0.1)
              << object << " size " << size << " shadows " << shadows << " azimuth "
              << camera.azimuth;
        }
      }
    }
  }
}

// The comparison above can fail: the table is drawn (as its mesh), so
// recolouring it moves the frames far.
TEST(SimRendererTest, TheTableIsInTheFrames) {
  auto model = LoadModelFromXmlString(BuildSceneXml("cube"));
  ASSERT_TRUE(model.ok()) << model.status();
  std::unique_ptr<mjData, DataDeleter> data(mj_makeData(model->get()));
  mj_forward(model->get(), data.get());
  auto renderer = Renderer::Create(model->get(), 64, /*shadows=*/true, /*fast=*/true);
  ASSERT_TRUE(renderer.ok()) << renderer.status();
  const int table = mj_name2id(model->get(), mjOBJ_GEOM, "table");
  ASSERT_GE(table, 0);
  RenderTweaks red;
  red.geom_rgba = {{table, {1.0f, 0.0f, 0.0f, 1.0f}}};
  auto plain = (*renderer)->Render(model->get(), data.get(), Camera(90, -38, 0.72), {});
  auto recoloured = (*renderer)->Render(model->get(), data.get(), Camera(90, -38, 0.72), red);
  ASSERT_TRUE(plain.ok() && recoloured.ok());
  EXPECT_GT(MeanAbsoluteDifference(*plain, *recoloured), 10.0);
}

}  // namespace
}  // namespace reds
