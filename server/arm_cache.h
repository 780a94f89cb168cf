// Hot-arm cache: the posteriors Choose reads, as immutable snapshots.
//
// Readers get a std::shared_ptr<const Posterior> and keep using it while the learner publishes
// a newer one, so Choose never waits for the learner and always sees a consistent arm. The cache
// is bounded (LRU per shard); a miss is filled from the store by the caller, so the catalogue may
// be far larger than memory.
//
// Threading: thread-safe; 16 shards, each with its own mutex held only for the map operation.
#ifndef SERVER_ARM_CACHE_H_
#define SERVER_ARM_CACHE_H_

#include <cstdint>
#include <list>
#include <memory>
#include <string>
#include <string_view>
#include <unordered_map>

#include "absl/base/thread_annotations.h"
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
  // Inserts only if absent (a reader filling a miss must not overwrite a newer learner write).
  // Returns the entry now cached.
  std::shared_ptr<const bandit::Posterior> PutIfAbsent(uint64_t model_id, std::string_view arm,
                                                       std::shared_ptr<const bandit::Posterior> p);
  // Drops every entry of a model (after a delete or an import). O(entries).
  void EraseModel(uint64_t model_id);
  int64_t size() const;

 private:
  static constexpr int kShards = 16;
  struct Shard {
    mutable absl::Mutex mu;
    using Lru = std::list<std::pair<std::string, std::shared_ptr<const bandit::Posterior>>>;
    Lru lru ABSL_GUARDED_BY(mu);  // front = most recent
    std::unordered_map<std::string_view, Lru::iterator> index ABSL_GUARDED_BY(mu);
  };
  static std::string Key(uint64_t model_id, std::string_view arm);
  Shard& ShardFor(std::string_view key);
  void InsertLocked(Shard& s, std::string key, std::shared_ptr<const bandit::Posterior> p)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(s.mu);

  int64_t per_shard_capacity_;
  Shard shards_[kShards];
};

}  // namespace server

#endif  // SERVER_ARM_CACHE_H_
