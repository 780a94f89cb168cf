include(GoogleTest)

# Test-only helpers (StatusIs matcher, data-directory lookup, FaultInjectionEnv for RocksDB).
file(GLOB TESTUTIL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/testutil/*.cc)
if(NOT TARGET RocksDB::rocksdb-shared)
  list(FILTER TESTUTIL_SOURCES EXCLUDE REGEX "/fault_env\\.cc$")
endif()
if(TESTUTIL_SOURCES)
  add_library(testutil STATIC ${TESTUTIL_SOURCES})
  set(testutil_scope PUBLIC)
else()
  add_library(testutil INTERFACE)
  set(testutil_scope INTERFACE)
endif()
target_include_directories(testutil ${testutil_scope} ${PROJECT_SOURCE_DIR})
# The data directory defaults to ../shared/data beside the checkout (BANDIT_DATA_DIR overrides).
target_compile_definitions(testutil ${testutil_scope} BANDIT_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_link_libraries(testutil ${testutil_scope} GTest::gtest GTest::gmock absl::status
  absl::statusor)
if(TESTUTIL_SOURCES MATCHES "fault_env\\.cc")
  target_link_libraries(testutil PUBLIC RocksDB::rocksdb-shared)
endif()

# One executable per test file: tests/<module>/<name>_test.cc -> <module>_<name>_test.
function(bandit_add_tests module)
  file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${module}/*_test.cc)
  foreach(src ${srcs})
    get_filename_component(name ${src} NAME_WE)
    set(target ${module}_${name})
    add_executable(${target} ${src})
    target_link_libraries(${target} PRIVATE ${ARGN} testutil GTest::gtest_main GTest::gmock)
    gtest_discover_tests(${target} DISCOVERY_TIMEOUT 60)
  endforeach()
endfunction()

bandit_add_tests(bandit bandit)
bandit_add_tests(storage storage bandit)
bandit_add_tests(server server_core server_grpc)
if(TARGET replay_lib)
  bandit_add_tests(replay replay_lib bandit)
  # The warm-start test also round-trips ModelSnapshot files when the proto target exists.
  if(TARGET replay_snapshot AND TARGET replay_warm_start_test)
    target_link_libraries(replay_warm_start_test PRIVATE replay_snapshot)
    target_compile_definitions(replay_warm_start_test PRIVATE BANDIT_HAVE_SNAPSHOT=1)
  endif()
  # The digits acceptance test builds its log and its online run with the simulator's code.
  if(TARGET replay_digits_replay_test)
    target_link_libraries(replay_digits_replay_test PRIVATE client_offline)
  endif()
endif()
if(TARGET client_lib)
  bandit_add_tests(client client_lib bandit)
endif()
# Integration tests start the real bandit-server binary (tests/integration/server_harness.h) and
# talk to it through the generated stub. They compile whenever the proto target exists; without a
# bandit-server target they skip at run time.
if(TRUE)
  add_library(integration_harness STATIC ${CMAKE_CURRENT_SOURCE_DIR}/integration/server_harness.cc)
  target_include_directories(integration_harness PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(integration_harness PUBLIC api_grpc absl::status
    absl::statusor absl::strings)
  if(TARGET bandit-server)
    target_compile_definitions(integration_harness PRIVATE
      BANDIT_SERVER_PATH="$<TARGET_FILE:bandit-server>")
  endif()
  file(GLOB integration_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/integration/*_test.cc)
  foreach(src ${integration_srcs})
    get_filename_component(name ${src} NAME_WE)
    set(target integration_${name})
    add_executable(${target} ${src})
    target_link_libraries(${target} PRIVATE integration_harness testutil
      GTest::gtest_main GTest::gmock Threads::Threads Eigen3::Eigen)
    if(TARGET bandit-server)
      add_dependencies(${target} bandit-server)
    endif()
    # Each test starts servers and waits for reward windows: minutes, not the default 1500 s cap.
    gtest_discover_tests(${target} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600 LABELS integration)
  endforeach()
endif()
