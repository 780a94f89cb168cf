// storage::Store over a failing disk (testutil::FaultInjectionEnv) and over damaged files: which
// status each failure surfaces as, that reads keep working while writes fail, that a failed
// commit leaves no trace, what it takes to write again once the fault clears, and that a
// corrupted SST or WAL is reported as DATA_LOSS rather than served.
//
// What RocksDB 7.8 does, as pinned below:
//   - A failed WAL append (I/O error or ENOSPC) fails the commit and puts the DB into a
//     background-error state: every later commit fails with UNAVAILABLE, even after the disk is
//     healthy again, until the DB is reopened (DB::Resume cannot clear an error raised on the
//     write path, and Store offers no Resume). Reads keep working throughout. Nothing of the
//     failed batch is visible before or after the reopen.
//   - A failed WAL sync (sync_writes) also fails the commit and needs a reopen, but the batch
//     had already reached the OS: after the reopen it may be there (in full, never in part).
//     A failed synced commit means "outcome unknown", not "not written".
//   - A failed SST read surfaces as UNAVAILABLE (never as an absent arm); it succeeds once the
//     fault clears, on the same open Store.
//   - A corrupted data block surfaces as DATA_LOSS on the first read of it; a corrupted SST
//     footer fails Store::Open with DATA_LOSS.
//   - A corrupted WAL record is NOT reported: Store::Open keeps RocksDB's default
//     kPointInTimeRecovery, which stops replay at the damage and opens OK without the later
//     (acknowledged) commits. Pinned as today's behaviour; the DATA_LOSS contract is a disabled
//     test until Store::Open chooses a recovery mode that reports it.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <rocksdb/db.h>
#include <rocksdb/options.h>

#include <Eigen/Core>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "storage/store.h"
#include "tests/testutil/fault_env.h"
#include "tests/testutil/status_matchers.h"

namespace storage {
namespace {

using ::testing::_;
using ::testutil::FaultInjectionEnv;
using ::testutil::IsOk;
using ::testutil::StatusIs;
using ::testutil::WriteFault;

constexpr uint64_t kModel = 3;
constexpr int kWalCommits = 20;

// A posterior with a few observations; `scale` makes each one distinct.
bandit::Posterior MakePosterior(double scale) {
  bandit::Posterior p(3, bandit::PosteriorOptions());
  for (int i = 0; i < 4; ++i) p.Update(Eigen::Vector3d(1.0, scale * i, -0.5 * i), scale, 1.0, i);
  return p;
}

// The stored state of a posterior is its encoding (raw doubles), so equal state means equal bytes.
std::string Bytes(const bandit::Posterior& p) { return p.Encode(); }

std::vector<std::filesystem::path> FilesEndingIn(const std::string& dir, const std::string& ext) {
  std::vector<std::filesystem::path> out;
  for (const auto& entry : std::filesystem::directory_iterator(dir)) {
    if (entry.path().extension() == ext) out.push_back(entry.path());
  }
  return out;
}

// XORs `n` bytes of `path` starting at `offset` (from the end if negative) with 0xFF.
void FlipBytes(const std::filesystem::path& path, int64_t offset, int n) {
  const int64_t size = static_cast<int64_t>(std::filesystem::file_size(path));
  const int64_t at = offset >= 0 ? offset : size + offset;
  ASSERT_GE(at, 0) << path;
  ASSERT_LE(at + n, size) << path;
  std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
  ASSERT_TRUE(f.good()) << path;
  std::string buf(n, '\0');
  f.seekg(at);
  f.read(buf.data(), n);
  for (char& c : buf) c = static_cast<char>(c ^ 0xFF);
  f.seekp(at);
  f.write(buf.data(), n);
  ASSERT_TRUE(f.good()) << path;
}

class FaultInjectionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/fault_injection_test-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    root_ = tmpl;
    path_ = root_ + "/db";
  }
  void TearDown() override {
    store_.reset();
    std::error_code ec;
    std::filesystem::remove_all(root_, ec);
  }

  absl::Status Open(bool sync_writes = false) {
    store_.reset();
    StoreOptions options;
    options.path = path_;
    options.sync_writes = sync_writes;
    options.env = faults_.env();
    absl::StatusOr<std::unique_ptr<Store>> s = Store::Open(options);
    if (!s.ok()) return s.status();
    store_ = *std::move(s);
    return absl::OkStatus();
  }
  void Close() { store_.reset(); }

  // Moves everything into SST files: opens the closed directory with RocksDB directly (default
  // env, no faults) and flushes every column family.
  void FlushToSst() {
    ASSERT_EQ(store_, nullptr) << "close the Store first";
    std::vector<std::string> names;
    ASSERT_TRUE(rocksdb::DB::ListColumnFamilies(rocksdb::DBOptions(), path_, &names).ok());
    std::vector<rocksdb::ColumnFamilyDescriptor> cfs;
    for (const std::string& name : names) cfs.emplace_back(name, rocksdb::ColumnFamilyOptions());
    std::vector<rocksdb::ColumnFamilyHandle*> handles;
    rocksdb::DB* raw = nullptr;
    rocksdb::Status s = rocksdb::DB::Open(rocksdb::DBOptions(), path_, cfs, &handles, &raw);
    ASSERT_TRUE(s.ok()) << s.ToString();
    std::unique_ptr<rocksdb::DB> db(raw);
    s = db->Flush(rocksdb::FlushOptions(), handles);
    EXPECT_TRUE(s.ok()) << s.ToString();
    for (rocksdb::ColumnFamilyHandle* h : handles) db->DestroyColumnFamilyHandle(h);
    s = db->Close();
    EXPECT_TRUE(s.ok()) << s.ToString();
    EXPECT_FALSE(FilesEndingIn(path_, ".sst").empty()) << "the flush wrote no SST";
  }

  absl::Status PutArm(const std::string& arm, const bandit::Posterior& p) {
    Batch b = store_->NewBatch();
    b.PutArm(kModel, arm, p);
    return store_->Commit(b);
  }
  // A batch of two arms: both or neither may ever be visible.
  absl::Status PutArmPair(const std::string& a, const std::string& b, const bandit::Posterior& p) {
    Batch batch = store_->NewBatch();
    batch.PutArm(kModel, a, p);
    batch.PutArm(kModel, b, p);
    return store_->Commit(batch);
  }

  // The stored encoding of an arm, "" when absent; fails the test on a read error.
  std::string Arm(const std::string& arm) {
    absl::StatusOr<std::optional<bandit::Posterior>> got = store_->GetArm(kModel, arm);
    EXPECT_THAT(got, IsOk()) << "GetArm(" << arm << ")";
    if (!got.ok() || !got->has_value()) return "";
    return Bytes(**got);
  }

  // Commits wal-0 .. wal-<kWalCommits - 1> (one arm each, MakePosterior(i)), closes the Store
  // and flips a byte in the middle of the WAL, inside a record.
  void CorruptWal() {
    ASSERT_THAT(Open(), IsOk());
    for (int i = 0; i < kWalCommits; ++i) {
      ASSERT_THAT(PutArm("wal-" + std::to_string(i), MakePosterior(i)), IsOk());
    }
    Close();  // with the WAL on, closing does not flush: the commits live only in the WAL
    ASSERT_TRUE(FilesEndingIn(path_, ".sst").empty()) << "the commits were flushed";
    std::filesystem::path wal;
    for (const auto& w : FilesEndingIn(path_, ".log")) {
      if (wal.empty() || std::filesystem::file_size(w) > std::filesystem::file_size(wal)) wal = w;
    }
    ASSERT_FALSE(wal.empty()) << "no WAL in " << path_;
    const int64_t size = static_cast<int64_t>(std::filesystem::file_size(wal));
    ASSERT_GT(size, 1000) << wal;
    ASSERT_NO_FATAL_FAILURE(FlipBytes(wal, size / 2, 1));
  }

  FaultInjectionEnv faults_;  // declared first: outlives the store
  std::string root_;
  std::string path_;
  std::unique_ptr<Store> store_;
};

// (1) and (3): a commit while appends fail, with an I/O error or ENOSPC, and what it takes to
// write again.
class WriteFaultTest : public FaultInjectionTest,
                       public ::testing::WithParamInterface<WriteFault> {};

TEST_P(WriteFaultTest, FailedCommitIsUnavailableReadsWorkAndReopenRecovers) {
  const bandit::Posterior before = MakePosterior(1.0), during = MakePosterior(2.0),
                          after = MakePosterior(3.0);
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("before", before), IsOk());

  faults_.FailWrites(GetParam());
  EXPECT_THAT(PutArmPair("during-a", "during-b", during),
              StatusIs(absl::StatusCode::kUnavailable, _));
  EXPECT_GT(faults_.write_faults(), 0);
  // Reads keep working, and the failed batch is not visible.
  EXPECT_EQ(Arm("before"), Bytes(before));
  EXPECT_EQ(Arm("during-a"), "");
  EXPECT_EQ(Arm("during-b"), "");

  faults_.ClearFaults();
  // The same Store stays read-only: the error was raised on the write path, which RocksDB does
  // not resume from. If this starts passing (a RocksDB upgrade), the server may keep its Store.
  const absl::Status same_store = PutArm("after", after);
  std::cout << "[fault] commit on the same Store after the fault cleared: " << same_store
            << std::endl;
  EXPECT_THAT(same_store, StatusIs(absl::StatusCode::kUnavailable, _));
  EXPECT_EQ(Arm("before"), Bytes(before));

  // A new Open recovers: commits work, what was committed before the fault is there, nothing of
  // the failed batch is.
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("after", after), IsOk());
  EXPECT_EQ(Arm("before"), Bytes(before));
  EXPECT_EQ(Arm("after"), Bytes(after));
  EXPECT_EQ(Arm("during-a"), "");
  EXPECT_EQ(Arm("during-b"), "");
  // And it all survives another reopen.
  ASSERT_THAT(Open(), IsOk());
  EXPECT_EQ(Arm("before"), Bytes(before));
  EXPECT_EQ(Arm("after"), Bytes(after));
  EXPECT_EQ(Arm("during-a"), "");
  EXPECT_EQ(Arm("during-b"), "");
}

INSTANTIATE_TEST_SUITE_P(Faults, WriteFaultTest,
                         ::testing::Values(WriteFault::kIOError, WriteFault::kNoSpace),
                         [](const ::testing::TestParamInfo<WriteFault>& info) {
                           return std::string(info.param == WriteFault::kIOError ? "IOError"
                                                                                 : "NoSpace");
                         });

TEST_F(FaultInjectionTest, FailedSyncIsUnavailableAndTheBatchIsAllOrNothingAfterReopen) {
  const bandit::Posterior before = MakePosterior(1.0), during = MakePosterior(2.0),
                          after = MakePosterior(3.0);
  ASSERT_THAT(Open(/*sync_writes=*/true), IsOk());
  ASSERT_THAT(PutArm("before", before), IsOk());

  faults_.FailSyncs(true);
  EXPECT_THAT(PutArmPair("during-a", "during-b", during),
              StatusIs(absl::StatusCode::kUnavailable, _));
  EXPECT_GT(faults_.sync_faults(), 0);
  EXPECT_EQ(Arm("before"), Bytes(before));
  EXPECT_EQ(Arm("during-a"), "");

  faults_.ClearFaults();
  ASSERT_THAT(Open(/*sync_writes=*/true), IsOk());
  ASSERT_THAT(PutArm("after", after), IsOk());
  EXPECT_EQ(Arm("before"), Bytes(before));
  EXPECT_EQ(Arm("after"), Bytes(after));
  // The unsynced batch reached the OS, so the reopen may replay it: all of it or none of it.
  const std::string a = Arm("during-a"), b = Arm("during-b");
  std::cout << "[fault] batch whose sync failed, after reopen: "
            << (a.empty() ? "absent" : "present") << std::endl;
  EXPECT_EQ(a, b) << "half of a batch is visible";
  if (!a.empty()) {
    EXPECT_EQ(a, Bytes(during));
  }
}

TEST_F(FaultInjectionTest, FailedSstReadIsUnavailableNotAbsent) {
  const bandit::Posterior p = MakePosterior(1.5);
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("flushed", p), IsOk());
  Close();
  ASSERT_NO_FATAL_FAILURE(FlushToSst());
  ASSERT_THAT(Open(), IsOk());  // a fresh block cache: the arm's block is read from the SST

  faults_.FailSstReads(true);
  EXPECT_THAT(store_->GetArm(kModel, "flushed"), StatusIs(absl::StatusCode::kUnavailable, _));
  EXPECT_GT(faults_.read_faults(), 0);

  faults_.ClearFaults();
  EXPECT_EQ(Arm("flushed"), Bytes(p)) << "the read does not recover on the same Store";
}

TEST_F(FaultInjectionTest, CorruptSstDataBlockIsDataLossOnRead) {
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("flushed", MakePosterior(1.0)), IsOk());
  Close();
  ASSERT_NO_FATAL_FAILURE(FlushToSst());
  // Every SST's first data block starts at offset 0; the arm's is among them.
  for (const auto& sst : FilesEndingIn(path_, ".sst"))
    ASSERT_NO_FATAL_FAILURE(FlipBytes(sst, 8, 4));

  // Open reads only the footer, index and properties; the damaged block is found when read.
  ASSERT_THAT(Open(), IsOk());
  EXPECT_THAT(store_->GetArm(kModel, "flushed"), StatusIs(absl::StatusCode::kDataLoss, _));
}

TEST_F(FaultInjectionTest, CorruptSstFooterIsDataLossOnOpen) {
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("flushed", MakePosterior(1.0)), IsOk());
  Close();
  ASSERT_NO_FATAL_FAILURE(FlushToSst());
  for (const auto& sst : FilesEndingIn(path_, ".sst"))
    ASSERT_NO_FATAL_FAILURE(FlipBytes(sst, -8, 8));
  EXPECT_THAT(Open(), StatusIs(absl::StatusCode::kDataLoss, _));
}

// RocksDB can see the damage: opened with WALRecoveryMode::kAbsoluteConsistency it reports
// Corruption for the same files. (kTolerateCorruptedTailRecords, tried too, opens them without an
// error: it takes a record it cannot read in the last WAL for a torn tail.)
TEST_F(FaultInjectionTest, CorruptWalRecordIsCorruptionUnderAbsoluteConsistencyRecovery) {
  ASSERT_NO_FATAL_FAILURE(CorruptWal());
  std::vector<std::string> names;
  ASSERT_TRUE(rocksdb::DB::ListColumnFamilies(rocksdb::DBOptions(), path_, &names).ok());
  std::vector<rocksdb::ColumnFamilyDescriptor> cfs;
  for (const std::string& name : names) cfs.emplace_back(name, rocksdb::ColumnFamilyOptions());
  rocksdb::DBOptions options;
  options.wal_recovery_mode = rocksdb::WALRecoveryMode::kAbsoluteConsistency;
  std::vector<rocksdb::ColumnFamilyHandle*> handles;
  rocksdb::DB* raw = nullptr;
  const rocksdb::Status s = rocksdb::DB::OpenForReadOnly(options, path_, cfs, &handles, &raw);
  std::unique_ptr<rocksdb::DB> db(raw);
  for (rocksdb::ColumnFamilyHandle* h : handles) db->DestroyColumnFamilyHandle(h);
  EXPECT_TRUE(s.IsCorruption()) << s.ToString();
}

// What Store::Open does today: RocksDB's default WALRecoveryMode::kPointInTimeRecovery stops
// replay at the damaged record and opens without an error, so the commits after it (which were
// acknowledged) are silently gone. What survives is a prefix of the commit order, each batch
// intact. DISABLED_CorruptWalRecordIsDataLossOnOpen below is the contract we want instead.
TEST_F(FaultInjectionTest, CorruptWalRecordTodayOpensWithOnlyThePrefixBeforeIt) {
  ASSERT_NO_FATAL_FAILURE(CorruptWal());
  ASSERT_THAT(Open(), IsOk());
  int present = 0;
  bool gap = false;
  for (int i = 0; i < kWalCommits; ++i) {
    const std::string got = Arm("wal-" + std::to_string(i));
    if (got.empty()) {
      gap = true;
      continue;
    }
    EXPECT_FALSE(gap) << "wal-" << i << " survived although an earlier commit did not";
    EXPECT_EQ(got, Bytes(MakePosterior(i))) << "wal-" << i;
    ++present;
  }
  std::cout << "[fault] commits left after a corrupt WAL record: " << present << " of "
            << kWalCommits << " (Open reported OK)" << std::endl;
  EXPECT_LT(present, kWalCommits) << "the flipped byte did not damage a record";
}

// The contract storage/store.h states for a damaged WAL. Fails at the time of writing (see the
// test above); enable it when Store::Open picks a WAL recovery mode that reports the damage
// (kAbsoluteConsistency does, at the price of also refusing a torn tail after a power loss).
TEST_F(FaultInjectionTest, DISABLED_CorruptWalRecordIsDataLossOnOpen) {
  ASSERT_NO_FATAL_FAILURE(CorruptWal());
  EXPECT_THAT(Open(), StatusIs(absl::StatusCode::kDataLoss, _));
}

}  // namespace
}  // namespace storage
