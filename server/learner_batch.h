// One learner batch: the effects of a run of consecutive log events, computed against the
// store and collected into one WriteBatch (committed by Learner with the cursor).
//
// Every decision enters its arm's posterior once, when it is learned from:
//   - at its DECISION event, with the reward imputed at Choose (PendingDecision.imputed_reward);
//   - for a deferred decision, at its ACTIVATE event, or at its REWARD if that comes first;
//   - for a row written before imputation existed (no imputed_reward), at finalisation.
// A REWARD then replaces the imputed reward by the real one (Posterior::Correct), an EXPIRE by
// default_reward (nothing to do when they are equal), so after finalisation each arm's
// statistics are exactly those of learning every finalised (x, r) once. A deferred decision
// never activated is dropped at its EXPIRE: never learned, no regret sample. A late REWARD
// (LEARN_LATE) corrects a defaulted decision from its decision-log record. Updates use decision
// time, so forgetting stays order-independent. A regret sample is kept when a decision is
// learned (so the estimate covers decisions still pending); its index is ModelCounters.learned.
//
// Threading: single use, on the learner's thread, under Learner's apply mutex.
#ifndef SERVER_LEARNER_BATCH_H_
#define SERVER_LEARNER_BATCH_H_

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/posterior.h"
#include "bandit/regret.h"
#include "server/clock.h"
#include "server/counters.h"
#include "server/model_registry.h"
#include "storage/store.h"

namespace server {

// Decisions learned from (the regret estimator's sample count). Counters written before
// `learned` existed count every finalised decision, which had been learned at finalisation.
inline int64_t DecisionsLearned(const storage::ModelCounters& c) {
  return c.learned() != 0 ? c.learned() : c.rewarded() + c.defaulted();
}

class LearnerBatch {
 public:
  LearnerBatch(storage::Store* store, const ModelRegistry* models, ServerCounters* counters,
               Clock clock);

  // For a replicated log (server/learner.h, LearnerOptions::replicated), where every replica
  // must store the same bytes whatever its batch boundaries: decisions are finalised at their
  // REWARD / EXPIRE event's time_us instead of the clock read at construction, and Finish
  // stores each arm as Decode(Encode()) (A^-1 and theta refactorised from S and b, which are
  // exact functions of the event sequence; the incremental rank-one updates of a batch are not
  // bit-identical to the factorisation a batch boundary elsewhere would have made).
  void ForReplicatedLog() { event_time_ = true; }

  // Adds one event's effects. Errors: the store's (the whole batch must then be discarded);
  // DATA_LOSS for an arm stored with the wrong dimension.
  absl::Status Apply(const storage::LogEvent& event);
  // Stores the RPC path's rejection totals in the persisted counters: of models whose totals
  // changed, or that this batch touches, or of every model when `all` (with no events too).
  absl::Status FoldRuntimeCounters(bool all);
  // Whether every arm this batch updated is still finite (S, b, A^-1, theta and the counters):
  // an update that overflowed would be stored, then fail every later read of the arm.
  // INVALID_ARGUMENT naming the arm and model otherwise. O(d^2) per updated arm.
  absl::Status CheckArms() const;
  // Writes counters, arms and regret slots into the batch. Call once, after the last Apply.
  void Finish();

  bool empty() const { return work_.empty() && arms_.empty(); }
  storage::Batch& batch() { return batch_; }
  // After the commit: what to publish.
  std::map<std::pair<uint64_t, std::string>, bandit::Posterior>& arms() { return arms_; }
  // A regret sample observed in an earlier batch whose real reward arrived in this one.
  struct Finalised {
    int64_t index = 0;
    double r_old = 0.0, r_new = 0.0;
    bandit::RegretSample sample;  // as kept, with r_new and reward_final
  };
  struct ModelWork {
    std::shared_ptr<const ModelState> model;
    storage::ModelCounters counters;
    std::vector<bandit::RegretSample> samples;  // new this batch, in index order
    std::vector<Finalised> finalised;
  };
  std::unordered_map<uint64_t, ModelWork>& work() { return work_; }
  const std::vector<std::string>& finalized_ids() const { return finalized_ids_; }

 private:
  absl::StatusOr<ModelWork*> WorkFor(const std::shared_ptr<const ModelState>& model);
  // The pending row as this batch sees it (its own deletes and rewrites first).
  absl::StatusOr<std::optional<storage::PendingDecision>> Pending(const std::string& id);
  absl::StatusOr<bandit::Posterior*> Arm(const ModelState& model, const std::string& arm);
  // Enters the decision into its arm's posterior with reward r, and keeps a regret sample
  // (pending unless `final`; then p's regret_index is set and the row rewritten).
  absl::Status Learn(ModelWork& w, storage::PendingDecision& p, double r, bool final);
  // The real reward r of a decision learned at once: its regret sample takes it.
  void FinaliseSample(ModelWork& w, const storage::PendingDecision& p, double r);
  absl::Status CorrectArm(ModelWork& w, const storage::PendingDecision& p, double r_old,
                          double r_new);
  // Deletes the pending row and writes the outcome and the decision-log record.
  void Finalize(const ModelState& model, const storage::PendingDecision& p, double reward,
                bandit::storage::v1::OutcomeKind outcome);
  absl::Status ApplyLateReward(ModelWork& w, const storage::LogEvent& e);

  storage::Store* const store_;
  const ModelRegistry* const models_;
  ServerCounters* const counters_;
  const Clock clock_;
  const int64_t now_us_;
  bool event_time_ = false;
  int64_t event_us_ = 0;  // time_us of the event being applied
  int64_t FinalizeTime() const { return event_time_ ? event_us_ : now_us_; }
  storage::Batch batch_;
  std::unordered_map<uint64_t, ModelWork> work_;
  std::map<std::pair<uint64_t, std::string>, bandit::Posterior> arms_;
  // Per model id: arms in arms_ that had no stored posterior (Finish adds them to stored_arms).
  std::unordered_map<uint64_t, int64_t> new_arms_;
  std::unordered_map<std::string, std::optional<storage::PendingDecision>> pending_;
  // Decisions finalised in this batch (a late reward right after its expiry reads them here).
  std::unordered_map<std::string, std::pair<storage::OutcomeRecord, storage::DecisionLogRecord>>
      finalized_;
  std::vector<std::string> finalized_ids_;
};

}  // namespace server

#endif  // SERVER_LEARNER_BATCH_H_
