// A RocksDB environment for tests that fails file I/O on demand: random-access reads of SST
// files, appends to writable files (WAL, SST, MANIFEST) with an I/O error or "no space", and
// syncs. Everything else (and everything while no fault is on) goes to the default file system.
//
//   testutil::FaultInjectionEnv faults;
//   storage::StoreOptions options{.path = dir};
//   options.env = faults.env();
//   auto store = storage::Store::Open(options);
//   faults.FailWrites(testutil::WriteFault::kIOError);   // commits now fail
//   faults.ClearFaults();                                // and the disk is healthy again
//
// Contract:
//   - A fault applies to every I/O call that starts after the setter returns, including calls on
//     files opened before it (file wrappers consult the shared flags on every call), and stops
//     for calls that start after it is switched off. An injected failure changes nothing on disk:
//     a failed append writes no byte, a failed read returns no data, a failed sync does not sync.
//   - FailSstReads: Read / MultiRead / ReadAsync on random-access files whose name ends in ".sst"
//     return IOStatus::IOError. Sequential reads (WAL and MANIFEST replay at open) and reads
//     served from RocksDB's block cache are not affected.
//   - FailWrites: Append / PositionedAppend on every writable file return IOStatus::IOError
//     (kIOError) or IOStatus::NoSpace (kNoSpace, i.e. ENOSPC). Creating, closing, renaming and
//     deleting files still work; the failure lands on the first append, as it does on a full or
//     failing disk with RocksDB's buffered writers.
//   - FailSyncs: Sync / Fsync / RangeSync on writable files return IOStatus::IOError.
//   - Each injected failure increments its counter; counters are never reset by ClearFaults.
//
// Threading: every method may be called from any thread at any time, concurrently with RocksDB's
// foreground and background threads using env() (flags and counters are std::atomic).
// Lifetime: the FaultInjectionEnv must outlive every DB (and storage::Store) opened with env().
#ifndef TESTS_TESTUTIL_FAULT_ENV_H_
#define TESTS_TESTUTIL_FAULT_ENV_H_

#include <cstdint>
#include <memory>

namespace rocksdb {
class Env;
}  // namespace rocksdb

namespace testutil {

enum class WriteFault {
  kNone,     // appends succeed
  kIOError,  // appends fail with IOStatus::IOError
  kNoSpace,  // appends fail with IOStatus::NoSpace (ENOSPC)
};

// Atomic switches and counters (defined in fault_env.cc).
struct FaultState;

class FaultInjectionEnv {
 public:
  // Wraps rocksdb::FileSystem::Default() (and Env::Default()'s clock and threads). No fault is on.
  FaultInjectionEnv();
  ~FaultInjectionEnv();
  FaultInjectionEnv(const FaultInjectionEnv&) = delete;
  FaultInjectionEnv& operator=(const FaultInjectionEnv&) = delete;

  // The environment to put in rocksdb::Options::env / storage::StoreOptions::env. Owned here.
  rocksdb::Env* env() const { return env_.get(); }

  void FailSstReads(bool on);
  void FailWrites(WriteFault fault);
  void FailSyncs(bool on);
  // Switches every fault off ("the fault clears").
  void ClearFaults();

  // Failures injected so far, per kind.
  int64_t read_faults() const;
  int64_t write_faults() const;
  int64_t sync_faults() const;

 private:
  std::shared_ptr<FaultState> state_;  // shared with the file system and its file wrappers
  std::unique_ptr<rocksdb::Env> env_;
};

}  // namespace testutil

#endif  // TESTS_TESTUTIL_FAULT_ENV_H_
