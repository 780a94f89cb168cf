include(GoogleTest)
# ctest timeouts scale with BANDIT_TEST_TIMEOUT_FACTOR (cmake/sanitizers.cmake).
bandit_test_timeout(bandit_discovery_timeout 60)
bandit_test_timeout(bandit_integration_timeout 600)

# Test-only helpers (StatusIs matcher, data-directory lookup, FaultInjectionEnv for RocksDB).
add_library(testutil STATIC testutil/fault_env.cc)
target_include_directories(testutil PUBLIC ${PROJECT_SOURCE_DIR})
# The data directory defaults to ../shared/data beside the checkout (BANDIT_DATA_DIR overrides).
target_compile_definitions(testutil PUBLIC BANDIT_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_link_libraries(testutil PUBLIC GTest::gtest GTest::gmock absl::status absl::statusor
  RocksDB::rocksdb-shared)

# ctest -j starts the costliest tests first (the COST of each case of these executables). A
# clean clone has no timings of ctest's own (Testing/Temporary/CTestCostData.txt), so without
# these the longest cases, defined last (integration/), would start last and the suite would end
# waiting on them alone. Figures: about the CPU-s of the costliest case under ASan+UBSan
# (README, "Development"; jetstream's cases wait on nats-server timeouts instead); only their
# order matters.
set(bandit_test_cost_integration_click_stream_test 120)
set(bandit_test_cost_integration_crash_recovery_test 30)
set(bandit_test_cost_integration_replicated_test 50)
set(bandit_test_cost_integration_jetstream_client_test 15)
set(bandit_test_cost_integration_replicated_admin_test 30)
set(bandit_test_cost_bandit_regret_calibration_test 30)
set(bandit_test_cost_bandit_forgetting_drift_test 15)
set(bandit_test_cost_bandit_multitask_simulator_test 10)
# bandit_test_cost(<out-var> <target>): "COST <n>" for gtest_discover_tests' PROPERTIES, or empty.
function(bandit_test_cost out target)
  if(DEFINED bandit_test_cost_${target})
    set(${out} COST ${bandit_test_cost_${target}} PARENT_SCOPE)
  else()
    set(${out} "" PARENT_SCOPE)
  endif()
endfunction()

# One executable per test file: tests/<module>/<name>_test.cc -> <module>_<name>_test.
function(bandit_add_tests module)
  file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${module}/*_test.cc)
  foreach(src ${srcs})
    get_filename_component(name ${src} NAME_WE)
    set(target ${module}_${name})
    add_executable(${target} ${src})
    target_link_libraries(${target} PRIVATE ${ARGN} testutil GTest::gtest_main GTest::gmock)
    bandit_test_cost(cost ${target})
    if(cost)
      gtest_discover_tests(${target} DISCOVERY_TIMEOUT ${bandit_discovery_timeout}
        PROPERTIES ${cost})
    else()
      gtest_discover_tests(${target} DISCOVERY_TIMEOUT ${bandit_discovery_timeout})
    endif()
  endforeach()
endfunction()

bandit_add_tests(bandit bandit)
bandit_add_tests(storage storage bandit)
# Server logic without gRPC transport: BanditCore on a real RocksDB with a manual clock.
bandit_add_tests(server server_core server_grpc)
# Offline evaluation (replay/): readers and engine, the simulations, ModelSnapshot files.
bandit_add_tests(replay replay bandit)
target_link_libraries(replay_warm_start_test PRIVATE model_snapshot)
# The simulations' own test, and the digits acceptance test that builds its log and its online
# run with the simulator's code.
target_link_libraries(replay_simulate_test PRIVATE simulate)
target_link_libraries(replay_digits_replay_test PRIVATE simulate)
# banditctl simulate --env=multitask: the study driver, its JSON and plot.
target_link_libraries(replay_simulate_multitask_test PRIVATE simulate)
# The gRPC client library.
bandit_add_tests(client client_lib bandit)

# Integration tests start the real bandit-server binary (tests/integration/server_harness.h) and
# talk to it through the generated stub.
add_library(integration_harness STATIC integration/server_harness.cc)
target_include_directories(integration_harness PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(integration_harness PUBLIC api_grpc absl::status absl::statusor
  absl::strings)
target_compile_definitions(integration_harness PRIVATE
  BANDIT_SERVER_PATH="$<TARGET_FILE:bandit-server>")
file(GLOB integration_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/integration/*_test.cc)
# The JetStream tests need the NATS C client (server/replicated); without it they are not built.
if(NOT BANDIT_HAVE_NATS)
  list(FILTER integration_srcs EXCLUDE REGEX "/(jetstream_[^/]*|replicated[^/]*)_test\\.cc$")
endif()
foreach(src ${integration_srcs})
  get_filename_component(name ${src} NAME_WE)
  set(target integration_${name})
  add_executable(${target} ${src})
  target_link_libraries(${target} PRIVATE integration_harness testutil
    GTest::gtest_main GTest::gmock Threads::Threads Eigen3::Eigen)
  # The in-process references (bandit/ policies and posteriors) of the click-stream test.
  target_link_libraries(${target} PRIVATE bandit)
  add_dependencies(${target} bandit-server)
  # Each test starts servers and waits for reward windows: minutes, not the default 1500 s cap.
  bandit_test_cost(cost ${target})
  gtest_discover_tests(${target} DISCOVERY_TIMEOUT ${bandit_discovery_timeout}
    PROPERTIES TIMEOUT ${bandit_integration_timeout} LABELS integration ${cost})
endforeach()
# The security test also drives BanditClient's TLS and token options.
target_link_libraries(integration_security_test PRIVATE client_lib)
# The checkpoint test reads a copy of the checkpoint with the store itself (cursor, backlog, arms).
target_link_libraries(integration_checkpoint_test PRIVATE storage)
# The metrics test parses the shipped Grafana dashboard (deploy/grafana/bandit-dashboard.json).
target_link_libraries(integration_metrics_test PRIVATE nlohmann_json::nlohmann_json)
# ...and asks libcivetweb (prometheus-cpp's HTTP server) whether it has IPv6.
target_link_libraries(integration_metrics_test PRIVATE civetweb)

# The replicated log (server/replicated): the pure log-clock state machine always; the JetStream
# client against a real 3-node nats-server cluster (tests/integration/nats_cluster.h) when the
# NATS C client was found (the tests skip when nats-server itself is missing).
bandit_add_tests(replicated replicated_log_clock)
# The core's side of the replicated log (EventLog staging, the learner's replicated mode).
target_link_libraries(replicated_staging_test PRIVATE server_core)
# ImportModel chunk reassembly and expiry (server/replicated/import_chunks.h), no NATS.
target_link_libraries(replicated_import_chunks_test PRIVATE replicated_import_chunks)
# The core's side of model import and task groups on the log (Apply*, chunk rows, JudgeReward).
target_link_libraries(replicated_admin_apply_test PRIVATE server_core)
if(BANDIT_HAVE_NATS)
  add_library(nats_cluster STATIC integration/nats_cluster.cc)
  target_link_libraries(nats_cluster PUBLIC integration_harness absl::status absl::statusor
    PRIVATE absl::strings nlohmann_json::nlohmann_json)
  target_link_libraries(integration_jetstream_client_test PRIVATE nats_cluster bandit_replicated)
  # bandit-server replicas on the cluster (server/replicated/replica.h), through gRPC only.
  target_link_libraries(integration_replicated_test PRIVATE nats_cluster)
  # ImportModel and task groups through the log (server/replicated/import_chunks.h).
  target_link_libraries(integration_replicated_admin_test PRIVATE nats_cluster bandit_replicated)
endif()

# The gRPC tests, their harnesses and their precompiled header (below): one set, so the PCH
# and the files that reuse it are compiled with the same flags.
set(_bandit_grpc_test_targets integration_harness)
if(TARGET nats_cluster)
  list(APPEND _bandit_grpc_test_targets nats_cluster)
endif()
get_property(_bandit_tests DIRECTORY PROPERTY BUILDSYSTEM_TARGETS)
foreach(t ${_bandit_tests})
  if(t MATCHES "^(server|client|integration)_.*_test$")
    list(APPEND _bandit_grpc_test_targets ${t})
  endif()
endforeach()

# One precompiled header for the test executables that talk gRPC (server_*, client_*,
# integration_*): gtest, gmock, grpcpp and the API's generated code are most of what each of
# those files parses (README, "Development": admission_test 30.5 -> 24.8 CPU-s under ASan+UBSan,
# the header itself 25 CPU-s once). Off by default under a ccache launcher: ccache does not cache
# a compile that uses a PCH without `sloppiness = pch_defines,time_macros`, so there the cache
# wins. The other tests (bandit/, replay/, replicated/) do not link gRPC and parse little of it.
if(CMAKE_CXX_COMPILER_LAUNCHER MATCHES "ccache")
  set(_bandit_pch_default OFF)
else()
  set(_bandit_pch_default ON)
endif()
option(BANDIT_TEST_PCH "Precompile the gRPC tests' common headers once (off under ccache)"
  ${_bandit_pch_default})
if(BANDIT_TEST_PCH)
  add_library(test_pch OBJECT testutil/test_pch.cc)
  # The same libraries (hence the same flags: -pthread, GTEST_HAS_PTHREAD) as the tests that
  # reuse it; a PCH built with other flags would be ignored (CMake adds -Winvalid-pch: a warning).
  target_link_libraries(test_pch PRIVATE api_grpc GTest::gtest GTest::gmock absl::status
    absl::statusor absl::strings Threads::Threads)
  target_precompile_headers(test_pch PRIVATE
    <gtest/gtest.h> <gmock/gmock.h> <grpcpp/grpcpp.h> <absl/status/statusor.h>
    <absl/strings/str_cat.h> <bandit/v1/bandit.pb.h> <bandit/v1/bandit.grpc.pb.h>)
  foreach(t ${_bandit_grpc_test_targets})
    if(t MATCHES "_test$")
      target_precompile_headers(${t} REUSE_FROM test_pch)
    endif()
  endforeach()
  list(APPEND _bandit_grpc_test_targets test_pch)
  # The sanitizer runtime defaults (cmake/sanitizers.cmake) include nothing: no PCH to load.
  set_source_files_properties(${PROJECT_SOURCE_DIR}/sanitizers/default_options.cc
    PROPERTIES SKIP_PRECOMPILE_HEADERS ON)
endif()

# ASan build: the gRPC tests' own files at -O0 (cmake/sanitizers.cmake, BANDIT_ASAN_O0); the
# libraries under test keep -O1.
bandit_asan_o0(${_bandit_grpc_test_targets})
