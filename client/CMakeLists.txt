# reds_client: the C++ client library. Its public header, reds/client.h
# (client/include/), needs only Abseil; the proto-level lifecycle client
# (client/lifecycle_client.h on client/channel.h) is installed beside it for
# programs that speak gRPC themselves; client/reward_client.h (RewardClient,
# ScoreStream) is for the project's own tools and tests and not installed.
# Installed as a CMake package (find_package(reds_client), target
# reds::client) and a pkg-config file (reds_client.pc).
find_package(gRPC CONFIG REQUIRED)
include(GNUInstallDirs)  # before the first use of CMAKE_INSTALL_INCLUDEDIR below
add_library(reds_client channel.cc session.cc lifecycle_client.cc reward_client.cc)
add_library(reds::client ALIAS reds_client)
set_target_properties(reds_client PROPERTIES POSITION_INDEPENDENT_CODE ON EXPORT_NAME client)
target_include_directories(reds_client PUBLIC
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/reds_client>)
target_link_libraries(reds_client PUBLIC reds_proto gRPC::grpc++ absl::status absl::statusor
  absl::time absl::span absl::strings)

# OpenCV helpers of the proto-level API (cv::Mat -> v1::Frame).
add_library(reds_client_opencv frames_opencv.cc)
target_include_directories(reds_client_opencv SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(reds_client_opencv PUBLIC reds_client ${OpenCV_LIBS})

# reds-client: the command-line client (score / episode / list / health and
# the lifecycle), on the client library and the dataset reader (reds_core,
# no LibTorch).
add_executable(reds-client tools/reds_client_main.cc tools/lifecycle_commands.cc)
target_link_libraries(reds-client PRIVATE reds_client reds_client_opencv reds_core absl::flags
  absl::flags_reflection absl::flags_commandlineflag absl::strings absl::str_format
  absl::time)

# reds-mujoco-demo: a live MuJoCo episode streamed to the server step by step.
if(REDS_BUILD_SIM)
  add_executable(reds-mujoco-demo tools/mujoco_demo_main.cc)
  target_link_libraries(reds-mujoco-demo PRIVATE reds_client reds_sim reds_core absl::flags
    absl::flags_parse absl::strings absl::str_format absl::time ${OpenCV_LIBS})
endif()

# client/control: agents that act on a reward served by reds-server (or the
# suite's dense / sparse reward): the sampling planner, the campaign records
# and tables, and reds-control (docs/CONTROL.md).
if(REDS_BUILD_SIM)
  add_library(reds_control control/reward_source.cc control/planner.cc control/report.cc
    control/media.cc control/rollouts.cc control/sac.cc control/learner.cc)
  target_link_libraries(reds_control PUBLIC reds_client reds_sim reds_core absl::status
    absl::statusor absl::strings absl::str_format nlohmann_json::nlohmann_json ${OpenCV_LIBS}
    PRIVATE ${TORCH_LIBRARIES})
  # The SAC networks (LibTorch) stay inside sac.cc; its header has no torch.
  set_source_files_properties(control/sac.cc PROPERTIES COMPILE_OPTIONS "${TORCH_CXX_FLAGS}")
  add_executable(reds-control control/control_main.cc)
  target_link_libraries(reds-control PRIVATE reds_control absl::flags absl::flags_parse
    absl::flags_usage absl::strings absl::str_format)
endif()

# --- install: cmake --install BUILD --prefix PREFIX ---
include(CMakePackageConfigHelpers)
install(TARGETS reds_client reds_proto EXPORT reds_client_targets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
        LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(FILES include/reds/client.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/reds)
# The proto-level lifecycle client (uploads, jobs, labels) for programs that
# speak gRPC themselves: #include "client/lifecycle_client.h". Scoring goes
# through reds/client.h: one installed stream stack.
install(FILES channel.h lifecycle_client.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/reds_client/client)
install(DIRECTORY ${PROJECT_BINARY_DIR}/proto/gen/reds DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/reds_client
        FILES_MATCHING PATTERN "*.h")
install(EXPORT reds_client_targets NAMESPACE reds:: FILE reds_clientTargets.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/reds_client)
configure_package_config_file(reds_clientConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/reds_clientConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/reds_client)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/reds_clientConfigVersion.cmake
  VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/reds_clientConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/reds_clientConfigVersion.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/reds_client)
file(RELATIVE_PATH REDS_PC_TO_PREFIX "/${CMAKE_INSTALL_LIBDIR}/pkgconfig" "/")
configure_file(reds_client.pc.in ${CMAKE_CURRENT_BINARY_DIR}/reds_client.pc @ONLY)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/reds_client.pc
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
install(TARGETS reds-client RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
add_subdirectory(python)
