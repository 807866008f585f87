// SimEnvironment: model cache, reset/step, observations and visual variants.
#include <algorithm>
#include <cmath>
#include <map>
#include <mutex>
#include <set>

#include <glog/logging.h>

#include <Eigen/Core>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "model/status_macros.h"
#include "sim/internal/env_impl.h"
#include "sim/internal/scene.h"
#include "sim/sim.h"

namespace reds {
namespace {

// Workspace box of the TCP (world frame, metres).
constexpr double kWorkspaceLo[3] = {-0.4, -0.3, scene::kMinTcpZ};
constexpr double kWorkspaceHi[3] = {0.4, 0.42, 0.35};

// Built-in scene models, compiled once per object and shared by all
// environments (mjModel is immutable after compilation).
absl::StatusOr<ModelPtr> BuiltinModel(const std::string& object) {
  static std::mutex mu;
  static auto* cache = new std::map<std::string, ModelPtr>();
  std::lock_guard<std::mutex> lock(mu);
  auto it = cache->find(object);
  if (it != cache->end()) return it->second;
  std::string xml = BuildSceneXml(object);
  if (xml.empty()) return absl::InternalError(absl::StrCat("no scene for object ", object));
  ASSIGN_OR_RETURN(ModelPtr model, LoadModelFromXmlString(xml));
  (*cache)[object] = model;
  return model;
}

uint64_t Mix(uint64_t x) {  // splitmix64 finaliser
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

uint64_t HashName(const std::string& name) {
  uint64_t h = 1469598103934665603ull;  // FNV-1a
  for (char c : name) h = (h ^ static_cast<unsigned char>(c)) * 1099511628211ull;
  return h;
}

}  // namespace

absl::Status ValidateSimOptions(const SimOptions& options) {
  std::set<std::string> seen;
  for (const std::string& camera : options.cameras) {
    if (camera != "front" && camera != "wrist") {
      return absl::InvalidArgumentError(
          absl::StrCat("unknown camera '", camera, "' (known: front, wrist)"));
    }
    if (!seen.insert(camera).second) {
      return absl::InvalidArgumentError(absl::StrCat("camera '", camera, "' listed twice"));
    }
  }
  if (options.image_size < 16 || options.image_size > kSimMaxImageSize) {
    return absl::InvalidArgumentError(absl::StrCat("image_size must be in [16, ",
                                                   kSimMaxImageSize, "], got ",
                                                   options.image_size));
  }
  if (options.max_steps < 1 || options.max_steps > 100000) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_steps must be in [1, 100000], got ", options.max_steps));
  }
  if (options.action_repeat < 1 || options.action_repeat > 100) {
    return absl::InvalidArgumentError(
        absl::StrCat("action_repeat must be in [1, 100], got ", options.action_repeat));
  }
  return absl::OkStatus();
}

absl::StatusOr<SimRenderDetail> ParseSimRenderDetail(const std::string& name) {
  if (name == "reference") return SimRenderDetail::kReference;
  if (name == "fast") return SimRenderDetail::kFast;
  return absl::InvalidArgumentError(
      absl::StrCat("unknown render detail '", name, "' (known: reference, fast)"));
}

const char* SimRenderDetailName(SimRenderDetail detail) {
  return detail == SimRenderDetail::kFast ? "fast" : "reference";
}

const std::vector<SimTaskInfo>& ListSimTasks() { return AllTaskInfos(); }

absl::StatusOr<SimTaskInfo> FindSimTask(const std::string& name) {
  for (const SimTaskInfo& info : AllTaskInfos()) {
    if (info.name == name) return info;
  }
  ASSIGN_OR_RETURN(auto task, MakeSimTask(name));  // NOT_FOUND with the list
  return task->info();
}

absl::StatusOr<std::string> SimSceneXml(const std::string& task) {
  ASSIGN_OR_RETURN(SimTaskInfo info, FindSimTask(task));
  return BuildSceneXml(info.object);
}

SimEnvironment::SimEnvironment(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
SimEnvironment::~SimEnvironment() = default;

absl::StatusOr<std::unique_ptr<SimEnvironment>> SimEnvironment::Create(
    const std::string& task_name, const SimOptions& options) {
  InstallMujocoHandlers();
  auto impl = std::make_unique<Impl>();
  ASSIGN_OR_RETURN(impl->task, MakeSimTask(task_name));
  RETURN_IF_ERROR(ValidateSimOptions(options));
  impl->options = options;
  if (options.scene_file.empty()) {
    ASSIGN_OR_RETURN(impl->model, BuiltinModel(impl->task->info().object));
  } else {
    ASSIGN_OR_RETURN(impl->model, LoadModelFromFile(options.scene_file));
  }
  {
    absl::Status bound = impl->task->Bind(impl->model.get());
    if (!bound.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat("scene does not fit task ", task_name, ": ", bound.message()));
    }
  }
  TakeMujocoMessage();
  impl->data = mj_makeData(impl->model.get());
  if (impl->data == nullptr) {
    return absl::ResourceExhaustedError(
        absl::StrCat("MuJoCo cannot allocate mjData: ", TakeMujocoMessage()));
  }
  impl->front_default = FrontCamera();
  impl->front_current = impl->front_default;
  for (const std::string& name : options.cameras) {
    if (name == "front") {
      impl->cameras.push_back(impl->front_default);
    } else {
      mjvCamera cam;
      mjv_defaultCamera(&cam);
      cam.type = mjCAMERA_FIXED;
      cam.fixedcamid = impl->task->common().wrist_camera;
      impl->cameras.push_back(cam);
    }
  }
  if (!options.cameras.empty()) {
    ASSIGN_OR_RETURN(impl->renderer, Renderer::Create(impl->model.get(), options.image_size,
                                                      options.shadows,
                                                      options.render_detail == SimRenderDetail::kFast));
  }
  return std::unique_ptr<SimEnvironment>(new SimEnvironment(std::move(impl)));
}

const SimTaskInfo& SimEnvironment::task() const { return impl_->task->info(); }
const SimOptions& SimEnvironment::options() const { return impl_->options; }
uint64_t SimEnvironment::seed() const { return impl_->seed; }
int SimEnvironment::step_count() const { return impl_->step; }
void SimEnvironment::set_rendering(bool on) { impl_->render = on; }
bool SimEnvironment::rendering() const { return impl_->render && impl_->renderer != nullptr; }
const mjModel* SimEnvironment::model() const { return impl_->model.get(); }
const mjData* SimEnvironment::data() const { return impl_->data; }

void SimEnvironment::Impl::PlaceCameras() {
  for (size_t i = 0; i < cameras.size(); ++i) {
    if (options.cameras[i] == "front") cameras[i] = front_current;
  }
}

void SimEnvironment::Impl::DrawVariants(std::mt19937_64& rng) {
  // Every draw happens whether or not the variant is on, so that turning one
  // variant on does not change the others.
  const SimVariants& v = options.variants;
  const CommonIds& ids = task->common();
  tweaks = RenderTweaks();
  // Lighting.
  float scale = static_cast<float>(Uniform(rng, 0.55, 1.35));
  std::array<float, 3> tint;
  for (float& t : tint) t = static_cast<float>(Uniform(rng, 0.8, 1.0));
  std::array<float, 3> dir = {static_cast<float>(Uniform(rng, -0.4, 0.4)),
                              static_cast<float>(Uniform(rng, -0.3, 0.3)), 0.0f};
  if (v.lighting) {
    tweaks.light_scale = scale;
    tweaks.light_tint = tint;
    tweaks.light_dir_offset = dir;
  }
  // Table and floor colours.
  std::array<float, 4> table = {static_cast<float>(Uniform(rng, 0.25, 0.95)),
                                static_cast<float>(Uniform(rng, 0.25, 0.95)),
                                static_cast<float>(Uniform(rng, 0.25, 0.95)), 1.0f};
  float grey = static_cast<float>(Uniform(rng, 0.15, 0.6));
  if (v.table_colour) {
    tweaks.geom_rgba.push_back({ids.table_geom, table});
    tweaks.geom_rgba.push_back({ids.floor_geom, {grey, grey, grey * 1.05f, 1.0f}});
  }
  // Front camera pose.
  mjvCamera front = front_default;
  front.lookat[0] += Uniform(rng, -0.03, 0.03);
  front.lookat[1] += Uniform(rng, -0.03, 0.03);
  front.lookat[2] += Uniform(rng, -0.02, 0.02);
  front.azimuth += Uniform(rng, -6, 6);
  front.elevation += Uniform(rng, -5, 5);
  front.distance += Uniform(rng, -0.06, 0.06);
  front_current = v.camera_pose ? front : front_default;
  PlaceCameras();
  // Distractors: on the front corners of the table, random colours.
  for (int i = 0; i < 3; ++i) {
    double side = (i % 2 == 0) ? -1.0 : 1.0;
    double x = side * Uniform(rng, 0.2, 0.3);
    double y = Uniform(rng, -0.2, 0.05);
    std::array<float, 4> rgba = {static_cast<float>(Uniform(rng, 0.1, 1.0)),
                                 static_cast<float>(Uniform(rng, 0.1, 1.0)),
                                 static_cast<float>(Uniform(rng, 0.1, 1.0)), 1.0f};
    double* p = data->mocap_pos + 3 * ids.distractor_mocap[i];
    if (v.distractors) {
      p[0] = x, p[1] = y, p[2] = 0.0;
      tweaks.geom_rgba.push_back({ids.distractor_geom[i], rgba});
    } else {
      p[0] = 0.0, p[1] = 0.0, p[2] = -1.0;
      tweaks.hidden_bodies.push_back(ids.distractor_body[i]);
    }
  }
}

absl::StatusOr<SimObservation> SimEnvironment::Reset(uint64_t seed) {
  Impl& s = *impl_;
  const mjModel* m = s.model.get();
  mjData* d = s.data;
  const CommonIds& ids = s.task->common();
  const uint64_t base = Mix(seed ^ Mix(HashName(s.task->info().name)));
  std::mt19937_64 rng(base);
  std::mt19937_64 variant_rng(Mix(base + 1));
  TakeMujocoMessage();
  mj_resetData(m, d);
  // Gripper start: above the front of the table, fingers open.
  const double start[3] = {Uniform(rng, -0.06, 0.06), Uniform(rng, -0.16, -0.1),
                           Uniform(rng, 0.2, 0.24)};
  for (int k = 0; k < 3; ++k) {
    d->qpos[ids.hand_qpos[k]] = start[k];
    d->ctrl[ids.hand_act[k]] = start[k];
  }
  // Gravity compensation of the hand (the servos then hold it without sag).
  d->qfrc_applied[ids.hand_dof[2]] = m->body_subtreemass[ids.hand_body] * -m->opt.gravity[2];
  for (int i = 0; i < 2; ++i) {
    d->qpos[ids.finger_qpos[i]] = scene::kFingerOpen;
    d->ctrl[ids.finger_act[i]] = scene::kFingerOpen;
  }
  s.task->Reset(rng, m, d);
  s.DrawVariants(variant_rng);
  mj_forward(m, d);
  std::string message = TakeMujocoMessage();
  if (!message.empty()) return absl::InternalError(message);
  s.seed = seed;
  s.step = 0;
  s.reset_done = true;
  s.bad_qacc_warnings = d->warning[mjWARN_BADQACC].number;
  return s.Observe();
}

absl::StatusOr<SimObservation> SimEnvironment::Step(const std::array<double, 4>& action) {
  Impl& s = *impl_;
  if (!s.reset_done) return absl::FailedPreconditionError("Step before Reset");
  if (s.step >= s.options.max_steps) {
    return absl::FailedPreconditionError(
        absl::StrCat("the episode is done (", s.options.max_steps, " steps); call Reset"));
  }
  for (double a : action) {
    if (!std::isfinite(a)) return absl::InvalidArgumentError("action has a non-finite entry");
  }
  const mjModel* m = s.model.get();
  mjData* d = s.data;
  const CommonIds& ids = s.task->common();
  // The servo set-points move by the action; they stay within kMaxLead of
  // the actual TCP so that a blocked hand does not wind up.
  constexpr double kMaxLead = 0.03;
  const Eigen::Vector3d tcp = Tcp(ids, d);
  double start[3], goal[3];
  for (int k = 0; k < 3; ++k) {
    start[k] = d->ctrl[ids.hand_act[k]];
    goal[k] = start[k] + std::clamp(action[k], -1.0, 1.0) * kSimMaxStep;
    goal[k] = std::clamp(goal[k], tcp[k] - kMaxLead, tcp[k] + kMaxLead);
    goal[k] = std::clamp(goal[k], kWorkspaceLo[k], kWorkspaceHi[k]);
  }
  const double grip = std::clamp(action[3], -1.0, 1.0);
  const double opening = 0.5 * scene::kFingerOpen * (1.0 - grip);
  // Finger set-points move at most kFingerRate per physics step (0.4 m/s):
  // fast fingers would tunnel through thin handles.
  constexpr double kFingerRate = 0.0008;
  TakeMujocoMessage();
  const int repeat = s.options.action_repeat;
  for (int i = 1; i <= repeat; ++i) {
    const double f = static_cast<double>(i) / repeat;
    for (int k = 0; k < 3; ++k) d->ctrl[ids.hand_act[k]] = start[k] + (goal[k] - start[k]) * f;
    for (int a : ids.finger_act) {
      d->ctrl[a] += std::clamp(opening - d->ctrl[a], -kFingerRate, kFingerRate);
    }
    mj_step(m, d);
  }
  ++s.step;
  std::string message = TakeMujocoMessage();
  if (d->warning[mjWARN_BADQACC].number != s.bad_qacc_warnings) {
    s.bad_qacc_warnings = d->warning[mjWARN_BADQACC].number;
    s.reset_done = false;
    return absl::InternalError(
        absl::StrCat("the simulation became unstable at step ", s.step,
                     message.empty() ? "" : absl::StrCat(": ", message), "; call Reset"));
  }
  if (!message.empty()) return absl::InternalError(message);
  return s.Observe();
}

// ---------------------------------------------------------------------------
// Snapshots.

SimSnapshot::State::State(const State& other)
    : model(other.model),
      task_name(other.task_name),
      task(other.task->Clone()),
      front_current(other.front_current),
      tweaks(other.tweaks),
      seed(other.seed),
      step(other.step),
      bad_qacc_warnings(other.bad_qacc_warnings) {
  data = mj_makeData(model.get());
  CHECK(data != nullptr) << "MuJoCo cannot allocate mjData for a snapshot copy";
  mj_copyData(data, model.get(), other.data);
}

SimSnapshot::SimSnapshot() = default;
SimSnapshot::~SimSnapshot() = default;
SimSnapshot::SimSnapshot(const SimSnapshot& other)
    : state_(other.state_ ? std::make_unique<State>(*other.state_) : nullptr) {}
SimSnapshot& SimSnapshot::operator=(const SimSnapshot& other) {
  if (this != &other) state_ = other.state_ ? std::make_unique<State>(*other.state_) : nullptr;
  return *this;
}
SimSnapshot::SimSnapshot(SimSnapshot&& other) noexcept = default;
SimSnapshot& SimSnapshot::operator=(SimSnapshot&& other) noexcept = default;
int SimSnapshot::step() const { return state_ ? state_->step : -1; }
uint64_t SimSnapshot::seed() const { return state_ ? state_->seed : 0; }

absl::StatusOr<SimSnapshot> SimEnvironment::Snapshot() const {
  const Impl& s = *impl_;
  if (!s.reset_done) return absl::FailedPreconditionError("Snapshot before Reset");
  auto state = std::make_unique<SimSnapshot::State>();
  state->model = s.model;
  state->task_name = s.task->info().name;
  state->data = mj_makeData(s.model.get());
  if (state->data == nullptr) {
    return absl::ResourceExhaustedError(
        absl::StrCat("MuJoCo cannot allocate mjData: ", TakeMujocoMessage()));
  }
  mj_copyData(state->data, s.model.get(), s.data);
  state->task = s.task->Clone();
  state->front_current = s.front_current;
  state->tweaks = s.tweaks;
  state->seed = s.seed;
  state->step = s.step;
  state->bad_qacc_warnings = s.bad_qacc_warnings;
  SimSnapshot snapshot;
  snapshot.state_ = std::move(state);
  return snapshot;
}

absl::Status SimEnvironment::Restore(const SimSnapshot& snapshot) {
  Impl& s = *impl_;
  if (!snapshot.valid()) return absl::InvalidArgumentError("empty snapshot");
  const SimSnapshot::State& state = *snapshot.state_;
  if (state.task_name != s.task->info().name) {
    return absl::InvalidArgumentError(absl::StrCat("the snapshot is of task ", state.task_name,
                                                   ", this environment runs ",
                                                   s.task->info().name));
  }
  if (state.model != s.model) {
    return absl::InvalidArgumentError(
        "the snapshot was taken with another scene model (another scene file)");
  }
  if (!s.task->CopyFrom(*state.task)) {
    return absl::InternalError("the snapshot's task does not match this environment's");
  }
  mj_copyData(s.data, s.model.get(), state.data);
  s.front_current = state.front_current;
  s.PlaceCameras();
  s.tweaks = state.tweaks;
  s.seed = state.seed;
  s.step = state.step;
  s.bad_qacc_warnings = state.bad_qacc_warnings;
  s.reset_done = true;
  return absl::OkStatus();
}

absl::StatusOr<SimObservation> SimEnvironment::Observe() {
  if (!impl_->reset_done) return absl::FailedPreconditionError("Observe before Reset");
  return impl_->Observe();
}

absl::StatusOr<SimObservation> SimEnvironment::Impl::Observe() {
  const mjModel* m = model.get();
  SimObservation obs;
  obs.step = step;
  obs.done = step >= options.max_steps;
  const CommonIds& ids = task->common();
  Eigen::Vector3d tcp = Tcp(ids, data);
  obs.state = {tcp.x(), tcp.y(), tcp.z(), FingerOpening(ids, data)};
  task->State(m, data, &obs.state);
  obs.completed = task->Completed(m, data);
  obs.subtask = std::min(obs.completed, task->info().num_subtasks() - 1);
  obs.success = obs.completed >= task->num_predicates();
  obs.dense_reward = task->DenseReward(m, data);
  if (!render) return obs;
  obs.frames.reserve(cameras.size());
  for (const mjvCamera& camera : cameras) {
    ASSIGN_OR_RETURN(cv::Mat frame, renderer->Render(m, data, camera, tweaks));
    obs.frames.push_back(std::move(frame));
  }
  return obs;
}

}  // namespace reds
