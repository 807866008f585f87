# Tests of the MuJoCo task suite (sim/), and its benchmark executable.
reds_add_test(sim_env_test SOURCES sim_env_test.cc LIBS reds_sim)
reds_add_test(sim_renderer_test SOURCES sim_renderer_test.cc LIBS reds_sim)
reds_add_test(sim_snapshot_test SOURCES sim_snapshot_test.cc LIBS reds_sim)
reds_add_test(sim_policy_test SOURCES sim_policy_test.cc LIBS reds_sim)
reds_add_test(sim_dense_reward_test SOURCES sim_dense_reward_test.cc LIBS reds_sim)
reds_add_test(sim_unseen_failure_test SOURCES sim_unseen_failure_test.cc LIBS reds_sim)
reds_add_test(sim_dataset_test SOURCES sim_dataset_test.cc LIBS reds_sim reds_core)
target_compile_definitions(sim_dataset_test PRIVATE REDS_SIM_TOOL="$<TARGET_FILE:reds-sim>")
add_dependencies(sim_dataset_test reds-sim)

if(REDS_BUILD_BENCHMARKS)
  # Not a test: run it by hand (see docs/SIM.md, "Benchmark").
  add_executable(sim_benchmark ${PROJECT_SOURCE_DIR}/tests/benchmarks/sim_benchmark.cc)
  target_link_libraries(sim_benchmark PRIVATE reds_sim benchmark::benchmark)
endif()
