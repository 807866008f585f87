# Server tests: the framework-free core (fake loader), frame conversion, and
# the whole server over 127.0.0.1 with tiny models.
reds_add_test(server_core_test SOURCES server_core_test.cc LIBS reds_server_core reds_server_grpc_status)
reds_add_test(version_registry_test SOURCES version_registry_test.cc LIBS reds_server_core)
reds_add_test(scoring_test SOURCES scoring_test.cc LIBS reds_server reds_client reds_client_opencv)
reds_add_test(frames_test SOURCES frames_test.cc LIBS reds_server_frames reds_client reds_client_opencv)
reds_add_test(reward_server_test SOURCES reward_server_test.cc
              LIBS reds_server reds_client reds_client_opencv cpp-httplib)
target_compile_definitions(reward_server_test PRIVATE
  CPPHTTPLIB_OPENSSL_SUPPORT CPPHTTPLIB_ZLIB_SUPPORT CPPHTTPLIB_BROTLI_SUPPORT)
# Where decoding and the text encoder run: never on a gRPC callback thread.
reds_add_test(worker_threads_test SOURCES worker_threads_test.cc
              LIBS reds_server reds_client reds_client_opencv)
# The layering of server/ (docs/SERVER.md, "Design"): no file outside
# server/rpc/ includes gRPC, and only RewardServer includes server/rpc/.
add_test(NAME server_layering
         COMMAND ${CMAKE_COMMAND} -DSERVER_DIR=${PROJECT_SOURCE_DIR}/server
                 -P ${CMAKE_CURRENT_SOURCE_DIR}/layering_check.cmake)

# The load generator (not a test): docs/SERVER.md "Benchmark".
if(REDS_BUILD_BENCHMARKS)
  add_executable(server_benchmark ${PROJECT_SOURCE_DIR}/tests/benchmarks/server_benchmark.cc)
  target_include_directories(server_benchmark PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(server_benchmark PRIVATE reds_server reds_client reds_client_opencv
    absl::flags absl::flags_parse)
  # The fair load generator: reds-server in its own process, one client
  # thread for any number of streams, CPU and memory of both (docs/BENCHMARKS.md).
  add_executable(load_generator ${PROJECT_SOURCE_DIR}/tests/benchmarks/load_generator.cc)
  target_include_directories(load_generator PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(load_generator PRIVATE reds_server reds_model reds_client absl::flags absl::flags_parse)
  add_dependencies(load_generator reds-server)
  # Score latency beside a running Train job (docs/BENCHMARKS.md).
  add_executable(train_interference_benchmark
    ${PROJECT_SOURCE_DIR}/tests/benchmarks/train_interference_benchmark.cc)
  target_include_directories(train_interference_benchmark PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(train_interference_benchmark PRIVATE reds_server reds_client reds_client_opencv
    absl::flags absl::flags_parse)
endif()

# The Train RPC's options against the one list of training options.
reds_add_test(train_options_test SOURCES train_options_test.cc LIBS reds_server_rpc)

# The model lifecycle over RPC (upload, Train / Relabel jobs, labels, restart).
reds_add_test(lifecycle_test SOURCES lifecycle_test.cc LIBS reds_server reds_client reds_client_opencv ${TORCH_LIBRARIES})

# Tokens, scopes, TLS and mutual TLS (certificates made with `openssl`).
reds_add_test(security_test SOURCES security_test.cc LIBS reds_server reds_client reds_client_opencv)
# Tenants: isolation, names per tenant, ownership on disk, quotas, metrics.
reds_add_test(tenants_test SOURCES tenants_test.cc
              LIBS reds_server reds_client reds_client_opencv cpp-httplib)

# Hostile input and faults (issue 12): request limits and short statuses, the
# drain rule, a TorchScript model that throws mid-batch.
reds_add_test(robustness_test SOURCES robustness_test.cc
              LIBS reds_server reds_client reds_client_opencv ${TORCH_LIBRARIES})
target_compile_options(robustness_test PRIVATE ${TORCH_CXX_FLAGS})
