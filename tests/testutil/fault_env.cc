#include "tests/testutil/fault_env.h"

#include <rocksdb/env.h>
#include <rocksdb/file_system.h>
#include <rocksdb/io_status.h>

#include <atomic>
#include <functional>
#include <memory>
#include <string>
#include <utility>

namespace testutil {

struct FaultState {
  std::atomic<bool> fail_sst_reads{false};
  std::atomic<WriteFault> write_fault{WriteFault::kNone};
  std::atomic<bool> fail_syncs{false};
  std::atomic<int64_t> read_faults{0};
  std::atomic<int64_t> write_faults{0};
  std::atomic<int64_t> sync_faults{0};
};

namespace {

bool EndsWith(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

// Fails reads while FaultState::fail_sst_reads is on. Every read path (Read, MultiRead,
// ReadAsync) goes through Read, so none can bypass the fault.
class FaultyRandomAccessFile : public rocksdb::FSRandomAccessFileOwnerWrapper {
 public:
  FaultyRandomAccessFile(std::unique_ptr<rocksdb::FSRandomAccessFile> file, std::string name,
                         std::shared_ptr<FaultState> state)
      : FSRandomAccessFileOwnerWrapper(std::move(file)),
        name_(std::move(name)),
        state_(std::move(state)) {}

  rocksdb::IOStatus Read(uint64_t offset, size_t n, const rocksdb::IOOptions& options,
                         rocksdb::Slice* result, char* scratch,
                         rocksdb::IODebugContext* dbg) const override {
    if (state_->fail_sst_reads.load()) {
      state_->read_faults.fetch_add(1);
      *result = rocksdb::Slice();
      return rocksdb::IOStatus::IOError("injected read fault", name_);
    }
    return FSRandomAccessFileOwnerWrapper::Read(offset, n, options, result, scratch, dbg);
  }

  rocksdb::IOStatus MultiRead(rocksdb::FSReadRequest* reqs, size_t num_reqs,
                              const rocksdb::IOOptions& options,
                              rocksdb::IODebugContext* dbg) override {
    // As FSRandomAccessFile's default: one Read per request, the status in the request.
    for (size_t i = 0; i < num_reqs; ++i) {
      reqs[i].status =
          Read(reqs[i].offset, reqs[i].len, options, &reqs[i].result, reqs[i].scratch, dbg);
    }
    return rocksdb::IOStatus::OK();
  }

  rocksdb::IOStatus ReadAsync(rocksdb::FSReadRequest& req, const rocksdb::IOOptions& options,
                              std::function<void(const rocksdb::FSReadRequest&, void*)> cb,
                              void* cb_arg, void** /*io_handle*/,
                              rocksdb::IOHandleDeleter* /*del_fn*/,
                              rocksdb::IODebugContext* dbg) override {
    // As FSRandomAccessFile's default: a synchronous Read, then the callback.
    req.status = Read(req.offset, req.len, options, &req.result, req.scratch, dbg);
    cb(req, cb_arg);
    return rocksdb::IOStatus::OK();
  }

 private:
  const std::string name_;
  const std::shared_ptr<FaultState> state_;
};

// Fails appends while FaultState::write_fault is set and syncs while fail_syncs is on.
class FaultyWritableFile : public rocksdb::FSWritableFileOwnerWrapper {
 public:
  FaultyWritableFile(std::unique_ptr<rocksdb::FSWritableFile> file, std::string name,
                     std::shared_ptr<FaultState> state)
      : FSWritableFileOwnerWrapper(std::move(file)),
        name_(std::move(name)),
        state_(std::move(state)) {}

  rocksdb::IOStatus Append(const rocksdb::Slice& data, const rocksdb::IOOptions& options,
                           rocksdb::IODebugContext* dbg) override {
    if (rocksdb::IOStatus s = InjectedWriteFault(); !s.ok()) return s;
    return FSWritableFileOwnerWrapper::Append(data, options, dbg);
  }
  rocksdb::IOStatus Append(const rocksdb::Slice& data, const rocksdb::IOOptions& options,
                           const rocksdb::DataVerificationInfo& info,
                           rocksdb::IODebugContext* dbg) override {
    if (rocksdb::IOStatus s = InjectedWriteFault(); !s.ok()) return s;
    return FSWritableFileOwnerWrapper::Append(data, options, info, dbg);
  }
  rocksdb::IOStatus PositionedAppend(const rocksdb::Slice& data, uint64_t offset,
                                     const rocksdb::IOOptions& options,
                                     rocksdb::IODebugContext* dbg) override {
    if (rocksdb::IOStatus s = InjectedWriteFault(); !s.ok()) return s;
    return FSWritableFileOwnerWrapper::PositionedAppend(data, offset, options, dbg);
  }
  rocksdb::IOStatus PositionedAppend(const rocksdb::Slice& data, uint64_t offset,
                                     const rocksdb::IOOptions& options,
                                     const rocksdb::DataVerificationInfo& info,
                                     rocksdb::IODebugContext* dbg) override {
    if (rocksdb::IOStatus s = InjectedWriteFault(); !s.ok()) return s;
    return FSWritableFileOwnerWrapper::PositionedAppend(data, offset, options, info, dbg);
  }

  rocksdb::IOStatus Sync(const rocksdb::IOOptions& options, rocksdb::IODebugContext* dbg) override {
    if (rocksdb::IOStatus s = InjectedSyncFault(); !s.ok()) return s;
    return FSWritableFileOwnerWrapper::Sync(options, dbg);
  }
  rocksdb::IOStatus Fsync(const rocksdb::IOOptions& options,
                          rocksdb::IODebugContext* dbg) override {
    if (rocksdb::IOStatus s = InjectedSyncFault(); !s.ok()) return s;
    return FSWritableFileOwnerWrapper::Fsync(options, dbg);
  }
  rocksdb::IOStatus RangeSync(uint64_t offset, uint64_t nbytes, const rocksdb::IOOptions& options,
                              rocksdb::IODebugContext* dbg) override {
    if (rocksdb::IOStatus s = InjectedSyncFault(); !s.ok()) return s;
    return FSWritableFileOwnerWrapper::RangeSync(offset, nbytes, options, dbg);
  }

 private:
  rocksdb::IOStatus InjectedWriteFault() const {
    switch (state_->write_fault.load()) {
      case WriteFault::kNone:
        return rocksdb::IOStatus::OK();
      case WriteFault::kIOError:
        state_->write_faults.fetch_add(1);
        return rocksdb::IOStatus::IOError("injected write fault", name_);
      case WriteFault::kNoSpace:
        state_->write_faults.fetch_add(1);
        return rocksdb::IOStatus::NoSpace("injected ENOSPC", name_);
    }
    return rocksdb::IOStatus::OK();
  }
  rocksdb::IOStatus InjectedSyncFault() const {
    if (!state_->fail_syncs.load()) return rocksdb::IOStatus::OK();
    state_->sync_faults.fetch_add(1);
    return rocksdb::IOStatus::IOError("injected sync fault", name_);
  }

  const std::string name_;
  const std::shared_ptr<FaultState> state_;
};

// Wraps every random-access file of an SST and every writable file in the faulty wrappers above.
class FaultInjectionFileSystem : public rocksdb::FileSystemWrapper {
 public:
  FaultInjectionFileSystem(std::shared_ptr<rocksdb::FileSystem> target,
                           std::shared_ptr<FaultState> state)
      : FileSystemWrapper(std::move(target)), state_(std::move(state)) {}

  static const char* kClassName() { return "BanditTestFaultInjectionFileSystem"; }
  const char* Name() const override { return kClassName(); }

  rocksdb::IOStatus NewRandomAccessFile(const std::string& fname,
                                        const rocksdb::FileOptions& options,
                                        std::unique_ptr<rocksdb::FSRandomAccessFile>* result,
                                        rocksdb::IODebugContext* dbg) override {
    rocksdb::IOStatus s = target()->NewRandomAccessFile(fname, options, result, dbg);
    if (s.ok() && EndsWith(fname, ".sst")) {
      *result = std::make_unique<FaultyRandomAccessFile>(std::move(*result), fname, state_);
    }
    return s;
  }

  rocksdb::IOStatus NewWritableFile(const std::string& fname, const rocksdb::FileOptions& options,
                                    std::unique_ptr<rocksdb::FSWritableFile>* result,
                                    rocksdb::IODebugContext* dbg) override {
    return Wrap(fname, target()->NewWritableFile(fname, options, result, dbg), result);
  }
  rocksdb::IOStatus ReopenWritableFile(const std::string& fname,
                                       const rocksdb::FileOptions& options,
                                       std::unique_ptr<rocksdb::FSWritableFile>* result,
                                       rocksdb::IODebugContext* dbg) override {
    return Wrap(fname, target()->ReopenWritableFile(fname, options, result, dbg), result);
  }
  rocksdb::IOStatus ReuseWritableFile(const std::string& fname, const std::string& old_fname,
                                      const rocksdb::FileOptions& options,
                                      std::unique_ptr<rocksdb::FSWritableFile>* result,
                                      rocksdb::IODebugContext* dbg) override {
    return Wrap(fname, target()->ReuseWritableFile(fname, old_fname, options, result, dbg), result);
  }

 private:
  rocksdb::IOStatus Wrap(const std::string& fname, rocksdb::IOStatus s,
                         std::unique_ptr<rocksdb::FSWritableFile>* result) {
    if (s.ok()) *result = std::make_unique<FaultyWritableFile>(std::move(*result), fname, state_);
    return s;
  }

  const std::shared_ptr<FaultState> state_;
};

}  // namespace

FaultInjectionEnv::FaultInjectionEnv() : state_(std::make_shared<FaultState>()) {
  env_ = rocksdb::NewCompositeEnv(
      std::make_shared<FaultInjectionFileSystem>(rocksdb::FileSystem::Default(), state_));
}

FaultInjectionEnv::~FaultInjectionEnv() = default;

void FaultInjectionEnv::FailSstReads(bool on) { state_->fail_sst_reads.store(on); }
void FaultInjectionEnv::FailWrites(WriteFault fault) { state_->write_fault.store(fault); }
void FaultInjectionEnv::FailSyncs(bool on) { state_->fail_syncs.store(on); }

void FaultInjectionEnv::ClearFaults() {
  state_->fail_sst_reads.store(false);
  state_->write_fault.store(WriteFault::kNone);
  state_->fail_syncs.store(false);
}

int64_t FaultInjectionEnv::read_faults() const { return state_->read_faults.load(); }
int64_t FaultInjectionEnv::write_faults() const { return state_->write_faults.load(); }
int64_t FaultInjectionEnv::sync_faults() const { return state_->sync_faults.load(); }

}  // namespace testutil
