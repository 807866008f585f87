cmake_minimum_required(VERSION 3.18)
project(reds_service LANGUAGES CXX C VERSION 0.1.0)

# REDS-as-a-service: a subtask-aware visual reward model library (model/),
# a MuJoCo task suite (sim/), a gRPC reward server (server/) and clients
# (client/). See README.md.

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(REDS_BUILD_TESTS "Build the GoogleTest suites" ON)
option(REDS_BUILD_BENCHMARKS "Build the benchmark executables" ON)
option(REDS_BUILD_SIM "Build the MuJoCo task suite" ON)
option(REDS_BUILD_SERVER "Build the gRPC server and clients" ON)
option(REDS_FUZZ "Build the libFuzzer targets of tests/fuzz (clang; scripts/fuzz.sh)" OFF)

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
  set(CMAKE_C_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
endif()

add_compile_options(-Wall -Wextra -Wno-unused-parameter)

# Sanitizer builds (scripts/test.sh --sanitize address,undefined | thread):
# every target of the project is compiled and linked with them; the
# libraries from Debian (LibTorch, gRPC, OpenCV, MuJoCo) are not instrumented.
set(REDS_SANITIZE "" CACHE STRING "Comma-separated -fsanitize= list (empty: none)")
if(REDS_SANITIZE)
  add_compile_options(-fsanitize=${REDS_SANITIZE} -fno-omit-frame-pointer -g)
  add_link_options(-fsanitize=${REDS_SANITIZE})
  add_compile_definitions(REDS_SANITIZER_BUILD=1)
endif()

find_package(Torch REQUIRED)
find_package(absl CONFIG REQUIRED)
find_package(OpenCV REQUIRED core imgproc imgcodecs videoio)
find_package(Eigen3 REQUIRED)
find_package(glog CONFIG REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(OpenSSL REQUIRED)
find_package(Threads REQUIRED)

if(REDS_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
endif()
if(REDS_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED)
endif()

# reds_add_test(NAME SOURCES... LIBS ...): one GoogleTest executable whose
# tests are registered with CTest one by one.
function(reds_add_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest GTest::gmock GTest::gtest_main)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  # Each test is labelled with its executable (ctest -L), so that a subset of
  # executables can be built and run alone (scripts/test.sh --short). The
  # properties reach set_tests_properties as a flat list: one value each.
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
                       PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=2" LABELS ${name})
endfunction()

add_subdirectory(model)
if(REDS_BUILD_SIM)
  add_subdirectory(sim)
endif()
if(REDS_BUILD_SERVER)
  add_subdirectory(proto)
  add_subdirectory(server)
  add_subdirectory(client)
endif()
if(REDS_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(REDS_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "REDS_FUZZ needs clang (CXX=clang++): libFuzzer is part of clang")
  endif()
  add_subdirectory(tests/fuzz)
endif()

# TSan builds: Debian's Abseil is not instrumented, so TSan cannot see
# absl::Mutex; every executable gets the annotating entry points of
# tests/sanitizers/tsan_absl_annotations.cc (exported, so that the
# libraries' own calls reach them too).
if(REDS_SANITIZE MATCHES "thread")
  add_library(reds_tsan_absl OBJECT tests/sanitizers/tsan_absl_annotations.cc)
  target_link_libraries(reds_tsan_absl PRIVATE absl::synchronization)
  function(reds_annotate_executables dir)
    get_property(targets DIRECTORY ${dir} PROPERTY BUILDSYSTEM_TARGETS)
    foreach(target IN LISTS targets)
      get_target_property(type ${target} TYPE)
      if(type STREQUAL "EXECUTABLE")
        target_sources(${target} PRIVATE $<TARGET_OBJECTS:reds_tsan_absl>)
        target_link_libraries(${target} PRIVATE ${CMAKE_DL_LIBS})
        target_link_options(${target} PRIVATE -rdynamic)
      endif()
    endforeach()
    get_property(subdirs DIRECTORY ${dir} PROPERTY SUBDIRECTORIES)
    foreach(subdir IN LISTS subdirs)
      reds_annotate_executables(${subdir})
    endforeach()
  endfunction()
  reds_annotate_executables(${PROJECT_SOURCE_DIR})
endif()
