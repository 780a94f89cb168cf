// The models the server knows, as immutable snapshots, plus each model's mutable runtime parts
// (regret estimator, rejection counters) that outlive hyperparameter updates.
//
// Threading: ModelRegistry is thread-safe. A ModelState is immutable once published; its
// `regret` and `runtime` members are shared by every version of the model and carry their own
// synchronisation.
#ifndef SERVER_MODEL_REGISTRY_H_
#define SERVER_MODEL_REGISTRY_H_

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "bandit/features.h"
#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/regret.h"
#include "bandit/v1/bandit.pb.h"

namespace server {

// Rejected-reward totals the RPC path bumps without a store write (server/rewards.cc counts
// each verdict once). They are running totals, restored from the persisted ModelCounters at
// start; the learner stores them with its next batch (`dirty`), so a report never sees a count
// go down, and a crash loses at most the rejections since the last batch (they were never
// acknowledged writes).
struct RuntimeCounters {
  std::atomic<int64_t> duplicate{0};
  std::atomic<int64_t> unknown{0};
  std::atomic<int64_t> late{0};
  std::atomic<bool> dirty{false};  // totals changed since the learner last stored them
  // Decisions answered (also before the learner has applied them): decaying epsilon's round.
  std::atomic<int64_t> decisions{0};
};

struct RegretTracker {
  explicit RegretTracker(const bandit::RegretOptions& options) : estimator(options) {}
  absl::Mutex mu;
  bandit::RegretEstimator estimator ABSL_GUARDED_BY(mu);
  // Bumped by the learner after every committed batch that touched the model (samples,
  // finalisations, posteriors): an estimate made at the same generation is exact.
  std::atomic<uint64_t> generation{0};
  // The last estimate and when it was made: re-scoring costs up to ~1 s at large reservoirs,
  // so GetRegret reuses an estimate younger than a second.
  absl::Mutex cache_mu;
  bandit::RegretEstimate cached ABSL_GUARDED_BY(cache_mu);
  int64_t cached_at_us ABSL_GUARDED_BY(cache_mu) = -1;
  uint64_t cached_generation ABSL_GUARDED_BY(cache_mu) = 0;  // `generation` read before it
  // A GetRegret is re-scoring now: others serve `cached` meanwhile (one re-score at a time).
  bool refreshing ABSL_GUARDED_BY(cache_mu) = false;
};

struct ModelState {
  uint64_t model_id = 0;    // incarnation id (storage keys)
  bandit::v1::Model model;  // spec (defaults applied), version, times; arm_count unset
  bandit::FeatureLayout layout;
  bandit::PosteriorOptions posterior_options;
  std::unique_ptr<bandit::Policy> policy;
  std::shared_ptr<const bandit::Posterior> prior;
  int64_t reward_window_us = 0;
  std::shared_ptr<RegretTracker> regret;
  std::shared_ptr<RuntimeCounters> runtime;

  uint64_t id() const { return model_id; }
  const bandit::v1::ModelSpec& spec() const { return model.spec(); }
  const std::string& name() const { return model.spec().name(); }
  int64_t version() const { return model.version(); }
};

// Builds a state for `model` (incarnation `model_id`), reusing `previous`'s regret tracker and
// counters when given. REQUIRES: the spec is valid (ValidateSpec) with defaults applied.
std::shared_ptr<const ModelState> MakeModelState(uint64_t model_id, const bandit::v1::Model& model,
                                                 const bandit::RegretOptions& regret_options,
                                                 const ModelState* previous);

// The published models. Every method is thread-safe; lookups return the snapshot current at
// the call (a concurrent Put or Remove is seen by later calls only).
class ModelRegistry {
 public:
  // The model named `name`, checked as a request field called `field`: INVALID_ARGUMENT when
  // the name is malformed, NOT_FOUND when no such model exists.
  absl::StatusOr<std::shared_ptr<const ModelState>> Find(std::string_view name,
                                                         std::string_view field) const;
  // nullptr when absent.
  std::shared_ptr<const ModelState> ByName(std::string_view name) const;
  std::shared_ptr<const ModelState> ById(uint64_t id) const;
  // Sorted by name.
  std::vector<std::shared_ptr<const ModelState>> All() const;
  // Publishes (or replaces, by id and by name) a model.
  void Put(std::shared_ptr<const ModelState> state);
  void Remove(uint64_t id);

 private:
  mutable absl::Mutex mu_;
  std::unordered_map<std::string, std::shared_ptr<const ModelState>> by_name_ ABSL_GUARDED_BY(mu_);
  std::unordered_map<uint64_t, std::shared_ptr<const ModelState>> by_id_ ABSL_GUARDED_BY(mu_);
};

}  // namespace server

#endif  // SERVER_MODEL_REGISTRY_H_
