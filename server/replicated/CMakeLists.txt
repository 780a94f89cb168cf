# The replicated event log (server/replicated/README.md).
#
# replicated_log_clock: the deterministic verdict and expiry state machine, a pure function of
# the ordered log (Abseil only; always built).
# Include root: only "server/replicated/..." headers are reachable through these targets (the
# layering rule of bandit_module in the top-level CMakeLists, for a nested folder).
set(replicated_root ${CMAKE_BINARY_DIR}/include/server_replicated)
if(NOT EXISTS ${replicated_root}/server/replicated)
  file(MAKE_DIRECTORY ${replicated_root}/server)
  file(CREATE_LINK ${CMAKE_CURRENT_SOURCE_DIR} ${replicated_root}/server/replicated SYMBOLIC)
endif()

add_library(replicated_log_clock STATIC log_clock.cc)
target_include_directories(replicated_log_clock PUBLIC ${replicated_root})
target_link_libraries(replicated_log_clock PUBLIC absl::status absl::statusor absl::strings
  absl::flat_hash_map)

# replicated_import_chunks: reassembly of ImportModel chunks (import_chunks.h), a pure function
# of the stream (Abseil only; always built, unit-tested without NATS).
add_library(replicated_import_chunks STATIC import_chunks.cc)
target_include_directories(replicated_import_chunks PUBLIC ${replicated_root})
target_link_libraries(replicated_import_chunks PUBLIC absl::status absl::statusor
  PRIVATE absl::strings)

# bandit_replicated: the JetStream client, on the NATS C client (Debian: libnats-dev, found by
# pkg-config as PkgConfig::NATS in the top-level CMakeLists, which sets BANDIT_HAVE_NATS).
# Built only when it is found.
if(BANDIT_HAVE_NATS)
  add_library(bandit_replicated STATIC jetstream_client.cc)
  target_include_directories(bandit_replicated PUBLIC ${replicated_root})
  target_link_libraries(bandit_replicated PUBLIC absl::status absl::statusor absl::time
    absl::synchronization PRIVATE PkgConfig::NATS absl::strings)
  # bandit_replica: bandit-server as one replica on the JetStream log (replica.h): the core's
  # SharedLog, the applier and the ticker. bandit-server links it and defines BANDIT_HAVE_NATS.
  add_library(bandit_replica STATIC replica.cc)
  target_link_libraries(bandit_replica PUBLIC server_core bandit_replicated
    replicated_import_chunks PRIVATE absl::strings
    absl::str_format absl::time)
  target_link_libraries(bandit-server PRIVATE bandit_replica)
  target_compile_definitions(bandit-server PRIVATE BANDIT_HAVE_NATS=1)
  # What the JetStream log costs against a running cluster (deploy/nats/README.md).
  add_executable(jetstream_load jetstream_load.cc)
  target_link_libraries(jetstream_load PRIVATE bandit_replicated PkgConfig::NATS absl::flags
    absl::flags_parse absl::strings absl::time Threads::Threads)
endif()
