# reds_client: a thin C++ client of the reward server (channel, deadlines,
# unary calls, a blocking Score stream wrapper).
find_package(gRPC CONFIG REQUIRED)
add_library(reds_client reward_client.cc lifecycle_client.cc)
target_include_directories(reds_client PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(reds_client SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(reds_client PUBLIC reds_proto gRPC::grpc++ absl::status absl::statusor
  absl::time ${OpenCV_LIBS})

# reds-client: the command-line client (score / episode / list), on the
# client library and the dataset reader (reds_core, no LibTorch).
add_executable(reds-client tools/reds_client_main.cc tools/lifecycle_commands.cc)
target_link_libraries(reds-client PRIVATE reds_client reds_core absl::flags
  absl::flags_reflection absl::flags_commandlineflag absl::strings absl::str_format
  absl::time)
