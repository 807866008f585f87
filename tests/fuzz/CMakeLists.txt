# libFuzzer targets (scripts/fuzz.sh): built only with clang and
# -DREDS_FUZZ=ON, inside a build whose libraries carry
# -fsanitize=fuzzer-no-link,address,undefined (REDS_SANITIZE).
function(reds_add_fuzzer name)
  cmake_parse_arguments(ARG "" "" "LIBS" ${ARGN})
  add_executable(${name} ${name}.cc)
  target_link_libraries(${name} PRIVATE ${ARG_LIBS})
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  list(APPEND REDS_FUZZERS ${name})
  set(REDS_FUZZERS ${REDS_FUZZERS} PARENT_SCOPE)
endfunction()

reds_add_fuzzer(fuzz_frames LIBS reds_server_frames)
reds_add_fuzzer(fuzz_manifest LIBS reds_core)
reds_add_fuzzer(fuzz_episode LIBS reds_core)
reds_add_fuzzer(fuzz_labels LIBS reds_server_core)
reds_add_fuzzer(fuzz_tokenizer LIBS reds_core)
reds_add_fuzzer(fuzz_tokens LIBS reds_server_core)
# These two need the LibTorch model library compiled with clang as well.
reds_add_fuzzer(fuzz_score_protocol LIBS reds_server reds_client)
reds_add_fuzzer(fuzz_upload LIBS reds_server_engine)
add_custom_target(fuzzers DEPENDS ${REDS_FUZZERS})
