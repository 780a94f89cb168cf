// server::ArmCache: hits and misses, GetOrLoad filling (and refusing to fill after a concurrent
// write, simulated by writing from inside the load callback), EraseModel, and the LRU bound.
#include "server/arm_cache.h"

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "bandit/posterior.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;
using PosteriorPtr = std::shared_ptr<const bandit::Posterior>;

constexpr uint64_t kModel = 3;
constexpr int64_t kOnePerShard = 16;  // the smallest cache: one entry per shard

PosteriorPtr NewPosterior() { return std::make_shared<const bandit::Posterior>(2, bandit::PosteriorOptions{}); }

// `n` arm ids of model kModel that share a shard with "anchor" (found by observing evictions in
// a one-entry-per-shard cache, so the test does not depend on the hash), "anchor" first.
std::vector<std::string> SameShardArms(int n) {
  ArmCache probe(kOnePerShard);
  std::vector<std::string> arms = {"anchor"};
  const PosteriorPtr p = NewPosterior();
  probe.Put(kModel, "anchor", p);
  for (int i = 0; arms.size() < static_cast<size_t>(n) && i < 100000; ++i) {
    const std::string arm = absl::StrCat("arm-", i);
    probe.Put(kModel, arm, p);
    if (probe.Get(kModel, "anchor") == nullptr) {
      arms.push_back(arm);
      probe.Put(kModel, "anchor", p);
    }
  }
  return arms;
}

TEST(ArmCacheTest, PutThenGetReturnsTheSameSnapshotAndMissIsNull) {
  ArmCache cache(1000);
  EXPECT_EQ(cache.Get(kModel, "a"), nullptr);
  PosteriorPtr p = NewPosterior();
  cache.Put(kModel, "a", p);
  EXPECT_EQ(cache.Get(kModel, "a"), p);
  EXPECT_EQ(cache.Get(kModel + 1, "a"), nullptr);  // keyed by model too
  EXPECT_EQ(cache.size(), 1);
  PosteriorPtr q = NewPosterior();
  cache.Put(kModel, "a", q);  // replaces, does not grow
  EXPECT_EQ(cache.Get(kModel, "a"), q);
  EXPECT_EQ(cache.size(), 1);
}

TEST(ArmCacheTest, MissLoadsOnceAndCachesTheValue) {
  ArmCache cache(1000);
  PosteriorPtr p = NewPosterior();
  int loads = 0;
  auto load = [&]() -> absl::StatusOr<PosteriorPtr> {
    ++loads;
    return p;
  };
  absl::StatusOr<PosteriorPtr> first = cache.GetOrLoad(kModel, "a", load);
  ASSERT_THAT(first, IsOk());
  EXPECT_EQ(*first, p);
  absl::StatusOr<PosteriorPtr> second = cache.GetOrLoad(kModel, "a", load);
  ASSERT_THAT(second, IsOk());
  EXPECT_EQ(*second, p);
  EXPECT_EQ(loads, 1);
  EXPECT_EQ(cache.Get(kModel, "a"), p);
}

TEST(ArmCacheTest, HitDoesNotLoad) {
  ArmCache cache(1000);
  PosteriorPtr p = NewPosterior();
  cache.Put(kModel, "a", p);
  absl::StatusOr<PosteriorPtr> got = cache.GetOrLoad(kModel, "a", [&]() -> absl::StatusOr<PosteriorPtr> {
    ADD_FAILURE() << "load called on a hit";
    return NewPosterior();
  });
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(*got, p);
}

TEST(ArmCacheTest, LoadErrorIsReturnedAndNotCached) {
  ArmCache cache(1000);
  int loads = 0;
  auto failing = [&]() -> absl::StatusOr<PosteriorPtr> {
    ++loads;
    return absl::UnavailableError("disk on fire");
  };
  EXPECT_THAT(cache.GetOrLoad(kModel, "a", failing),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("disk on fire")));
  EXPECT_EQ(cache.Get(kModel, "a"), nullptr);
  EXPECT_EQ(cache.size(), 0);
  // The next reader tries the store again.
  EXPECT_THAT(cache.GetOrLoad(kModel, "a", failing), StatusIs(absl::StatusCode::kUnavailable, HasSubstr("disk on fire")));
  EXPECT_EQ(loads, 2);
}

TEST(ArmCacheTest, PutOfTheSameArmDuringALoadWinsOverTheLoadedValue) {
  ArmCache cache(1000);
  PosteriorPtr stale = NewPosterior();
  PosteriorPtr newer = NewPosterior();
  absl::StatusOr<PosteriorPtr> got = cache.GetOrLoad(kModel, "a", [&]() -> absl::StatusOr<PosteriorPtr> {
    cache.Put(kModel, "a", newer);  // the learner publishes while the reader reads the store
    return stale;
  });
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(*got, newer);
  EXPECT_EQ(cache.Get(kModel, "a"), newer);
}

TEST(ArmCacheTest, PutToTheShardDuringALoadLeavesTheFillUncached) {
  const std::vector<std::string> arms = SameShardArms(2);
  ASSERT_EQ(arms.size(), 2u);
  ArmCache cache(1000);
  PosteriorPtr loaded = NewPosterior();
  PosteriorPtr other = NewPosterior();
  absl::StatusOr<PosteriorPtr> got =
      cache.GetOrLoad(kModel, arms[0], [&]() -> absl::StatusOr<PosteriorPtr> {
        cache.Put(kModel, arms[1], other);
        return loaded;
      });
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(*got, loaded);                       // served
  EXPECT_EQ(cache.Get(kModel, arms[0]), nullptr);  // but not cached: it may be stale
  EXPECT_EQ(cache.Get(kModel, arms[1]), other);
  // A fill with no write in between is cached again.
  got = cache.GetOrLoad(kModel, arms[0], [&]() -> absl::StatusOr<PosteriorPtr> { return loaded; });
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(cache.Get(kModel, arms[0]), loaded);
}

// Lookup + Fill (the batched miss path, ReadArms) keep GetOrLoad's rules: a writer's value
// wins, a write to the shard since the ticket leaves the fill served but uncached, and a fill
// with no write in between is cached.
TEST(ArmCacheTest, LookupThenFillKeepsTheStalenessRulesOfGetOrLoad) {
  const std::vector<std::string> arms = SameShardArms(2);
  ASSERT_EQ(arms.size(), 2u);
  ArmCache cache(1000);
  const PosteriorPtr loaded = NewPosterior(), newer = NewPosterior(), other = NewPosterior();
  uint64_t ticket = 0;

  ASSERT_EQ(cache.Lookup(kModel, arms[0], &ticket), nullptr);
  cache.Put(kModel, arms[0], newer);  // the learner publishes the same arm meanwhile
  EXPECT_EQ(cache.Fill(kModel, arms[0], ticket, loaded), newer);
  EXPECT_EQ(cache.Get(kModel, arms[0]), newer);

  ASSERT_EQ(cache.Lookup(kModel, arms[1], &ticket), nullptr);
  cache.Put(kModel, arms[0], other);  // a write to the shard, not to this arm
  EXPECT_EQ(cache.Fill(kModel, arms[1], ticket, loaded), loaded);  // served
  EXPECT_EQ(cache.Get(kModel, arms[1]), nullptr);                  // not cached: maybe stale

  ASSERT_EQ(cache.Lookup(kModel, arms[1], &ticket), nullptr);
  EXPECT_EQ(cache.Fill(kModel, arms[1], ticket, loaded), loaded);
  EXPECT_EQ(cache.Lookup(kModel, arms[1], &ticket), loaded);  // cached, and a hit now
  const ArmCache::Lookups lookups = cache.lookups();
  EXPECT_EQ(lookups.misses, 4);  // three Lookups and the Get of the uncached fill
  EXPECT_GE(lookups.hits, 1);
}

TEST(ArmCacheTest, EraseModelDropsOnlyThatModelsEntries) {
  ArmCache cache(1000);
  PosteriorPtr p = NewPosterior();
  for (int i = 0; i < 50; ++i) cache.Put(kModel, absl::StrCat("a", i), p);
  cache.Put(kModel + 1, "a0", p);
  ASSERT_EQ(cache.size(), 51);
  cache.EraseModel(kModel);
  EXPECT_EQ(cache.size(), 1);
  for (int i = 0; i < 50; ++i) EXPECT_EQ(cache.Get(kModel, absl::StrCat("a", i)), nullptr) << i;
  EXPECT_EQ(cache.Get(kModel + 1, "a0"), p);
}

TEST(ArmCacheTest, EraseModelDuringALoadTurnsTheFillAway) {
  ArmCache cache(1000);
  PosteriorPtr pre_import = NewPosterior();
  absl::StatusOr<PosteriorPtr> got = cache.GetOrLoad(kModel, "a", [&]() -> absl::StatusOr<PosteriorPtr> {
    cache.EraseModel(kModel);  // an import or delete lands while the reader reads the store
    return pre_import;
  });
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(*got, pre_import);
  EXPECT_EQ(cache.Get(kModel, "a"), nullptr);
  EXPECT_EQ(cache.size(), 0);
}

TEST(ArmCacheTest, SizeNeverExceedsTheCapacity) {
  constexpr int64_t kCapacity = 64;
  ArmCache cache(kCapacity);
  PosteriorPtr p = NewPosterior();
  for (int i = 0; i < 2000; ++i) {
    const std::string arm = absl::StrCat("arm-", i);
    if (i % 2 == 0) {
      cache.Put(kModel, arm, p);
    } else {
      ASSERT_THAT(cache.GetOrLoad(kModel, arm, [&]() -> absl::StatusOr<PosteriorPtr> { return p; }),
                  IsOk());
    }
    ASSERT_LE(cache.size(), kCapacity) << "after " << i + 1 << " inserts";
    ASSERT_EQ(cache.Get(kModel, arm), p) << "the newest entry is kept";
  }
  EXPECT_GT(cache.size(), kCapacity / 2);  // it does keep entries, not just bound them
}

TEST(ArmCacheTest, EvictsTheLeastRecentlyUsedEntryOfAShard) {
  const std::vector<std::string> arms = SameShardArms(3);
  ASSERT_EQ(arms.size(), 3u);
  ArmCache cache(2 * kOnePerShard);  // two entries per shard
  PosteriorPtr p = NewPosterior();
  cache.Put(kModel, arms[0], p);
  cache.Put(kModel, arms[1], p);
  ASSERT_NE(cache.Get(kModel, arms[0]), nullptr);  // arms[0] is now the most recent
  cache.Put(kModel, arms[2], p);
  EXPECT_NE(cache.Get(kModel, arms[0]), nullptr);
  EXPECT_EQ(cache.Get(kModel, arms[1]), nullptr);  // least recently used
  EXPECT_NE(cache.Get(kModel, arms[2]), nullptr);
  // A hit through GetOrLoad counts as a use too.
  ASSERT_THAT(cache.GetOrLoad(kModel, arms[0], [&]() -> absl::StatusOr<PosteriorPtr> { return p; }),
              IsOk());
  cache.Put(kModel, arms[1], p);
  EXPECT_NE(cache.Get(kModel, arms[0]), nullptr);
  EXPECT_EQ(cache.Get(kModel, arms[2]), nullptr);
}

TEST(ArmCacheTest, LookupsCountHitsAndMissesOfGetAndGetOrLoad) {
  ArmCache cache(1024);
  const PosteriorPtr p = NewPosterior();
  int loads = 0;
  auto load = [&]() -> absl::StatusOr<PosteriorPtr> {
    ++loads;
    return p;
  };
  EXPECT_EQ(cache.Get(kModel, "a"), nullptr);                     // miss
  ASSERT_THAT(cache.GetOrLoad(kModel, "a", load).status(), IsOk());  // miss, loads and fills
  ASSERT_THAT(cache.GetOrLoad(kModel, "a", load).status(), IsOk());  // hit
  EXPECT_NE(cache.Get(kModel, "a"), nullptr);                     // hit
  cache.Put(kModel, "b", p);                                      // not a lookup
  const ArmCache::Lookups l = cache.lookups();
  EXPECT_EQ(l.hits, 2);
  EXPECT_EQ(l.misses, 2);
  EXPECT_EQ(loads, 1);
}

}  // namespace
}  // namespace server
