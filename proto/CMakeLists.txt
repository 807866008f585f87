# reds_proto: the generated C++ messages and gRPC stubs of proto/reds/v1/*.proto.
# Everything that speaks the API links this one library.
find_package(gRPC CONFIG REQUIRED)

set(REDS_PROTO_FILES ${CMAKE_CURRENT_SOURCE_DIR}/reds/v1/reward.proto)
set(REDS_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${REDS_PROTO_OUT})

set(REDS_PROTO_SRCS)
foreach(proto ${REDS_PROTO_FILES})
  file(RELATIVE_PATH rel ${CMAKE_CURRENT_SOURCE_DIR} ${proto})
  string(REGEX REPLACE "\\.proto$" "" stem ${rel})
  set(outs ${REDS_PROTO_OUT}/${stem}.pb.cc ${REDS_PROTO_OUT}/${stem}.pb.h
           ${REDS_PROTO_OUT}/${stem}.grpc.pb.cc ${REDS_PROTO_OUT}/${stem}.grpc.pb.h)
  add_custom_command(
    OUTPUT ${outs}
    COMMAND protobuf::protoc
      --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
      --cpp_out=${REDS_PROTO_OUT}
      --grpc_out=${REDS_PROTO_OUT}
      --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
      ${rel}
    WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}
    DEPENDS ${proto} protobuf::protoc gRPC::grpc_cpp_plugin
    COMMENT "protoc ${rel}")
  list(APPEND REDS_PROTO_SRCS ${REDS_PROTO_OUT}/${stem}.pb.cc ${REDS_PROTO_OUT}/${stem}.grpc.pb.cc)
endforeach()

add_library(reds_proto ${REDS_PROTO_SRCS})
target_include_directories(reds_proto PUBLIC $<BUILD_INTERFACE:${REDS_PROTO_OUT}>)
set_target_properties(reds_proto PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_link_libraries(reds_proto PUBLIC gRPC::grpc++ protobuf::libprotobuf)
target_compile_options(reds_proto PRIVATE -Wno-unused-parameter -w)
