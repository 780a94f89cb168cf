# RocksDB-backed state: models, arm posteriors, pending decisions, event log, decision log.
add_library(storage STATIC store.cc)
target_include_directories(storage PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(storage PUBLIC bandit bandit_proto RocksDB::rocksdb-shared absl::status absl::statusor absl::strings)
