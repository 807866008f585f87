# The script tests run whole jobs; a sanitizer build runs them ~3x slower.
if(REDS_SANITIZE)
  set(REDS_SCRIPT_TEST_TIMEOUT 2400)
else()
  set(REDS_SCRIPT_TEST_TIMEOUT 600)
endif()
add_subdirectory(model)
if(REDS_BUILD_SIM)
  add_subdirectory(sim)
endif()
if(REDS_BUILD_SERVER)
  add_subdirectory(server)
  add_subdirectory(client)
endif()
if(REDS_BUILD_BENCHMARKS)
  add_subdirectory(benchmarks)
endif()
if(REDS_BUILD_SIM)
  # The experiment runner (scripts/experiment.sh) in its reduced mode: two runs
  # (one task with every option, then two tasks jointly and held out), about
  # twice the other script tests' time (925 s beside a training run on the
  # 2-core VM with the onset arm), hence two and a half times their timeout.
  add_test(NAME experiment_runner_reduced
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/experiment_test.sh ${CMAKE_BINARY_DIR})
  math(EXPR REDS_EXPERIMENT_TEST_TIMEOUT "5 * ${REDS_SCRIPT_TEST_TIMEOUT} / 2")
  set_tests_properties(experiment_runner_reduced PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=2"
                       TIMEOUT ${REDS_EXPERIMENT_TEST_TIMEOUT})
endif()
if(REDS_BUILD_SIM AND REDS_BUILD_SERVER)
  # The lifecycle from the command line against a TLS + token server
  # (scripts/lifecycle.sh --reduced): upload, train, relabel, fine-tune,
  # canary, promote, roll back, SIGKILL during training and restart.
  add_test(NAME lifecycle_cli_reduced
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/lifecycle_test.sh ${CMAKE_BINARY_DIR})
  set_tests_properties(lifecycle_cli_reduced PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=2" TIMEOUT ${REDS_SCRIPT_TEST_TIMEOUT})
  if(REDS_SANITIZE)
    # Beside another test, a sanitizer build's training job kept the server's
    # TLS handshakes past gRPC's 20 s connect limit on 2 cores (ASan + UBSan,
    # 2026-12-21; the test passed alone): under a sanitizer it runs alone.
    set_tests_properties(lifecycle_cli_reduced PROPERTIES RUN_SERIAL TRUE)
  endif()
endif()
if(REDS_BUILD_SIM AND REDS_BUILD_SERVER)
  # The control campaign in its reduced mode (scripts/control_loop.sh
  # --reduced): M0, the default, two loop rounds through the Train and Relabel
  # RPCs, the planner on every reward, the summary, and a resumed call.
  add_test(NAME control_loop_reduced
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/control_loop_test.sh ${CMAKE_BINARY_DIR})
  set_tests_properties(control_loop_reduced PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=2"
                       TIMEOUT ${REDS_SCRIPT_TEST_TIMEOUT})
endif()
if(REDS_BUILD_SERVER)
  # The installed client package (find_package(reds_client), pkg-config) and
  # the example project built against it.
  add_test(NAME client_package
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/client_package_test.sh ${CMAKE_BINARY_DIR})
  set_tests_properties(client_package PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=2" TIMEOUT ${REDS_SCRIPT_TEST_TIMEOUT})
  # Three server processes on one repository under streaming load: versions
  # published, labelled and rolled out by one, served by two scoring
  # replicas; the publisher killed mid-save (tests/scripts/replicas_test.sh).
  add_test(NAME replicas_on_one_repository
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/replicas_test.sh ${CMAKE_BINARY_DIR})
  set_tests_properties(replicas_on_one_repository PROPERTIES TIMEOUT ${REDS_SCRIPT_TEST_TIMEOUT})
  # Two labs on one server with the command-line client: the second finds
  # no trace of the first (tests/scripts/tenants_trial.sh).
  add_test(NAME tenants_trial
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/tenants_trial.sh ${CMAKE_BINARY_DIR})
  set_tests_properties(tenants_trial PROPERTIES TIMEOUT ${REDS_SCRIPT_TEST_TIMEOUT})
  # reds-server runs OpenMP with passive waiting unless told otherwise.
  add_test(NAME server_openmp_env
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/server_openmp_env_test.sh ${CMAKE_BINARY_DIR})
endif()
if(REDS_BUILD_SERVER AND REDS_BUILD_SIM)
  # The README's main job in its reduced mode (scripts/demo.sh --reduced).
  add_test(NAME main_job_reduced
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/demo_test.sh ${CMAKE_BINARY_DIR})
  set_tests_properties(main_job_reduced PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=2" TIMEOUT ${REDS_SCRIPT_TEST_TIMEOUT})
endif()
if(REDS_BUILD_SERVER)
  # The main job on Meta-World in its reduced mode (scripts/metaworld_demo.sh
  # --reduced, the Python live client); skipped (77) without .venv-metaworld.
  add_test(NAME metaworld_main_job_reduced
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/metaworld_demo_test.sh ${CMAKE_BINARY_DIR})
  set_tests_properties(metaworld_main_job_reduced PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=2"
                       TIMEOUT ${REDS_SCRIPT_TEST_TIMEOUT} SKIP_RETURN_CODE 77)
endif()
# The experiment runner on Meta-World (scripts/experiment.sh --suite
# metaworld --reduced: the paper's protocol and the baselines); skipped (77)
# without .venv-metaworld. (experiment.sh needs reds-sim built either way.)
if(REDS_BUILD_SIM)
  add_test(NAME metaworld_experiment_reduced
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/scripts/metaworld_experiment_test.sh ${CMAKE_BINARY_DIR})
  set_tests_properties(metaworld_experiment_reduced PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=2"
                       TIMEOUT ${REDS_SCRIPT_TEST_TIMEOUT} SKIP_RETURN_CODE 77)
endif()
# The MiniLM text-tower exporter (scripts/export_minilm.py) on a tiny random
# BERT of the same layout, loaded by `reds train`; skipped (77) without
# Debian's python3-torch (scripts/install-deps.sh --minilm).
add_test(NAME export_minilm
         COMMAND /usr/bin/python3 ${PROJECT_SOURCE_DIR}/tests/scripts/export_minilm_test.py -v)
set_tests_properties(export_minilm PROPERTIES TIMEOUT 300 SKIP_RETURN_CODE 77 ENVIRONMENT
  "REDS_BIN=$<TARGET_FILE:reds>;OMP_NUM_THREADS=1;PYTHONDONTWRITEBYTECODE=1")
if(REDS_SANITIZE MATCHES "thread")
  # The Abseil annotations of TSan builds (tests/sanitizers/): synchronised
  # accesses are quiet, a real race is still reported.
  add_executable(tsan_annotations_check ${PROJECT_SOURCE_DIR}/tests/sanitizers/tsan_annotations_check.cc)
  target_link_libraries(tsan_annotations_check PRIVATE absl::synchronization absl::time)
  add_test(NAME tsan_sees_abseil_synchronisation COMMAND tsan_annotations_check)
  add_test(NAME tsan_still_reports_a_race COMMAND tsan_annotations_check race)
  set_tests_properties(tsan_still_reports_a_race PROPERTIES
                       PASS_REGULAR_EXPRESSION "ThreadSanitizer: data race")
endif()
