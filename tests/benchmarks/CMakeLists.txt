# Benchmark executables (not tests): run by hand, results in docs/BENCHMARKS.md.
# sim_benchmark and server_benchmark are registered next to their tests
# (tests/sim, tests/server).
add_executable(model_benchmark model_benchmark.cc)
target_link_libraries(model_benchmark PRIVATE reds_model ${TORCH_LIBRARIES})
add_executable(train_benchmark train_benchmark.cc)
target_link_libraries(train_benchmark PRIVATE reds_model ${TORCH_LIBRARIES})
add_executable(encoder_benchmark encoder_benchmark.cc)
target_link_libraries(encoder_benchmark PRIVATE reds_model ${TORCH_LIBRARIES})
