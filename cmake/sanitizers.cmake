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
    endif()
  endforeach()
  get_property(subdirs DIRECTORY ${dir} PROPERTY SUBDIRECTORIES)
  foreach(d ${subdirs})
    bandit_sanitizer_hooks(${d})
  endforeach()
endfunction()
