# The server in layers (docs/SERVER.md, "Design"): reds_server_core (no
# model, no gRPC), reds_server_engine (the core on the model library, still
# without gRPC), reds_server_rpc (server/rpc/: everything that knows gRPC)
# and reds_server (RewardServer, wiring them).
find_package(gRPC CONFIG REQUIRED)

# reds_server_core: the framework-free serving core (version registry,
# batcher, sessions, jobs, tokens, metrics, client messages) — no LibTorch,
# no model, no gRPC (checked at the end of this file).
add_library(reds_server_core
  auth.cc
  batcher.cc
  job_manager.cc
  limits.cc
  metrics.cc
  server_metrics.cc
  session_manager.cc
  status_util.cc
  thread_pool.cc
  tls_files.cc
  version_registry.cc
)
target_include_directories(reds_server_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(reds_server_core PUBLIC
  reds_core absl::random_random absl::status absl::statusor absl::strings absl::str_format
  absl::synchronization absl::time glog::glog nlohmann_json::nlohmann_json Threads::Threads
  OpenSSL::Crypto)

# The frame conversion alone (no model library needed), for unit tests.
add_library(reds_server_frames frames.cc)
target_include_directories(reds_server_frames PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(reds_server_frames SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(reds_server_frames PUBLIC reds_core reds_proto absl::status absl::statusor
  absl::strings ${OpenCV_LIBS} nlohmann_json::nlohmann_json)

# reds_server_engine: the core on the model library, without gRPC (it reads
# and writes the API's messages only): scoring and Score streams, episode
# scoring, uploads, datasets, the lifecycle and the tenants' spaces.
add_library(reds_server_engine
  dataset_store.cc
  episode_scoring.cc
  episode_upload.cc
  lifecycle.cc
  model_servable.cc
  score_stream.cc
  scoring.cc
  stream_scorer.cc
  tenants.cc
)
target_include_directories(reds_server_engine PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(reds_server_engine PUBLIC
  reds_server_core reds_server_frames reds_proto reds_model)

# The one conversion of absl::Status into grpc::Status, alone for the core's
# tests.
add_library(reds_server_grpc_status rpc/grpc_status.cc)
target_include_directories(reds_server_grpc_status PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(reds_server_grpc_status PUBLIC reds_server_core gRPC::grpc++)

# reds_server_rpc: everything that knows gRPC (server/rpc/): the services
# and their reactors, the message conversions, the call helpers, the gRPC
# server.
add_library(reds_server_rpc
  rpc/call.cc
  rpc/conversions.cc
  rpc/grpc_server.cc
  rpc/lifecycle_services.cc
  rpc/model_service.cc
  rpc/reward_service.cc
)
target_include_directories(reds_server_rpc PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(reds_server_rpc PUBLIC
  reds_server_engine reds_server_grpc_status reds_proto gRPC::grpc++ gRPC::grpc++_reflection)

# reds_server: RewardServer (reward_server.h) on all of the above.
add_library(reds_server reward_server.cc)
target_include_directories(reds_server PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(reds_server PRIVATE
  CPPHTTPLIB_OPENSSL_SUPPORT CPPHTTPLIB_ZLIB_SUPPORT CPPHTTPLIB_BROTLI_SUPPORT)
target_link_libraries(reds_server PUBLIC reds_server_rpc PRIVATE cpp-httplib)

add_executable(reds-server main.cc)
target_link_libraries(reds-server PRIVATE reds_server absl::flags absl::flags_parse absl::flags_usage)

# The layering, checked when CMake configures: reds_server_core links
# neither gRPC nor the generated API (whose library carries the gRPC
# stubs), directly or through any library it links.
function(reds_linked_closure target out)
  set(seen "")
  set(todo ${target})
  while(todo)
    list(POP_FRONT todo current)
    if(current IN_LIST seen)
      continue()
    endif()
    list(APPEND seen ${current})
    if(NOT TARGET ${current})
      continue()
    endif()
    get_target_property(aliased ${current} ALIASED_TARGET)
    if(aliased)
      list(APPEND todo ${aliased})
    endif()
    set(links "")
    get_target_property(imported ${current} IMPORTED)
    if(NOT imported)
      get_target_property(direct ${current} LINK_LIBRARIES)
      if(direct)
        list(APPEND links ${direct})
      endif()
    endif()
    get_target_property(interface ${current} INTERFACE_LINK_LIBRARIES)
    if(interface)
      list(APPEND links ${interface})
    endif()
    foreach(link ${links})
      # $<LINK_ONLY:x> (a static library's private dependency) is x.
      string(REGEX REPLACE "^\\$<LINK_ONLY:(.*)>$" "\\1" link "${link}")
      if(NOT link MATCHES "^\\$<")
        list(APPEND todo ${link})
      endif()
    endforeach()
  endwhile()
  set(${out} ${seen} PARENT_SCOPE)
endfunction()

reds_linked_closure(reds_server_core reds_server_core_links)
foreach(forbidden gRPC::grpc++ gRPC::grpc gRPC::grpc++_reflection reds_proto)
  if(forbidden IN_LIST reds_server_core_links)
    message(FATAL_ERROR "reds_server_core links ${forbidden}: the core must stay gRPC-free "
                        "(gRPC belongs in server/rpc/, reds_server_rpc)")
  endif()
endforeach()
