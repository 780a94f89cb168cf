# BANDIT_SANITIZE: build every target with the named sanitizers, e.g.
#   -DBANDIT_SANITIZE=address,undefined   (ON means this)
#   -DBANDIT_SANITIZE=thread
# Empty / OFF: none. Adds -O1 -fsanitize=... -fno-omit-frame-pointer -g1 to every compile and link,
# and -fno-sanitize-recover=undefined so undefined behaviour fails the test that hits it.
#
# The runtime options and the suppression files (sanitizers/*.supp, each entry explained there)
# are compiled into every executable (sanitizers/default_options.cc, added by
# bandit_sanitizer_hooks() at the end of the top-level CMakeLists.txt), so ctest, the integration
# tests' bandit-server children and a shell run all behave alike; ASAN_OPTIONS / UBSAN_OPTIONS /
# TSAN_OPTIONS from the environment still override them.
set(BANDIT_SANITIZE "" CACHE STRING
    "Sanitizers for every target: address,undefined | thread | empty for none (ON = address,undefined)")

set(BANDIT_SANITIZERS "")
if(BANDIT_SANITIZE)
  if(BANDIT_SANITIZE STREQUAL "ON" OR BANDIT_SANITIZE STREQUAL "TRUE" OR
     BANDIT_SANITIZE STREQUAL "1")
    set(BANDIT_SANITIZERS address undefined)
  else()
    string(REPLACE "," ";" BANDIT_SANITIZERS "${BANDIT_SANITIZE}")
  endif()
  foreach(s ${BANDIT_SANITIZERS})
    if(NOT s MATCHES "^(address|undefined|thread|leak)$")
      message(FATAL_ERROR "BANDIT_SANITIZE: unknown sanitizer '${s}' "
                          "(use address,undefined or thread)")
    endif()
  endforeach()
  if("thread" IN_LIST BANDIT_SANITIZERS AND "address" IN_LIST BANDIT_SANITIZERS)
    message(FATAL_ERROR "BANDIT_SANITIZE: thread and address cannot be combined")
  endif()
  list(JOIN BANDIT_SANITIZERS "," _bandit_san)
  message(STATUS "Sanitizers: ${_bandit_san}")
  # -O1 (after the build type's -O3, so it wins): a sanitizer build exists to run the tests, and
  # -O1 compiles about twice as fast while keeping reports exact; -g1: line tables only, so
  # reports name file:line without the cost of full debug info.
  add_compile_options(-O1 -fsanitize=${_bandit_san} -fno-omit-frame-pointer -g1)
  add_link_options(-fsanitize=${_bandit_san})
  if("undefined" IN_LIST BANDIT_SANITIZERS)
    add_compile_options(-fno-sanitize-recover=undefined)
  endif()
endif()

# BANDIT_ASAN_O0 (with address; default ON): -O0 instead of -O1 for code the suite compiles but
# barely runs: the gRPC tests' own translation units (the server_*, client_* and integration_*
# tests, their harnesses and precompiled header: tests/CMakeLists.txt) and the tools no test
# runs (banditctl's libraries and main, jetstream_load: bandit_asan_o0 in CMakeLists.txt). They
# parse gRPC, protobuf and gtest, and then wait on a server or on the libraries under test,
# which stay at -O1: the optimiser is about a third of their compile and nothing of the suite's
# run (README, "Development"). ASan checks at -O0 at least what it checks at -O1.
if("address" IN_LIST BANDIT_SANITIZERS)
  option(BANDIT_ASAN_O0 "ASan build: -O0 for the gRPC tests' own files and the unrun tools" ON)
else()
  set(BANDIT_ASAN_O0 OFF)
endif()
# bandit_asan_o0(<target>...): those targets at -O0 (after the -O1 above, so it wins).
function(bandit_asan_o0)
  if(BANDIT_ASAN_O0)
    foreach(t ${ARGN})
      if(TARGET ${t})
        target_compile_options(${t} PRIVATE -O0)
      endif()
    endforeach()
  endif()
endfunction()

# BANDIT_TEST_TIMEOUT_FACTOR: ctest's per-test TIMEOUTs and gtest's discovery timeout are
# multiplied by it (bandit_test_timeout below). A timeout only ends a hung test, it asserts no
# speed: sanitized code runs 2-10x slower, and a loaded machine slower still (click_stream's
# short-window cases took more than 600 s under ASan at load 22), so a sanitizer build
# defaults to 5. Empty: 1, or 5 with BANDIT_SANITIZE.
set(BANDIT_TEST_TIMEOUT_FACTOR "" CACHE STRING
    "Multiplier of the tests' ctest timeouts (empty: 1, or 5 with BANDIT_SANITIZE)")
if(BANDIT_TEST_TIMEOUT_FACTOR)
  if(NOT BANDIT_TEST_TIMEOUT_FACTOR MATCHES "^[1-9][0-9]*$")
    message(FATAL_ERROR "BANDIT_TEST_TIMEOUT_FACTOR must be a positive integer")
  endif()
  set(_bandit_timeout_factor ${BANDIT_TEST_TIMEOUT_FACTOR})
elseif(BANDIT_SANITIZERS)
  set(_bandit_timeout_factor 5)
else()
  set(_bandit_timeout_factor 1)
endif()
# bandit_test_timeout(<out-var> <seconds>): <seconds> times the factor.
function(bandit_test_timeout out seconds)
  math(EXPR scaled "${seconds} * ${_bandit_timeout_factor}")
  set(${out} ${scaled} PARENT_SCOPE)
endfunction()

# What both prefixes below do (one of sanitizers/build_tsan_*.sh installed `what` there, its
# CMake package at <prefix>/`config`): find_package finds that copy first, and every executable
# gets a DT_RPATH to <prefix>/lib. A macro: CMAKE_PREFIX_PATH must change in the caller's scope.
macro(bandit_tsan_library_prefix prefix_var what config script)
  if(${prefix_var})
    if(NOT "thread" IN_LIST BANDIT_SANITIZERS)
      message(FATAL_ERROR "${prefix_var} is for -DBANDIT_SANITIZE=thread builds")
    endif()
    get_filename_component(_bandit_tsan_prefix "${${prefix_var}}" ABSOLUTE)
    if(NOT EXISTS "${_bandit_tsan_prefix}/${config}")
      message(FATAL_ERROR "${prefix_var}: no ${what} in ${_bandit_tsan_prefix} "
                          "(run sanitizers/${script} ${_bandit_tsan_prefix})")
    endif()
    message(STATUS "TSan-instrumented ${what}: ${_bandit_tsan_prefix}")
    list(PREPEND CMAKE_PREFIX_PATH "${_bandit_tsan_prefix}")
    add_link_options(-Wl,--disable-new-dtags "-Wl,-rpath,${_bandit_tsan_prefix}/lib")
  endif()
endmacro()

# BANDIT_TSAN_ABSEIL_PREFIX: with -DBANDIT_SANITIZE=thread, build and run against the
# TSan-instrumented Abseil that sanitizers/build_tsan_abseil.sh installed there (Debian's
# libabsl is not instrumented, so TSan cannot see absl::Mutex and reports correctly locked code).
# find_package(absl) then finds that copy first (headers identical to Debian's: same patched
# source), and every executable gets a DT_RPATH (not RUNPATH: --disable-new-dtags) to
# <prefix>/lib. DT_RPATH also governs the libraries' own dependencies, so libgrpc's libabsl_*
# resolve to the same instrumented copies (same SONAMEs): one Abseil in the process, in ctest,
# in the bandit-server children the integration tests start and in a shell, with no
# LD_LIBRARY_PATH (which would also reach /usr/bin/python3 in the Python client's test and load
# the instrumented libraries into an uninstrumented interpreter without the TSan runtime).
set(BANDIT_TSAN_ABSEIL_PREFIX "" CACHE PATH
    "TSan-instrumented Abseil from sanitizers/build_tsan_abseil.sh (with BANDIT_SANITIZE=thread)")
bandit_tsan_library_prefix(BANDIT_TSAN_ABSEIL_PREFIX Abseil lib/cmake/absl/abslConfig.cmake
  build_tsan_abseil.sh)

# BANDIT_TSAN_ROCKSDB_PREFIX: likewise the TSan-instrumented RocksDB 7.8.3 that
# sanitizers/build_tsan_rocksdb.sh installed there (Debian's librocksdb is not instrumented, so
# TSan sees neither its accesses nor its locks and atomics, only the interceptors it calls).
# find_package(RocksDB) finds that copy's RocksDB::rocksdb-shared first (its headers are Debian's
# patched 7.8.3, the same as librocksdb-dev's), and every executable gets a DT_RPATH to
# <prefix>/lib, which resolves librocksdb.so.7.8 there in every process, as for Abseil.
set(BANDIT_TSAN_ROCKSDB_PREFIX "" CACHE PATH
    "TSan-instrumented RocksDB from sanitizers/build_tsan_rocksdb.sh (with BANDIT_SANITIZE=thread)")
bandit_tsan_library_prefix(BANDIT_TSAN_ROCKSDB_PREFIX RocksDB
  lib/cmake/rocksdb/RocksDBConfig.cmake build_tsan_rocksdb.sh)

# The TSan suppressions every executable reads (BANDIT_TSAN_SUPPRESSIONS, written here into the
# build tree): sanitizers/tsan.supp, plus sanitizers/tsan-rocksdb.supp only when the RocksDB
# linked is not instrumented (no BANDIT_TSAN_ROCKSDB_PREFIX, or one whose librocksdb does not
# link libtsan, e.g. Debian's copied there to configure before the instrumented build is done).
# Decided from the library's DT_NEEDED; replacing the library or editing either file re-runs CMake.
if("thread" IN_LIST BANDIT_SANITIZERS)
  set(_bandit_rocksdb_instrumented FALSE)
  if(BANDIT_TSAN_ROCKSDB_PREFIX)
    get_filename_component(_bandit_rocksdb_lib
                           "${BANDIT_TSAN_ROCKSDB_PREFIX}/lib/librocksdb.so.7.8" ABSOLUTE)
    file(REAL_PATH "${_bandit_rocksdb_lib}" _bandit_rocksdb_lib)
    set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${_bandit_rocksdb_lib}")
    execute_process(COMMAND readelf -d "${_bandit_rocksdb_lib}" OUTPUT_VARIABLE _bandit_needed
                    RESULT_VARIABLE _bandit_rc ERROR_QUIET)
    if(_bandit_rc EQUAL 0 AND _bandit_needed MATCHES "NEEDED[^\n]*libtsan\\.so")
      set(_bandit_rocksdb_instrumented TRUE)
    endif()
  endif()
  set(_bandit_supp_files "${PROJECT_SOURCE_DIR}/sanitizers/tsan.supp")
  if(_bandit_rocksdb_instrumented)
    message(STATUS "TSan suppressions: tsan.supp (RocksDB instrumented)")
  else()
    message(STATUS "TSan suppressions: tsan.supp + tsan-rocksdb.supp (RocksDB not instrumented)")
    list(APPEND _bandit_supp_files "${PROJECT_SOURCE_DIR}/sanitizers/tsan-rocksdb.supp")
  endif()
  set(_bandit_supp "")
  foreach(f ${_bandit_supp_files})
    set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${f}")
    file(READ "${f}" _bandit_part)
    string(APPEND _bandit_supp "${_bandit_part}")
  endforeach()
  set(BANDIT_TSAN_SUPPRESSIONS "${CMAKE_BINARY_DIR}/sanitizers/tsan.supp")
  file(CONFIGURE OUTPUT "${BANDIT_TSAN_SUPPRESSIONS}" CONTENT "${_bandit_supp}")
endif()

# Adds the sanitizer runtime defaults to every executable target defined under `dir`.
function(bandit_sanitizer_hooks dir)
  if(NOT BANDIT_SANITIZERS)
    return()
  endif()
  get_property(targets DIRECTORY ${dir} PROPERTY BUILDSYSTEM_TARGETS)
  foreach(t ${targets})
    get_target_property(type ${t} TYPE)
    if(type STREQUAL "EXECUTABLE")
      target_sources(${t} PRIVATE ${PROJECT_SOURCE_DIR}/sanitizers/default_options.cc)
      target_compile_definitions(${t} PRIVATE
        BANDIT_SANITIZER_DIR="${PROJECT_SOURCE_DIR}/sanitizers")
      if(BANDIT_TSAN_SUPPRESSIONS)
        target_compile_definitions(${t} PRIVATE
          BANDIT_TSAN_SUPPRESSIONS="${BANDIT_TSAN_SUPPRESSIONS}")
      endif()
    endif()
  endforeach()
  get_property(subdirs DIRECTORY ${dir} PROPERTY SUBDIRECTORIES)
  foreach(d ${subdirs})
    bandit_sanitizer_hooks(${d})
  endforeach()
endfunction()
