# cmake -DSERVER_DIR=<repo>/server -P layering_check.cmake: fails when a file
# of server/ outside server/rpc/ includes a gRPC header (grpcpp/..., the
# generated *.grpc.pb.h) or when a file other than reward_server.cc (the
# wiring) includes a header of server/rpc/. The CMake configure checks the
# same for reds_server_core's link libraries (server/CMakeLists.txt).
file(GLOB sources "${SERVER_DIR}/*.h" "${SERVER_DIR}/*.cc")
set(problems "")
foreach(source ${sources})
  get_filename_component(name ${source} NAME)
  file(STRINGS ${source} includes REGEX "^#include ")
  foreach(line ${includes})
    if(line MATCHES "\"grpcpp/|grpc\\.pb\\.h\"|<grpcpp/")
      list(APPEND problems "server/${name}: ${line} (gRPC belongs in server/rpc/)")
    endif()
    if(line MATCHES "\"server/rpc/" AND NOT name STREQUAL "reward_server.cc")
      list(APPEND problems "server/${name}: ${line} (only reward_server.cc wires server/rpc/)")
    endif()
  endforeach()
endforeach()
list(LENGTH sources count)
if(count EQUAL 0)
  message(FATAL_ERROR "no sources under ${SERVER_DIR}")
endif()
if(problems)
  string(REPLACE ";" "\n  " text "${problems}")
  message(FATAL_ERROR "server/ layering broken:\n  ${text}")
endif()
message(STATUS "server/ layering: ${count} files outside server/rpc/ include no gRPC")
