// storage::Store::CreateCheckpoint on a real RocksDB: the copy opens as a data directory with
// the same posteriors, cursor and events, is independent of the source afterwards in both
// directions, reports its size, and refuses paths it must not write to.
#include <sys/stat.h>

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "storage/store.h"
#include "tests/testutil/status_matchers.h"

namespace storage {
namespace {

using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

bandit::Posterior MakePosterior(double scale) {
  bandit::Posterior p(3, bandit::PosteriorOptions{.ridge_lambda = 1.5, .forgetting_half_life = 0.0});
  for (int i = 0; i < 7; ++i) {
    Eigen::Vector3d x(1.0, scale * i, 0.25 * i);
    p.Update(x, 0.3 * i - scale, 1.0, static_cast<double>(i));
  }
  return p;
}

LogEvent MakeEvent(const std::string& id) {
  LogEvent e;
  e.set_type(bandit::storage::v1::REWARD);
  e.set_event_id(id);
  e.set_reward(0.5);
  return e;
}

StoreOptions Options(const std::string& path) {
  StoreOptions o;
  o.path = path;
  return o;
}

class StoreCheckpointTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/checkpoint_test-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    root_ = tmpl;
    auto s = Store::Open(Options(root_ + "/db"));
    ASSERT_THAT(s, IsOk());
    store_ = *std::move(s);
  }
  void TearDown() override {
    store_.reset();
    std::error_code ec;
    std::filesystem::remove_all(root_, ec);
  }

  std::unique_ptr<Store> OpenCopy(const std::string& path) {
    auto s = Store::Open(Options(path));
    EXPECT_THAT(s, IsOk());
    return s.ok() ? *std::move(s) : nullptr;
  }

  std::string root_;
  std::unique_ptr<Store> store_;
};

void ExpectU64(const absl::StatusOr<uint64_t>& got, uint64_t want) {
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(*got, want);
}

void ExpectSame(const bandit::Posterior& got, const bandit::Posterior& want) {
  EXPECT_EQ(got.stats_xx(), want.stats_xx());
  EXPECT_EQ(got.stats_xr(), want.stats_xr());
  EXPECT_EQ(got.weight_sum(), want.weight_sum());
  EXPECT_EQ(got.update_count(), want.update_count());
}

TEST_F(StoreCheckpointTest, CopyOpensWithTheSameStateAndStaysIndependent) {
  Batch b = store_->NewBatch();
  b.PutArm(3, "a", MakePosterior(1.0));
  b.PutArm(3, "b", MakePosterior(-2.0));
  b.SetLearnerCursor(41);
  for (uint64_t seq = 41; seq < 45; ++seq) b.PutEvent(seq, MakeEvent("e" + std::to_string(seq)));
  ASSERT_THAT(store_->Commit(b), IsOk());

  const std::string dir = root_ + "/ckpt-1";
  absl::StatusOr<CheckpointInfo> info = store_->CreateCheckpoint(dir);
  ASSERT_THAT(info, IsOk());
  EXPECT_EQ(info->directory, dir);
  EXPECT_EQ(info->learner_cursor, 41u);
  EXPECT_GT(info->files, 0);
  // The size is what is in the directory, counted the same way here.
  int64_t bytes = 0;
  for (const auto& f : std::filesystem::directory_iterator(dir)) {
    if (f.is_regular_file()) bytes += static_cast<int64_t>(f.file_size());
  }
  EXPECT_EQ(info->size_bytes, bytes);
  EXPECT_GT(bytes, 0);

  // Written to the source after the checkpoint: not in the copy.
  Batch later = store_->NewBatch();
  later.PutArm(3, "a", MakePosterior(5.0));
  later.SetLearnerCursor(45);
  later.TrimEvents(41, 45);
  ASSERT_THAT(store_->Commit(later), IsOk());

  std::unique_ptr<Store> copy = OpenCopy(dir);
  ASSERT_NE(copy, nullptr);
  ExpectU64(copy->GetLearnerCursor(), 41u);
  ExpectU64(copy->EndOfEvents(), 45u);
  std::vector<uint64_t> seqs;
  ASSERT_THAT(copy->ScanEvents(41, 100,
                               [&](uint64_t seq, const LogEvent& e) {
                                 EXPECT_EQ(e.event_id(), "e" + std::to_string(seq));
                                 seqs.push_back(seq);
                                 return true;
                               }),
              IsOk());
  EXPECT_EQ(seqs, (std::vector<uint64_t>{41, 42, 43, 44}));
  auto a = copy->GetArm(3, "a");
  ASSERT_THAT(a, IsOk());
  ASSERT_TRUE(a->has_value());
  ExpectSame(**a, MakePosterior(1.0));
  auto bb = copy->GetArm(3, "b");
  ASSERT_THAT(bb, IsOk());
  ASSERT_TRUE(bb->has_value());
  ExpectSame(**bb, MakePosterior(-2.0));

  // Written to the copy: not in the source (hard links share files, never writes).
  Batch own = copy->NewBatch();
  own.PutArm(3, "b", MakePosterior(9.0));
  ASSERT_THAT(copy->Commit(own), IsOk());
  copy.reset();
  auto src_b = store_->GetArm(3, "b");
  ASSERT_THAT(src_b, IsOk());
  ASSERT_TRUE(src_b->has_value());
  ExpectSame(**src_b, MakePosterior(-2.0));
  auto src_a = store_->GetArm(3, "a");
  ASSERT_THAT(src_a, IsOk());
  ASSERT_TRUE(src_a->has_value());
  ExpectSame(**src_a, MakePosterior(5.0));
}

TEST_F(StoreCheckpointTest, SstFilesAreHardLinkedOnTheSameFileSystem) {
  Batch b = store_->NewBatch();
  b.PutArm(1, "a", MakePosterior(1.0));
  ASSERT_THAT(store_->Commit(b), IsOk());
  const std::string dir = root_ + "/ckpt";
  ASSERT_THAT(store_->CreateCheckpoint(dir), IsOk());
  int ssts = 0;
  for (const auto& f : std::filesystem::directory_iterator(dir)) {
    if (f.path().extension() != ".sst") continue;
    ++ssts;
    EXPECT_EQ(std::filesystem::hard_link_count(f.path()), 2u) << f.path();
  }
  EXPECT_GT(ssts, 0);  // the memtables were flushed into the checkpoint
}

TEST_F(StoreCheckpointTest, RefusesExistingRelativeAndOrphanPaths) {
  EXPECT_THAT(store_->CreateCheckpoint(""), StatusIs(absl::StatusCode::kInvalidArgument,
                                                     HasSubstr("absolute")));
  EXPECT_THAT(store_->CreateCheckpoint("relative/dir"),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("relative/dir")));
  // An existing directory, even empty, and an existing file.
  std::filesystem::create_directory(root_ + "/exists");
  EXPECT_THAT(store_->CreateCheckpoint(root_ + "/exists"),
              StatusIs(absl::StatusCode::kAlreadyExists, HasSubstr("exists")));
  std::ofstream(root_ + "/file") << "x";
  EXPECT_THAT(store_->CreateCheckpoint(root_ + "/file"),
              StatusIs(absl::StatusCode::kAlreadyExists, testing::_));
  // The source data directory itself.
  EXPECT_THAT(store_->CreateCheckpoint(root_ + "/db"),
              StatusIs(absl::StatusCode::kAlreadyExists, testing::_));
  EXPECT_THAT(store_->CreateCheckpoint(root_ + "/no/such/parent"),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("parent")));
  // None of them left anything behind.
  EXPECT_FALSE(std::filesystem::exists(root_ + "/no"));
  EXPECT_TRUE(std::filesystem::is_empty(root_ + "/exists"));
  // And a refused call does not stop the next one.
  EXPECT_THAT(store_->CreateCheckpoint(root_ + "/ok"), IsOk());
}

TEST_F(StoreCheckpointTest, ACheckpointOfACheckpointAndTwoOfTheSameStoreAreIdentical) {
  Batch b = store_->NewBatch();
  b.PutArm(2, "x", MakePosterior(0.5));
  b.SetLearnerCursor(7);
  ASSERT_THAT(store_->Commit(b), IsOk());
  ASSERT_THAT(store_->CreateCheckpoint(root_ + "/c1"), IsOk());
  ASSERT_THAT(store_->CreateCheckpoint(root_ + "/c2"), IsOk());
  std::unique_ptr<Store> c1 = OpenCopy(root_ + "/c1");
  ASSERT_NE(c1, nullptr);
  auto c3 = c1->CreateCheckpoint(root_ + "/c3");
  ASSERT_THAT(c3, IsOk());
  EXPECT_EQ(c3->learner_cursor, 7u);
  c1.reset();
  for (const char* name : {"/c2", "/c3"}) {
    std::unique_ptr<Store> c = OpenCopy(root_ + name);
    ASSERT_NE(c, nullptr);
    ExpectU64(c->GetLearnerCursor(), 7u);
    auto x = c->GetArm(2, "x");
    ASSERT_THAT(x, IsOk());
    ASSERT_TRUE(x->has_value());
    ExpectSame(**x, MakePosterior(0.5));
  }
}

}  // namespace
}  // namespace storage
