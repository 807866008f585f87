# reds_server_core: the framework-free serving core (version registry,
# batcher, sessions, metrics, status conversion) — no LibTorch, no model.
find_package(gRPC CONFIG REQUIRED)

add_library(reds_server_core
  auth.cc
  batcher.cc
  job_manager.cc
  limits.cc
  metrics.cc
  session_manager.cc
  status_util.cc
  thread_pool.cc
  version_registry.cc
)
target_include_directories(reds_server_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(reds_server_core PUBLIC
  reds_core gRPC::grpc++ absl::random_random absl::status absl::statusor absl::strings absl::str_format
  absl::synchronization absl::time glog::glog nlohmann_json::nlohmann_json Threads::Threads)

# The frame conversion alone (no model library needed), for unit tests.
add_library(reds_server_frames frames.cc)
target_include_directories(reds_server_frames PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(reds_server_frames SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(reds_server_frames PUBLIC reds_core reds_proto absl::status absl::statusor
  absl::strings ${OpenCV_LIBS} nlohmann_json::nlohmann_json)

# reds_server: the gRPC services and RewardServer on top of the model library.
add_library(reds_server
  dataset_store.cc
  lifecycle.cc
  lifecycle_services.cc
  model_servable.cc
  reward_server.cc
  scoring.cc
  services.cc
)
target_include_directories(reds_server PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(reds_server PRIVATE
  CPPHTTPLIB_OPENSSL_SUPPORT CPPHTTPLIB_ZLIB_SUPPORT CPPHTTPLIB_BROTLI_SUPPORT)
target_link_libraries(reds_server PUBLIC
  reds_server_core reds_server_frames reds_proto reds_model gRPC::grpc++ gRPC::grpc++_reflection
  PRIVATE cpp-httplib)

add_executable(reds-server main.cc)
target_link_libraries(reds-server PRIVATE reds_server absl::flags absl::flags_parse absl::flags_usage)
