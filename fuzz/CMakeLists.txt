# Fuzz targets (fuzz/README.md). Each <name>_fuzzer.cc defines LLVMFuzzerTestOneInput and is
#   BANDIT_FUZZ=ON (clang): a libFuzzer binary (-fsanitize=fuzzer), run by fuzz/run_fuzz.sh;
#   otherwise (g++, the normal build): a plain executable whose main() (replay_main.cc) runs the
#   input function over every file of corpus/<name>/ and regressions/<name>/, registered with
#   ctest as fuzz_<name>, so the normal suite replays the seeds and every crash ever found.
# bandit_fuzzer(<name> <libraries...>)
function(bandit_fuzzer name)
  set(target ${name}_fuzzer)
  add_executable(${target} ${name}_fuzzer.cc)
  target_include_directories(${target} PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(${target} PRIVATE ${ARGN})
  if(BANDIT_FUZZ)
    target_link_options(${target} PRIVATE -fsanitize=fuzzer)
  else()
    target_sources(${target} PRIVATE replay_main.cc)
    if(BANDIT_BUILD_TESTS)
      add_test(NAME fuzz_${name} COMMAND ${target}
        ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${target} ${CMAKE_CURRENT_SOURCE_DIR}/regressions/${target})
      bandit_test_timeout(timeout 300)
      set_tests_properties(fuzz_${name} PROPERTIES LABELS fuzz TIMEOUT ${timeout})
    endif()
  endif()
endfunction()

bandit_fuzzer(request_validation spec)
bandit_fuzzer(core server_core)
bandit_fuzzer(posterior bandit)
bandit_fuzzer(model_snapshot model_snapshot)
bandit_fuzzer(obd_reader replay)
bandit_fuzzer(dsjson_reader replay)
bandit_fuzzer(decision_log_reader replay)
bandit_fuzzer(line_reader replay)
