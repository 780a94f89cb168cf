// Hot-arm cache: the posteriors Choose reads, as immutable snapshots.
//
// Readers get a std::shared_ptr<const Posterior> and keep using it while the learner publishes
// a newer one, so Choose never waits for the learner and always sees a consistent arm. The cache
// is bounded (LRU per shard); a miss is filled from the store through GetOrLoad, so the
// catalogue may be far larger than memory.
//
// Writers and fillers: only the learner (after its commit) and admin paths (import, delete)
// Put or Erase. Readers fill misses with GetOrLoad, which cannot put a stale value back: each
// shard counts its writes, and a fill inserts only if no write reached the shard between the
// moment it started reading the store and the insert (else it returns the value uncached).
// So a value read before an import or a learner write, then evicted, never overwrites a newer
// one. The learner does not read this cache for its base state (it reads the store).
//
// Threading: thread-safe; 16 shards, each with its own mutex held only for the map operation
// (never across a load).
#ifndef SERVER_ARM_CACHE_H_
#define SERVER_ARM_CACHE_H_

#include <cstdint>
#include <list>
#include <memory>
#include <string>
#include <string_view>
#include <unordered_map>

#include "absl/base/thread_annotations.h"
#include "absl/functional/function_ref.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "bandit/posterior.h"

namespace server {

class ArmCache {
 public:
  // capacity: total entries kept (>= 16).
  explicit ArmCache(int64_t capacity);

  // The cached posterior, or nullptr on a miss.
  std::shared_ptr<const bandit::Posterior> Get(uint64_t model_id, std::string_view arm);
  // Inserts or replaces; evicts the least recently used entry of the shard when full.
  void Put(uint64_t model_id, std::string_view arm, std::shared_ptr<const bandit::Posterior> p);
  // The cached posterior, else load() (called without any lock held) inserted unless a write
  // reached the shard meanwhile. load's error is returned as is (nothing is cached).
  absl::StatusOr<std::shared_ptr<const bandit::Posterior>> GetOrLoad(
      uint64_t model_id, std::string_view arm,
      absl::FunctionRef<absl::StatusOr<std::shared_ptr<const bandit::Posterior>>()> load);
  // GetOrLoad in two halves, for a caller that loads several misses at once (one MultiGet):
  // Lookup returns the cached posterior, or nullptr and sets *ticket (the shard's write count);
  // Fill then returns what to use for that arm: the entry a writer published meanwhile if
  // there is one, else `loaded`, which it caches unless a write reached the shard since the
  // ticket (the same staleness rule as GetOrLoad). Lookup counts a hit or a miss.
  std::shared_ptr<const bandit::Posterior> Lookup(uint64_t model_id, std::string_view arm,
                                                  uint64_t* ticket);
  std::shared_ptr<const bandit::Posterior> Fill(uint64_t model_id, std::string_view arm,
                                                uint64_t ticket,
                                                std::shared_ptr<const bandit::Posterior> loaded);
  // Replaces the entry with `replacement` only while it is still `expected` (a reader
  // publishing a derived view of the same state, e.g. a posterior aged to the current time
  // quantum; a learner write in between wins). Does not count as a write.
  void ReplaceIfCurrent(uint64_t model_id, std::string_view arm,
                        const std::shared_ptr<const bandit::Posterior>& expected,
                        std::shared_ptr<const bandit::Posterior> replacement);
  // Drops every entry of a model (after a delete or an import). O(entries).
  void EraseModel(uint64_t model_id);
  int64_t size() const;
  // Lookups (Get, GetOrLoad) that found the arm cached, and those that did not (GetOrLoad then
  // loads it), since construction. For the hit ratio in /metrics.
  struct Lookups {
    int64_t hits = 0;
    int64_t misses = 0;
  };
  Lookups lookups() const;

 private:
  static constexpr int kShards = 16;
  struct Shard {
    mutable absl::Mutex mu;
    using Lru = std::list<std::pair<std::string, std::shared_ptr<const bandit::Posterior>>>;
    Lru lru ABSL_GUARDED_BY(mu);  // front = most recent
    std::unordered_map<std::string_view, Lru::iterator> index ABSL_GUARDED_BY(mu);
    uint64_t writes ABSL_GUARDED_BY(mu) = 0;  // Put / Erase count: fills started before are stale
    // Counted under the shard lock already held, so the read path adds no shared atomic.
    int64_t hits ABSL_GUARDED_BY(mu) = 0;
    int64_t misses ABSL_GUARDED_BY(mu) = 0;
  };
  static std::string Key(uint64_t model_id, std::string_view arm);
  // Key() in a per-thread buffer, valid until the calling thread's next TempKey.
  static std::string_view TempKey(uint64_t model_id, std::string_view arm);
  Shard& ShardFor(std::string_view key);
  // Returns the evicted entry's posterior (if any) for the caller to release after unlocking.
  std::shared_ptr<const bandit::Posterior> InsertLocked(Shard& s, std::string_view key,
                                                        std::shared_ptr<const bandit::Posterior> p)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(s.mu);

  int64_t per_shard_capacity_;
  Shard shards_[kShards];
};

}  // namespace server

#endif  // SERVER_ARM_CACHE_H_
