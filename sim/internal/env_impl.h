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
  mjvCamera front_current;  // the episode's front camera (front_default or its variant draw)
  RenderTweaks tweaks;
  uint64_t seed = 0;
  bool reset_done = false;
  bool render = true;  // set_rendering
  int step = 0;
  int bad_qacc_warnings = 0;

  ~Impl() {
    renderer.reset();
    if (data != nullptr) mj_deleteData(data);
  }
  absl::StatusOr<SimObservation> Observe();
  void DrawVariants(std::mt19937_64& rng);
  // cameras[] from options.cameras and front_current.
  void PlaceCameras();
};

// What a SimSnapshot holds: a full copy of the simulation data and of the
// episode's draws.
struct SimSnapshot::State {
  ModelPtr model;
  std::string task_name;
  mjData* data = nullptr;  // owned
  std::unique_ptr<SimTask> task;
  mjvCamera front_current;
  RenderTweaks tweaks;
  uint64_t seed = 0;
  int step = 0;
  int bad_qacc_warnings = 0;

  State() = default;
  State(const State& other);
  State& operator=(const State&) = delete;
  ~State() {
    if (data != nullptr) mj_deleteData(data);
  }
};

}  // namespace reds

#endif  // REDS_SIM_INTERNAL_ENV_IMPL_H_
