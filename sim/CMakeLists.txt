# reds_sim: the MuJoCo task suite (scenes, tasks, experts, headless rendering)
# and the reds-sim tool. Public header: sim/sim.h.
find_package(mujoco CONFIG REQUIRED)
find_package(OpenGL REQUIRED COMPONENTS EGL)

add_library(reds_sim
  environment.cc
  policy.cc
  internal/mujoco_util.cc
  internal/renderer.cc
  internal/scene.cc
  internal/tasks.cc
)
target_include_directories(reds_sim PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(reds_sim
  PUBLIC reds_core Eigen3::Eigen absl::status absl::statusor ${OpenCV_LIBS}
  PRIVATE mujoco::mujoco OpenGL::EGL absl::strings absl::str_format glog::glog)

add_executable(reds-sim tool/reds_sim_main.cc)
target_link_libraries(reds-sim PRIVATE reds_sim reds_core absl::flags absl::flags_parse
  absl::flags_usage absl::strings absl::str_format absl::time glog::glog ${OpenCV_LIBS})
