// Environment steps per second of the MuJoCo task suite: physics (10 x 2 ms
// per step) plus the scripted expert plus rendering of the chosen cameras, at
// the reference and the fast render detail (sim/sim.h SimRenderDetail).
// Run: build/tests/sim/sim_benchmark --benchmark_enable_random_interleaving=true
// (docs/BENCHMARKS.md "Rendering": interleaving the rows cancels the drift of
// a shared VM between them). BM_FastFrame: one frame, the fast detail's
// table as its tile mesh or as tile boxes.
#include <memory>
#include <string>
#include <vector>

#include <benchmark/benchmark.h>
#include <mujoco/mujoco.h>

#include "sim/internal/mujoco_util.h"
#include "sim/internal/renderer.h"
#include "sim/internal/scene.h"
#include "sim/sim.h"

namespace reds {
namespace {

// Args: camera set (0 none, 1 front, 2 front+wrist), image size, shadows,
// render detail (0 reference, 1 fast).
void BM_SimStep(benchmark::State& state) {
  SimOptions options;
  const int cameras = static_cast<int>(state.range(0));
  options.cameras = cameras == 0 ? std::vector<std::string>{}
                    : cameras == 1 ? std::vector<std::string>{"front"}
                                   : std::vector<std::string>{"front", "wrist"};
  options.image_size = static_cast<int>(state.range(1));
  options.shadows = state.range(2) != 0;
  options.render_detail = state.range(3) != 0 ? SimRenderDetail::kFast : SimRenderDetail::kReference;
  auto env = SimEnvironment::Create("drawer_open", options);
  if (!env.ok()) {
    state.SkipWithError(env.status().ToString().c_str());
    return;
  }
  uint64_t seed = 0;
  auto obs = (*env)->Reset(seed);
  auto policy = MakeSimPolicy(**env, SimPolicyKind::kExpert, seed);
  for (auto _ : state) {
    if (obs->done) {
      obs = (*env)->Reset(++seed);
      policy = MakeSimPolicy(**env, SimPolicyKind::kExpert, seed);
    }
    obs = (*env)->Step(policy->Act(*obs));
    if (!obs.ok()) {
      state.SkipWithError(obs.status().ToString().c_str());
      return;
    }
    benchmark::DoNotOptimize(obs->frames);
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["steps_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_SimStep)
    ->ArgNames({"cameras", "size", "shadows", "fast"})
    ->Args({0, 64, 1, 0})
    ->Args({1, 64, 1, 0})
    ->Args({1, 64, 1, 1})
    ->Args({1, 64, 0, 0})
    ->Args({1, 64, 0, 1})
    ->Args({2, 64, 1, 0})
    ->Args({2, 64, 1, 1})
    ->Args({2, 64, 0, 1})
    ->Args({1, 224, 1, 0})
    ->Args({2, 224, 1, 0})
    ->Args({2, 224, 1, 1})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

// One front-camera frame of the drawer scene at the fast detail, the table
// drawn as its tile mesh (one draw call) or as 16 tile boxes. Args: size,
// shadows, tile mesh.
void BM_FastFrame(benchmark::State& state) {
  auto model = LoadModelFromXmlString(BuildSceneXml("drawer"));
  if (!model.ok()) {
    state.SkipWithError(model.status().ToString().c_str());
    return;
  }
  std::unique_ptr<mjData, void (*)(mjData*)> data(mj_makeData(model->get()), mj_deleteData);
  mj_forward(model->get(), data.get());
  auto renderer = Renderer::Create(model->get(), static_cast<int>(state.range(0)),
                                   state.range(1) != 0, /*fast=*/true, state.range(2) != 0);
  if (!renderer.ok()) {
    state.SkipWithError(renderer.status().ToString().c_str());
    return;
  }
  const mjvCamera camera = FrontCamera();
  for (auto _ : state) {
    auto frame = (*renderer)->Render(model->get(), data.get(), camera, {});
    if (!frame.ok()) {
      state.SkipWithError(frame.status().ToString().c_str());
      return;
    }
    benchmark::DoNotOptimize(frame->data);
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_FastFrame)
    ->ArgNames({"size", "shadows", "mesh"})
    ->ArgsProduct({{64}, {1, 0}, {1, 0}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

}  // namespace
}  // namespace reds

BENCHMARK_MAIN();
