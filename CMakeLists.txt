cmake_minimum_required(VERSION 3.25)
project(bandit_serving LANGUAGES CXX)

# Release unless told otherwise: the numerics and the benchmarks assume optimisation.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(BANDIT_AVX2 "Compile for x86-64-v3 (AVX2, FMA): every server CPU since 2015; off for baseline x86-64" ON)
option(BANDIT_BUILD_TESTS "Build the GoogleTest suite" ON)
option(BANDIT_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(BANDIT_FUZZ "Build fuzz/ as libFuzzer targets (clang only; fuzz/README.md)" OFF)

add_compile_options(-Wall -Wextra)
if(BANDIT_AVX2)
  add_compile_options(-march=x86-64-v3)
endif()
# -DBANDIT_SANITIZE=address,undefined | thread (README, "Development").
include(cmake/sanitizers.cmake)
if(BANDIT_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "BANDIT_FUZZ=ON needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++-14")
  endif()
  # Coverage instrumentation and sanitizers on all our code; the fuzz targets add libFuzzer's
  # main (-fsanitize=fuzzer). A UBSan finding aborts, so libFuzzer records it as a crash.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=all
    -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

# Every dependency is required: a missing one stops configure with its name (README's command
# installs them all).
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(absl REQUIRED)
find_package(Threads REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(RocksDB CONFIG REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(prometheus-cpp CONFIG REQUIRED)  # Debian: prometheus-cpp-dev (server/metrics)
# Optional: the NATS C client (Debian: libnats-dev) for the replicated log on JetStream
# (server/replicated); without it that library and its tests are not built. Found through its
# pkg-config file: Debian's CMake package config (cnats) names libprotobuf-c.so, which only
# libprotobuf-c-dev installs, so linking through it fails on a machine without that package.
option(BANDIT_WITH_NATS "Build server/replicated (JetStream log) when libnats is found" ON)
set(BANDIT_HAVE_NATS OFF)
if(BANDIT_WITH_NATS)
  find_package(PkgConfig QUIET)
  if(PkgConfig_FOUND)
    pkg_check_modules(NATS QUIET IMPORTED_TARGET libnats>=3.4)
  endif()
  if(NATS_FOUND)
    set(BANDIT_HAVE_NATS ON)
  endif()
endif()
message(STATUS "NATS C client (libnats) for server/replicated: ${BANDIT_HAVE_NATS}")

# Layering is enforced by include paths: a module's headers are reachable as "<module>/x.h" only
# by targets that link that module. bandit_module(<target> <folder>) gives <target> an include
# root holding just <folder> (a symlink to the source folder).
function(bandit_module target folder)
  set(root ${CMAKE_BINARY_DIR}/include/${folder})
  if(NOT EXISTS ${root}/${folder})
    file(MAKE_DIRECTORY ${root})
    file(CREATE_LINK ${PROJECT_SOURCE_DIR}/${folder} ${root}/${folder} SYMBOLIC)
  endif()
  get_target_property(type ${target} TYPE)
  if(type STREQUAL "INTERFACE_LIBRARY")
    target_include_directories(${target} INTERFACE ${root})
  else()
    target_include_directories(${target} PUBLIC ${root})
  endif()
endfunction()

# The dependency graph (README, "Layout"):
#   bandit <- spec <- storage <- server <- bandit-server
#   bandit <- replay, simulate; spec <- model_snapshot   (replay/: offline, no gRPC)
#   replay/ + client_lib (gRPC) <- banditctl;  proto targets beside them
add_subdirectory(proto)
add_subdirectory(bandit)
add_subdirectory(spec)
add_subdirectory(storage)
add_subdirectory(server)
add_subdirectory(replay)
add_subdirectory(client)
# ASan build: the tools no test runs at -O0 (cmake/sanitizers.cmake, BANDIT_ASAN_O0).
bandit_asan_o0(cli client_commands offline_commands banditctl jetstream_load)

if(BANDIT_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()
# The Python client: generated stubs, and its ctest (after enable_testing).
add_subdirectory(client/python)
if(BANDIT_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()
# Every executable gets the sanitizer runtime defaults (a no-op without BANDIT_SANITIZE).
bandit_sanitizer_hooks(${PROJECT_SOURCE_DIR})
# Fuzz targets: libFuzzer binaries with BANDIT_FUZZ, else corpus-replay tests for ctest.
if(BANDIT_FUZZ OR BANDIT_BUILD_TESTS)
  add_subdirectory(fuzz)
endif()
