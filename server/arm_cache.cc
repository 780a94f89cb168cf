#include "server/arm_cache.h"

#include <algorithm>
#include <utility>

#include "bandit/random.h"

namespace server {

ArmCache::ArmCache(int64_t capacity)
    : per_shard_capacity_(std::max<int64_t>(1, capacity / kShards)) {}

std::string ArmCache::Key(uint64_t model_id, std::string_view arm) {
  std::string k(reinterpret_cast<const char*>(&model_id), sizeof(model_id));
  k.append(arm.data(), arm.size());
  return k;
}

std::string_view ArmCache::TempKey(uint64_t model_id, std::string_view arm) {
  // Reused per thread: a lookup builds no string (an arm id over 7 bytes would not fit the
  // small-string buffer, so each lookup would allocate).
  thread_local std::string buffer;
  buffer.assign(reinterpret_cast<const char*>(&model_id), sizeof(model_id));
  buffer.append(arm.data(), arm.size());
  return buffer;
}

ArmCache::Shard& ArmCache::ShardFor(std::string_view key) {
  return shards_[bandit::StableHash(key) % kShards];
}

std::shared_ptr<const bandit::Posterior> ArmCache::Get(uint64_t model_id, std::string_view arm) {
  uint64_t unused_ticket = 0;
  return Lookup(model_id, arm, &unused_ticket);
}

std::shared_ptr<const bandit::Posterior> ArmCache::InsertLocked(
    Shard& s, std::string_view key, std::shared_ptr<const bandit::Posterior> p) {
  std::shared_ptr<const bandit::Posterior> evicted;
  s.lru.emplace_front(std::string(key), std::move(p));
  s.index.emplace(s.lru.front().first, s.lru.begin());
  while (static_cast<int64_t>(s.lru.size()) > per_shard_capacity_) {
    s.index.erase(s.lru.back().first);
    evicted = std::move(s.lru.back().second);
    s.lru.pop_back();
  }
  return evicted;
}

void ArmCache::Put(uint64_t model_id, std::string_view arm,
                   std::shared_ptr<const bandit::Posterior> p) {
  const std::string_view key = TempKey(model_id, arm);
  Shard& s = ShardFor(key);
  std::shared_ptr<const bandit::Posterior> replaced;  // freed after the lock is released
  absl::MutexLock lock(&s.mu);
  ++s.writes;
  auto it = s.index.find(key);
  if (it != s.index.end()) {
    replaced = std::exchange(it->second->second, std::move(p));
    s.lru.splice(s.lru.begin(), s.lru, it->second);
    return;
  }
  replaced = InsertLocked(s, key, std::move(p));
}

absl::StatusOr<std::shared_ptr<const bandit::Posterior>> ArmCache::GetOrLoad(
    uint64_t model_id, std::string_view arm,
    absl::FunctionRef<absl::StatusOr<std::shared_ptr<const bandit::Posterior>>()> load) {
  uint64_t ticket = 0;
  if (std::shared_ptr<const bandit::Posterior> cached = Lookup(model_id, arm, &ticket)) {
    return cached;
  }
  absl::StatusOr<std::shared_ptr<const bandit::Posterior>> loaded = load();
  if (!loaded.ok()) return loaded.status();
  return Fill(model_id, arm, ticket, *std::move(loaded));
}

std::shared_ptr<const bandit::Posterior> ArmCache::Lookup(uint64_t model_id, std::string_view arm,
                                                          uint64_t* ticket) {
  const std::string_view key = TempKey(model_id, arm);
  Shard& s = ShardFor(key);
  absl::MutexLock lock(&s.mu);
  auto it = s.index.find(key);
  if (it == s.index.end()) {
    ++s.misses;
    *ticket = s.writes;
    return nullptr;
  }
  ++s.hits;
  s.lru.splice(s.lru.begin(), s.lru, it->second);
  return it->second->second;
}

std::shared_ptr<const bandit::Posterior> ArmCache::Fill(
    uint64_t model_id, std::string_view arm, uint64_t ticket,
    std::shared_ptr<const bandit::Posterior> loaded) {
  const std::string_view key = TempKey(model_id, arm);
  Shard& s = ShardFor(key);
  // The evicted entry (usually its last reference) is freed after the lock is released.
  std::shared_ptr<const bandit::Posterior> evicted;
  absl::MutexLock lock(&s.mu);
  auto it = s.index.find(key);
  if (it != s.index.end()) return it->second->second;  // a writer (or another fill) was first
  if (s.writes != ticket) return loaded;                // maybe stale: serve, do not cache
  evicted = InsertLocked(s, key, loaded);
  return loaded;
}

void ArmCache::ReplaceIfCurrent(uint64_t model_id, std::string_view arm,
                                const std::shared_ptr<const bandit::Posterior>& expected,
                                std::shared_ptr<const bandit::Posterior> replacement) {
  const std::string_view key = TempKey(model_id, arm);
  Shard& s = ShardFor(key);
  std::shared_ptr<const bandit::Posterior> replaced;  // freed after the lock is released
  absl::MutexLock lock(&s.mu);
  auto it = s.index.find(key);
  if (it == s.index.end() || it->second->second != expected) return;
  replaced = std::exchange(it->second->second, std::move(replacement));
}

void ArmCache::EraseModel(uint64_t model_id) {
  const std::string prefix = Key(model_id, "");
  for (Shard& s : shards_) {
    absl::MutexLock lock(&s.mu);
    ++s.writes;
    for (auto it = s.lru.begin(); it != s.lru.end();) {
      if (it->first.compare(0, prefix.size(), prefix) == 0) {
        s.index.erase(it->first);
        it = s.lru.erase(it);
      } else {
        ++it;
      }
    }
  }
}

int64_t ArmCache::size() const {
  int64_t n = 0;
  for (const Shard& s : shards_) {
    absl::MutexLock lock(&s.mu);
    n += static_cast<int64_t>(s.lru.size());
  }
  return n;
}

ArmCache::Lookups ArmCache::lookups() const {
  Lookups total;
  for (const Shard& s : shards_) {
    absl::MutexLock lock(&s.mu);
    total.hits += s.hits;
    total.misses += s.misses;
  }
  return total;
}

}  // namespace server
