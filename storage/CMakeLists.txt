# RocksDB-backed state: models, arm posteriors, pending decisions, event log, decision log.
# Its records are its own (storage_proto); it knows neither the API messages nor gRPC.
add_library(storage STATIC store.cc)
bandit_module(storage storage)
target_link_libraries(storage PUBLIC bandit storage_proto RocksDB::rocksdb-shared absl::status
  absl::statusor absl::strings absl::synchronization)
