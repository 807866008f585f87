# The Python client: reds.v1 messages and gRPC stubs generated at build time
# (protoc --python_out --pyi_out, grpc_python_plugin; never committed) next to
# a copy of the reds_client wrapper package, in ${CMAKE_BINARY_DIR}/client/python
# (put it on PYTHONPATH), and its tests against a real reds-server.
# Needs Debian's python3-grpcio, python3-protobuf, python3-numpy (and
# python3-opencv for the example) for /usr/bin/python3: scripts/install-deps.sh.
option(REDS_BUILD_PYTHON_CLIENT "Generate the Python client stubs and register its tests" ON)
if(NOT REDS_BUILD_PYTHON_CLIENT)
  return()
endif()

find_package(gRPC CONFIG REQUIRED)  # protobuf::protoc
find_program(REDS_GRPC_PYTHON_PLUGIN grpc_python_plugin REQUIRED)
set(REDS_PYTHON /usr/bin/python3 CACHE FILEPATH
    "Python that runs the Python client (Debian's, with python3-grpcio and python3-protobuf)")

# The runtime must be at least as new as the generator: protoc 3.21.x writes
# code for protobuf (Python) 4.21.x or later, gRPC's plugin for grpcio.
execute_process(COMMAND ${REDS_PYTHON} -c
  "import grpc, google.protobuf, numpy, cv2; print(google.protobuf.__version__)"
  RESULT_VARIABLE reds_py_rc OUTPUT_VARIABLE reds_py_protobuf ERROR_VARIABLE reds_py_err
  OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_STRIP_TRAILING_WHITESPACE)
if(NOT reds_py_rc EQUAL 0)
  # Generating the stubs needs only protoc and the plugin; running the tests
  # needs the modules, so a test build stops here.
  if(REDS_BUILD_TESTS)
    set(reds_py_level FATAL_ERROR)
  else()
    set(reds_py_level WARNING)
  endif()
  message(${reds_py_level} "The Python client needs grpc, protobuf, numpy and cv2 for "
    "${REDS_PYTHON}: run scripts/install-deps.sh (python3-grpcio python3-protobuf "
    "python3-numpy python3-opencv), or configure with -DREDS_BUILD_PYTHON_CLIENT=OFF.\n"
    "${reds_py_err}")
  set(reds_py_protobuf "")
endif()
# Protobuf_PROTOC_EXECUTABLE: FindProtobuf's cache entry behind protobuf::protoc.
execute_process(COMMAND ${Protobuf_PROTOC_EXECUTABLE} --version OUTPUT_VARIABLE reds_protoc_version
                OUTPUT_STRIP_TRAILING_WHITESPACE)
string(REGEX MATCH "[0-9]+\\.([0-9]+)\\.[0-9]+" _ "${reds_protoc_version}")
set(reds_protoc_minor "${CMAKE_MATCH_1}")
string(REGEX MATCH "[0-9]+\\.([0-9]+)\\.[0-9]+" _ "${reds_py_protobuf}")
set(reds_py_minor "${CMAKE_MATCH_1}")
if(reds_py_protobuf STREQUAL "")
  # Reported above.
elseif(reds_protoc_minor STREQUAL "" OR reds_py_minor STREQUAL "")
  message(WARNING "Python client: cannot compare protoc ('${reds_protoc_version}') with the "
    "Python protobuf runtime ('${reds_py_protobuf}')")
elseif(reds_py_minor LESS reds_protoc_minor)
  message(FATAL_ERROR "protoc (${reds_protoc_version}) is newer than the Python protobuf "
    "runtime (${reds_py_protobuf}) of ${REDS_PYTHON}: the generated code would not load")
endif()
message(STATUS
  "Python client: ${REDS_PYTHON}, protobuf ${reds_py_protobuf}, ${reds_protoc_version}")

set(REDS_PY_OUT ${CMAKE_BINARY_DIR}/client/python)
set(REDS_PY_PROTO_DIR ${PROJECT_SOURCE_DIR}/proto)
file(GLOB REDS_PY_PROTOS RELATIVE ${REDS_PY_PROTO_DIR} CONFIGURE_DEPENDS
     ${REDS_PY_PROTO_DIR}/reds/v1/*.proto)

# reds/__init__.py, reds/v1/__init__.py and per proto *_pb2.py, *_pb2.pyi,
# *_pb2_grpc.py: `from reds.v1 import reward_pb2, reward_pb2_grpc`.
set(reds_py_stubs ${REDS_PY_OUT}/reds/__init__.py ${REDS_PY_OUT}/reds/v1/__init__.py)
foreach(rel ${REDS_PY_PROTOS})
  string(REGEX REPLACE "\\.proto$" "" stem ${rel})
  list(APPEND reds_py_stubs ${REDS_PY_OUT}/${stem}_pb2.py ${REDS_PY_OUT}/${stem}_pb2.pyi
       ${REDS_PY_OUT}/${stem}_pb2_grpc.py)
endforeach()
list(TRANSFORM REDS_PY_PROTOS PREPEND ${REDS_PY_PROTO_DIR}/ OUTPUT_VARIABLE reds_py_proto_paths)
add_custom_command(
  OUTPUT ${reds_py_stubs}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${REDS_PY_OUT}/reds/v1
  COMMAND protobuf::protoc
    --proto_path=${REDS_PY_PROTO_DIR}
    --python_out=${REDS_PY_OUT}
    --pyi_out=${REDS_PY_OUT}
    --grpc_python_out=${REDS_PY_OUT}
    --plugin=protoc-gen-grpc_python=${REDS_GRPC_PYTHON_PLUGIN}
    ${REDS_PY_PROTOS}
  COMMAND ${CMAKE_COMMAND} -E touch ${REDS_PY_OUT}/reds/__init__.py
          ${REDS_PY_OUT}/reds/v1/__init__.py
  WORKING_DIRECTORY ${REDS_PY_PROTO_DIR}
  DEPENDS ${reds_py_proto_paths} protobuf::protoc ${REDS_GRPC_PYTHON_PLUGIN}
  COMMENT "protoc (Python) ${REDS_PY_PROTOS}")

# The wrapper package, copied beside the stubs (edit client/python/reds_client,
# then build again).
file(GLOB reds_py_package RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} CONFIGURE_DEPENDS
     ${CMAKE_CURRENT_SOURCE_DIR}/reds_client/*.py)
set(reds_py_copies)
foreach(file ${reds_py_package})
  add_custom_command(
    OUTPUT ${REDS_PY_OUT}/${file}
    COMMAND ${CMAKE_COMMAND} -E copy ${CMAKE_CURRENT_SOURCE_DIR}/${file} ${REDS_PY_OUT}/${file}
    DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${file}
    COMMENT "Python client: ${file}")
  list(APPEND reds_py_copies ${REDS_PY_OUT}/${file})
endforeach()

add_custom_target(reds_python_client ALL DEPENDS ${reds_py_stubs} ${reds_py_copies})

if(REDS_BUILD_TESTS)
  # The wrapper against real reds-server processes, and the example on a
  # replayed episode; each makes its own tiny model with `reds synth` and
  # `reds train` (a few seconds).
  set(reds_py_env
    "PYTHONPATH=${REDS_PY_OUT}"
    "PYTHONDONTWRITEBYTECODE=1"
    "OMP_NUM_THREADS=1"
    "REDS_SERVER_BIN=$<TARGET_FILE:reds-server>"
    "REDS_BIN=$<TARGET_FILE:reds>")
  add_test(NAME python_client
           COMMAND ${REDS_PYTHON} ${PROJECT_SOURCE_DIR}/tests/client/python/reds_client_test.py -v)
  add_test(NAME python_client_example
           COMMAND ${REDS_PYTHON} ${PROJECT_SOURCE_DIR}/tests/client/python/reward_wrapper_test.py -v)
  set_tests_properties(python_client python_client_example PROPERTIES
                       ENVIRONMENT "${reds_py_env}" TIMEOUT 180)

  # The dataset writer (reds_client.dataset) against the C++ reader and
  # writer of `reds` (no server).
  add_test(NAME python_dataset
           COMMAND ${REDS_PYTHON} ${PROJECT_SOURCE_DIR}/tests/client/python/dataset_test.py -v)
  set_tests_properties(python_dataset PROPERTIES TIMEOUT 180 ENVIRONMENT
    "PYTHONPATH=${REDS_PY_OUT};PYTHONDONTWRITEBYTECODE=1;OMP_NUM_THREADS=1;REDS_BIN=$<TARGET_FILE:reds>")
  # The Meta-World writer (client/python/metaworld) on short episodes of two
  # tasks. It runs under .venv-metaworld (scripts/install-deps.sh --metaworld)
  # and exits 77, reported as skipped, where that is not installed.
  add_test(NAME metaworld_writer
           COMMAND ${REDS_PYTHON} ${PROJECT_SOURCE_DIR}/tests/client/python/metaworld_test.py -v)
  set_tests_properties(metaworld_writer PROPERTIES TIMEOUT 900 SKIP_RETURN_CODE 77 ENVIRONMENT
    "PYTHONPATH=${REDS_PY_OUT};PYTHONDONTWRITEBYTECODE=1;OMP_NUM_THREADS=1;REDS_BIN=$<TARGET_FILE:reds>;REDS_METAWORLD_PYTHON=${PROJECT_SOURCE_DIR}/.venv-metaworld/bin/python;MUJOCO_GL=egl")
  # The live Meta-World client (reds_metaworld live) against a real
  # reds-server with a tiny model; skipped (77) as metaworld_writer.
  add_test(NAME metaworld_live
           COMMAND ${REDS_PYTHON} ${PROJECT_SOURCE_DIR}/tests/client/python/metaworld_live_test.py -v)
  set_tests_properties(metaworld_live PROPERTIES TIMEOUT 600 SKIP_RETURN_CODE 77 ENVIRONMENT
    "${reds_py_env};REDS_METAWORLD_PYTHON=${PROJECT_SOURCE_DIR}/.venv-metaworld/bin/python;MUJOCO_GL=egl")
endif()
