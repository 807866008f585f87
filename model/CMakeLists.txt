# reds_core: datasets, metrics, relabelling, plots, files — no LibTorch, fast
# to compile; everything else in the project may link it.
add_library(reds_core
  dataset.cc
  options.cc
  artefact.cc
  calibration.cc
  clip_tokenizer.cc
  file_util.cc
  metrics.cc
  names.cc
  plot.cc
  relabel.cc
  runtime.cc
  sampling.cc
  synthetic.cc
)
target_include_directories(reds_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(reds_core PUBLIC
  absl::status absl::statusor absl::strings absl::str_format absl::synchronization
  absl::random_random absl::flat_hash_map
  ${OpenCV_LIBS} glog::glog nlohmann_json::nlohmann_json OpenSSL::Crypto Threads::Threads)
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
  reward_model.cc

  evaluation.cc
)
target_link_libraries(reds_model PUBLIC reds_core PRIVATE ${TORCH_LIBRARIES})
target_compile_options(reds_model PRIVATE ${TORCH_CXX_FLAGS})

# The `reds` command line.
add_executable(reds cli/reds_main.cc)
target_link_libraries(reds PRIVATE reds_model absl::flags absl::flags_parse absl::flags_usage)
