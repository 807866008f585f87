# A robot-side program on the installed client package:
#   cmake -S client/example -B build-example -DCMAKE_PREFIX_PATH=<install prefix>
cmake_minimum_required(VERSION 3.18)
project(reds_client_example CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(reds_client 0.1 REQUIRED)
add_executable(reward_loop main.cc)
target_link_libraries(reward_loop PRIVATE reds::client)
# The lifecycle (uploads, Train / Relabel jobs, rollouts) through the proto-level API.
add_executable(list_jobs jobs.cc)
target_link_libraries(list_jobs PRIVATE reds::client)
