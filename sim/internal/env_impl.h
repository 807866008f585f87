// The state behind a SimEnvironment (internal: policies read privileged state
// through it). Not thread-safe.
#ifndef REDS_SIM_INTERNAL_ENV_IMPL_H_
#define REDS_SIM_INTERNAL_ENV_IMPL_H_

#include <memory>
#include <random>
#include <vector>

#include <mujoco/mujoco.h>

#include "sim/internal/mujoco_util.h"
#include "sim/internal/renderer.h"
#include "sim/internal/tasks.h"
#include "sim/sim.h"

namespace reds {

class SimEnvironment::Impl {
 public:
  SimOptions options;
  ModelPtr model;                   // shared, immutable
  mjData* data = nullptr;           // owned
  std::unique_ptr<SimTask> task;
  std::unique_ptr<Renderer> renderer;  // null without cameras
  std::vector<mjvCamera> cameras;      // per options.cameras
  mjvCamera front_default;
  RenderTweaks tweaks;
  uint64_t seed = 0;
  bool reset_done = false;
  int step = 0;
  int bad_qacc_warnings = 0;

  ~Impl() {
    renderer.reset();
    if (data != nullptr) mj_deleteData(data);
  }
  absl::StatusOr<SimObservation> Observe();
  void DrawVariants(std::mt19937_64& rng);
};

}  // namespace reds

#endif  // REDS_SIM_INTERNAL_ENV_IMPL_H_
