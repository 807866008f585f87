# Tests of client/control (agents on a reward): reward sources against an
# in-process server, the planner, the campaign records; the SAC agent and the
# learner loop.
reds_add_test(control_test SOURCES control_test.cc LIBS reds_control reds_server)
reds_add_test(sac_test SOURCES sac_test.cc LIBS reds_control)

# Candidate scoring through the service against in-process (not a test):
# docs/CONTROL.md, "Speed".
if(REDS_BUILD_BENCHMARKS)
  add_executable(candidate_benchmark ${PROJECT_SOURCE_DIR}/tests/benchmarks/candidate_benchmark.cc)
  target_include_directories(candidate_benchmark PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(candidate_benchmark PRIVATE reds_control reds_server absl::flags
    absl::flags_parse)
  # The agent's loop: env step + renders + Score through gRPC, beside its
  # parts (docs/BENCHMARKS.md, "The agent's loop").
  add_executable(agent_loop_benchmark ${PROJECT_SOURCE_DIR}/tests/benchmarks/agent_loop_benchmark.cc)
  target_include_directories(agent_loop_benchmark PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(agent_loop_benchmark PRIVATE reds_control reds_server absl::flags
    absl::flags_parse)
endif()
