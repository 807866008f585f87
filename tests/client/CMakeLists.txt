# Client tests (client/): the public library (reds/client.h), the reds-client
# command line and reds-mujoco-demo against real in-process servers
# (tests/server/server_test_util.h), and the agents of client/control/.
reds_add_test(session_client_test SOURCES session_client_test.cc LIBS reds_server reds_client reds_client_opencv)

# The reds-client command line against an in-process server (runs the binary).
reds_add_test(reds_client_test SOURCES reds_client_test.cc LIBS reds_server reds_client reds_client_opencv)
target_compile_definitions(reds_client_test PRIVATE REDS_CLIENT_BIN="$<TARGET_FILE:reds-client>")
add_dependencies(reds_client_test reds-client)

if(REDS_BUILD_SIM)
  # reds-mujoco-demo: a live suite episode through a real server.
  reds_add_test(mujoco_demo_test SOURCES mujoco_demo_test.cc LIBS reds_server reds_client ${OpenCV_LIBS})
  target_compile_definitions(mujoco_demo_test PRIVATE REDS_MUJOCO_DEMO_BIN="$<TARGET_FILE:reds-mujoco-demo>")
  add_dependencies(mujoco_demo_test reds-mujoco-demo)
  add_subdirectory(control)
endif()
