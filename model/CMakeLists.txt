# reds_core: datasets, manifests, reward metrics, the cursor, calibration rules,
# plots, files — no LibTorch, fast to compile; everything else in the project
# may link it.
add_library(reds_core
  dataset.cc
  options.cc
  artefact.cc
  manifest.cc
  calibration.cc
  clip_tokenizer.cc
  confidence.cc
  file_util.cc
  reward_metrics.cc
  names.cc
  plot.cc
  cursor.cc
  runtime.cc
  sampling.cc
  synthetic.cc
)
target_include_directories(reds_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(reds_core PUBLIC
  absl::status absl::statusor absl::strings absl::str_format absl::synchronization
  absl::random_random absl::flat_hash_map absl::inlined_vector
  ${OpenCV_LIBS} glog::glog nlohmann_json::nlohmann_json OpenSSL::Crypto Threads::Threads
  Eigen3::Eigen)
target_include_directories(reds_core SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
# CLIP's tokenizer: Unicode categories and case (ICU), gzip merges files (zlib).
find_package(ICU REQUIRED COMPONENTS uc)
find_package(ZLIB REQUIRED)
target_link_libraries(reds_core PRIVATE ICU::uc ZLIB::ZLIB)

# reds_model: the REDS networks, losses, training and inference (LibTorch).
# Public headers do not include torch; torch stays in these .cc files.
add_library(reds_model
  networks.cc
  losses.cc
  trainer.cc
  training_data.cc
  window_batch.cc
  model_calibration.cc
  checkpoint.cc
  reward_model.cc
  fast_forward.cc
  forward_team.cc
  fast_kernels.cc
  fast_kernels_avx2.cc
  evaluation.cc
  relabel.cc
  feature_cache.cc
)
# The packed inference kernels, one file per instruction set; called only
# after a runtime CPU check (FastForwardIsa), so the rest of the library stays
# portable.
set_source_files_properties(fast_kernels.cc PROPERTIES COMPILE_OPTIONS
  "-mavx512f;-O3;-Wno-maybe-uninitialized")  # GCC 12 false positives in avx512fintrin.h
set_source_files_properties(fast_kernels_avx2.cc PROPERTIES COMPILE_OPTIONS "-mavx2;-mfma;-O3")
# LibTorch's intra-op pool is OpenMP (libgomp): the packed forward's
# at::parallel_for is compiled against it (without -fopenmp it runs serially).
# TSan builds compile them serial: libgomp is not instrumented, so TSan
# cannot see the barrier that ends a parallel region and would report its
# workers' reads of the caller's stack (docs/RELIABILITY.md, "Sanitizers").
find_package(OpenMP REQUIRED COMPONENTS CXX)
if(REDS_SANITIZE MATCHES "thread")
  target_link_libraries(reds_model PUBLIC reds_core PRIVATE ${TORCH_LIBRARIES} ${OpenMP_CXX_LIBRARIES})
else()
  set_source_files_properties(fast_forward.cc PROPERTIES COMPILE_OPTIONS "${OpenMP_CXX_FLAGS}")
  target_link_libraries(reds_model PUBLIC reds_core PRIVATE ${TORCH_LIBRARIES} OpenMP::OpenMP_CXX)
endif()
target_compile_options(reds_model PRIVATE ${TORCH_CXX_FLAGS})

# The `reds` command line.
add_executable(reds cli/reds_main.cc)
target_link_libraries(reds PRIVATE reds_model absl::flags absl::flags_parse absl::flags_usage)
