// storage::Store over a failing disk (testutil::FaultInjectionEnv) and over damaged files: which
// status each failure surfaces as, that reads keep working while writes fail, that a failed
// commit leaves no trace, that the same Store writes again once the fault clears (DB::Resume, no
// reopen), that every failure is reported to StoreOptions::on_fault by kind, and that a
// corrupted SST or WAL is reported as DATA_LOSS naming the file rather than served, while the
// torn tail a crash leaves still opens.
//
// What RocksDB 7.8 does under the Store's options, as pinned below:
//   - A failed WAL append (I/O error or ENOSPC) fails the commit and stops writes (a background
//     error); further commits fail with UNAVAILABLE while the fault lasts (each first tries
//     DB::Resume, which fails too). Reads keep working. Once the fault clears the next commit
//     resumes and succeeds on the same Store. Nothing of a failed batch is ever visible.
//   - A failed WAL sync (sync_writes) is the same, but the batch had already reached the OS:
//     "outcome unknown". Printed and checked all-or-nothing.
//   - A failed SST read surfaces as UNAVAILABLE (never as an absent arm); it succeeds once the
//     fault clears.
//   - A corrupted data block fails Open (verify_checksums_on_open), or is found by the
//     background pass after Open (which then refuses commits), or, with both checks off, fails
//     the first read of it, as DATA_LOSS naming the .sst file; a corrupted footer fails Open.
//   - A corrupted WAL record fails Open with DATA_LOSS naming the .log file
//     (kTolerateCorruptedTailRecords); a WAL cut in the middle of its last record opens with
//     every commit before it.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <rocksdb/db.h>
#include <rocksdb/options.h>

#include <Eigen/Core>
#include <atomic>
#include <functional>
#include <iterator>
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
using ::testing::HasSubstr;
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

// Counts StoreOptions::on_fault reports by kind (any thread).
struct FaultLog {
  std::atomic<int> counts[5] = {};
  std::function<void(StoreFault)> Hook() {
    return [this](StoreFault f) { counts[static_cast<int>(f)].fetch_add(1); };
  }
  int operator[](StoreFault f) const { return counts[static_cast<int>(f)].load(); }
};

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

  absl::Status Open(bool sync_writes = false, bool verify_on_open = true,
                    bool verify_in_background = false) {
    store_.reset();
    StoreOptions options;
    options.path = path_;
    options.sync_writes = sync_writes;
    options.verify_checksums_on_open = verify_on_open;
    options.verify_checksums_in_background = verify_in_background;
    // A close leaves the commits in the WAL, as a crash does (the WAL tests damage it).
    options.flush_on_close = false;
    options.env = faults_.env();
    options.on_fault = faults_log_.Hook();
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

  // Commits wal-0 .. wal-<kWalCommits - 1> (one arm each, MakePosterior(i)) and closes the
  // Store; the commits live only in the WAL, returned in *wal.
  void WriteWal(std::filesystem::path* wal) {
    ASSERT_THAT(Open(), IsOk());
    for (int i = 0; i < kWalCommits; ++i) {
      ASSERT_THAT(PutArm("wal-" + std::to_string(i), MakePosterior(i)), IsOk());
    }
    Close();  // with the WAL on, closing does not flush
    ASSERT_TRUE(FilesEndingIn(path_, ".sst").empty()) << "the commits were flushed";
    for (const auto& w : FilesEndingIn(path_, ".log")) {
      if (wal->empty() || std::filesystem::file_size(w) > std::filesystem::file_size(*wal)) *wal = w;
    }
    ASSERT_FALSE(wal->empty()) << "no WAL in " << path_;
  }

  // Offset of the first occurrence of `needle` in the file, or -1.
  static int64_t Find(const std::filesystem::path& path, const std::string& needle) {
    std::ifstream in(path, std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    const size_t at = bytes.find(needle);
    return at == std::string::npos ? -1 : static_cast<int64_t>(at);
  }

  // Flips the first byte of `key` where it appears in the WAL: inside a record's payload (a
  // byte of a header could read as a record running past the end, which is a torn tail).
  static void FlipPayloadByte(const std::filesystem::path& wal, const std::string& key) {
    const int64_t at = Find(wal, key);
    ASSERT_GT(at, 0) << key << " not in " << wal;
    ASSERT_NO_FATAL_FAILURE(FlipBytes(wal, at, 1));
  }

  FaultInjectionEnv faults_;  // declared first: outlives the store
  FaultLog faults_log_;
  std::string root_;
  std::string path_;
  std::unique_ptr<Store> store_;
};

// A commit while appends fail, with an I/O error or ENOSPC, and the same Store writing again
// once the disk is healthy.
class WriteFaultTest : public FaultInjectionTest,
                       public ::testing::WithParamInterface<WriteFault> {};

TEST_P(WriteFaultTest, FailedCommitIsUnavailableReadsWorkAndTheSameStoreResumes) {
  const bandit::Posterior before = MakePosterior(1.0), during = MakePosterior(2.0),
                          after = MakePosterior(3.0);
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("before", before), IsOk());
  EXPECT_FALSE(store_->writes_stopped());

  faults_.FailWrites(GetParam());
  EXPECT_THAT(PutArmPair("during-a", "during-b", during),
              StatusIs(absl::StatusCode::kUnavailable, _));
  EXPECT_GT(faults_.write_faults(), 0);
  EXPECT_TRUE(store_->writes_stopped());
  // While the fault lasts every commit fails (its resume attempt fails first), and stays
  // UNAVAILABLE: retry later, not a verdict.
  EXPECT_THAT(PutArm("during-c", during), StatusIs(absl::StatusCode::kUnavailable, _));
  // Reads keep working, and the failed batches are not visible.
  EXPECT_EQ(Arm("before"), Bytes(before));
  EXPECT_EQ(Arm("during-a"), "");
  EXPECT_EQ(Arm("during-b"), "");
  EXPECT_EQ(Arm("during-c"), "");
  EXPECT_GE(faults_log_[StoreFault::kWriteFailed], 2);
  EXPECT_EQ(faults_log_[StoreFault::kResumed], 0);

  faults_.ClearFaults();
  // The same Store resumes on the next commit.
  EXPECT_THAT(PutArm("after", after), IsOk());
  EXPECT_FALSE(store_->writes_stopped());
  EXPECT_EQ(faults_log_[StoreFault::kResumed], 1);
  EXPECT_EQ(Arm("before"), Bytes(before));
  EXPECT_EQ(Arm("after"), Bytes(after));
  EXPECT_EQ(Arm("during-a"), "");
  EXPECT_EQ(Arm("during-b"), "");
  EXPECT_EQ(Arm("during-c"), "");
  // And it all survives a reopen.
  ASSERT_THAT(Open(), IsOk());
  EXPECT_EQ(Arm("before"), Bytes(before));
  EXPECT_EQ(Arm("after"), Bytes(after));
  EXPECT_EQ(Arm("during-a"), "");
  EXPECT_EQ(Arm("during-b"), "");
  EXPECT_EQ(Arm("during-c"), "");
}

INSTANTIATE_TEST_SUITE_P(Faults, WriteFaultTest,
                         ::testing::Values(WriteFault::kIOError, WriteFault::kNoSpace),
                         [](const ::testing::TestParamInfo<WriteFault>& info) {
                           return std::string(info.param == WriteFault::kIOError ? "IOError"
                                                                                 : "NoSpace");
                         });

TEST_F(FaultInjectionTest, FailedSyncIsUnavailableResumesAndTheBatchIsAllOrNothing) {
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
  EXPECT_GE(faults_log_[StoreFault::kWriteFailed], 1);

  faults_.ClearFaults();
  ASSERT_THAT(PutArm("after", after), IsOk());
  EXPECT_EQ(faults_log_[StoreFault::kResumed], 1);
  ASSERT_THAT(Open(/*sync_writes=*/true), IsOk());
  EXPECT_EQ(Arm("before"), Bytes(before));
  EXPECT_EQ(Arm("after"), Bytes(after));
  // The unsynced batch reached the OS, so a reopen may replay it: all of it or none of it.
  const std::string a = Arm("during-a"), b = Arm("during-b");
  std::cout << "[fault] batch whose sync failed, after resume and reopen: "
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
  EXPECT_GE(faults_log_[StoreFault::kReadFailed], 1);
  // Writes are not affected by a read fault.
  EXPECT_THAT(PutArm("written", p), IsOk());

  faults_.ClearFaults();
  EXPECT_EQ(Arm("flushed"), Bytes(p)) << "the read does not recover on the same Store";
}

TEST_F(FaultInjectionTest, CorruptSstDataBlockFailsOpenWithDataLossNamingTheFile) {
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("flushed", MakePosterior(1.0)), IsOk());
  Close();
  ASSERT_NO_FATAL_FAILURE(FlushToSst());
  const std::vector<std::filesystem::path> ssts = FilesEndingIn(path_, ".sst");
  // Every SST's first data block starts at offset 0; the arm's is among them.
  for (const auto& sst : ssts) ASSERT_NO_FATAL_FAILURE(FlipBytes(sst, 8, 4));

  const absl::Status open = Open();
  std::cout << "[fault] open with a damaged SST block: " << open << std::endl;
  EXPECT_THAT(open, StatusIs(absl::StatusCode::kDataLoss, HasSubstr(".sst")));
  EXPECT_THAT(open, StatusIs(absl::StatusCode::kDataLoss, HasSubstr(path_)));
  EXPECT_GE(faults_log_[StoreFault::kCorruption], 1);
}

TEST_F(FaultInjectionTest, CorruptSstDataBlockIsDataLossOnReadWithoutTheOpenCheck) {
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("flushed", MakePosterior(1.0)), IsOk());
  Close();
  ASSERT_NO_FATAL_FAILURE(FlushToSst());
  for (const auto& sst : FilesEndingIn(path_, ".sst"))
    ASSERT_NO_FATAL_FAILURE(FlipBytes(sst, 8, 4));

  // Open reads only the footer, index and properties; the damaged block is found when read.
  ASSERT_THAT(Open(/*sync_writes=*/false, /*verify_on_open=*/false), IsOk());
  EXPECT_THAT(store_->GetArm(kModel, "flushed"),
              StatusIs(absl::StatusCode::kDataLoss, HasSubstr(".sst")));
  EXPECT_GE(faults_log_[StoreFault::kCorruption], 1);
}

// The background checksum pass (the default outside these tests): the open does not wait for
// it, and what it finds is DATA_LOSS naming the file, reported as corruption, after which every
// commit is refused with that status.
TEST_F(FaultInjectionTest, CorruptSstDataBlockFoundInTheBackgroundStopsWritesNamingTheFile) {
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("flushed", MakePosterior(1.0)), IsOk());
  Close();
  ASSERT_NO_FATAL_FAILURE(FlushToSst());
  for (const auto& sst : FilesEndingIn(path_, ".sst")) ASSERT_NO_FATAL_FAILURE(FlipBytes(sst, 8, 4));

  ASSERT_THAT(Open(/*sync_writes=*/false, /*verify_on_open=*/false, /*verify_in_background=*/true),
              IsOk());
  store_->StartVerification();
  const std::optional<absl::Status> verified = store_->WaitForVerification(absl::Seconds(60));
  ASSERT_TRUE(verified.has_value()) << "the background pass did not end";
  std::cout << "[fault] background pass over a damaged SST block: " << *verified << std::endl;
  EXPECT_THAT(*verified, StatusIs(absl::StatusCode::kDataLoss, HasSubstr(".sst")));
  EXPECT_THAT(*verified, StatusIs(absl::StatusCode::kDataLoss, HasSubstr(path_)));
  EXPECT_GE(faults_log_[StoreFault::kCorruption], 1);
  EXPECT_THAT(PutArm("after", MakePosterior(2.0)),
              StatusIs(absl::StatusCode::kDataLoss, HasSubstr(".sst")));
}

TEST_F(FaultInjectionTest, CleanSstFilesPassTheBackgroundCheckAndWritesGoOn) {
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("flushed", MakePosterior(1.0)), IsOk());
  Close();
  ASSERT_NO_FATAL_FAILURE(FlushToSst());
  ASSERT_THAT(Open(/*sync_writes=*/false, /*verify_on_open=*/false, /*verify_in_background=*/true),
              IsOk());
  store_->StartVerification();
  const std::optional<absl::Status> verified = store_->WaitForVerification(absl::Seconds(60));
  ASSERT_TRUE(verified.has_value()) << "the background pass did not end";
  EXPECT_THAT(*verified, IsOk());
  EXPECT_EQ(faults_log_[StoreFault::kCorruption], 0);
  EXPECT_EQ(Arm("flushed"), Bytes(MakePosterior(1.0)));
  EXPECT_THAT(PutArm("after", MakePosterior(2.0)), IsOk());
}

TEST_F(FaultInjectionTest, CorruptSstFooterIsDataLossOnOpen) {
  ASSERT_THAT(Open(), IsOk());
  ASSERT_THAT(PutArm("flushed", MakePosterior(1.0)), IsOk());
  Close();
  ASSERT_NO_FATAL_FAILURE(FlushToSst());
  for (const auto& sst : FilesEndingIn(path_, ".sst"))
    ASSERT_NO_FATAL_FAILURE(FlipBytes(sst, -8, 8));
  const absl::Status open = Open();
  std::cout << "[fault] open with a damaged SST footer: " << open << std::endl;
  EXPECT_THAT(open, StatusIs(absl::StatusCode::kDataLoss, HasSubstr(".sst")));
}

// A record in the middle of the WAL (not its end) fails its checksum: the open fails, naming the
// WAL file, instead of dropping that commit and every later one (what kPointInTimeRecovery, the
// RocksDB default, did silently).
TEST_F(FaultInjectionTest, CorruptWalRecordIsDataLossOnOpenNamingTheWal) {
  std::filesystem::path wal;
  ASSERT_NO_FATAL_FAILURE(WriteWal(&wal));
  ASSERT_NO_FATAL_FAILURE(FlipPayloadByte(wal, "wal-" + std::to_string(kWalCommits / 2)));
  const absl::Status open = Open();
  std::cout << "[fault] open with a damaged WAL record: " << open << std::endl;
  EXPECT_THAT(open, StatusIs(absl::StatusCode::kDataLoss, HasSubstr(wal.filename().string())));
  EXPECT_GE(faults_log_[StoreFault::kCorruption], 1);
}

// What a crash in the middle of a WAL write leaves: the last record cut short. It was never
// acknowledged, so the open succeeds with every commit before it.
TEST_F(FaultInjectionTest, WalCutInItsLastRecordOpensWithEveryEarlierCommit) {
  std::filesystem::path wal;
  ASSERT_NO_FATAL_FAILURE(WriteWal(&wal));
  const std::string last_key = "wal-" + std::to_string(kWalCommits - 1);
  const int64_t at = Find(wal, last_key);
  ASSERT_GT(at, 0) << last_key << " not in " << wal;
  std::filesystem::resize_file(wal, static_cast<uintmax_t>(at + 2));  // inside its record
  ASSERT_THAT(Open(), IsOk());
  for (int i = 0; i < kWalCommits - 1; ++i) {
    EXPECT_EQ(Arm("wal-" + std::to_string(i)), Bytes(MakePosterior(i))) << "wal-" << i;
  }
  EXPECT_EQ(Arm(last_key), "") << "a torn record was replayed";
  // And the store writes on.
  EXPECT_THAT(PutArm("after", MakePosterior(7.0)), IsOk());
}

}  // namespace
}  // namespace storage
