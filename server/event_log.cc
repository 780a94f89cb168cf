#include "server/event_log.h"

#include <cmath>
#include <optional>

#include "absl/strings/str_cat.h"

namespace server {

using storage::LogEvent;

EventLog::EventLog(storage::Store* store, int64_t max_lag) : store_(store), max_lag_(max_lag) {}

absl::Status EventLog::Recover() {
  absl::StatusOr<uint64_t> cursor = store_->GetLearnerCursor();
  if (!cursor.ok()) return cursor.status();
  absl::StatusOr<uint64_t> end = store_->EndOfEvents();
  if (!end.ok()) return end.status();
  absl::MutexLock lock(&mu_);
  applied_seq_ = *cursor;
  next_seq_ = std::max(*cursor, *end);
  // Unapplied tail: rewards and expiries logged before the crash are still in flight.
  absl::StatusOr<int> n = store_->ScanEvents(*cursor, std::numeric_limits<int>::max(),
                                             [&](uint64_t, const LogEvent& e) {
                                               if (e.type() == ::bandit::storage::v1::REWARD)
                                                 rewarded_.insert(e.event_id());
                                               if (e.type() == ::bandit::storage::v1::EXPIRE)
                                                 expired_.insert(e.event_id());
                                               if (e.type() == ::bandit::storage::v1::ACTIVATE)
                                                 activated_.insert(e.event_id());
                                               return true;
                                             });
  return n.status();
}

absl::StatusOr<bool> EventLog::Stored(const std::string& id) const {
  absl::StatusOr<std::optional<storage::PendingDecision>> p = store_->GetPending(id);
  if (!p.ok()) return p.status();
  if (p->has_value()) return true;
  absl::StatusOr<std::optional<storage::OutcomeRecord>> o = store_->GetOutcome(id);
  if (!o.ok()) return o.status();
  return o->has_value();
}

absl::Status EventLog::CheckLagLocked() const {
  if (stage_ != nullptr) return absl::OkStatus();  // the replicated applier never sheds
  if (static_cast<int64_t>(next_seq_ - applied_seq_) >= max_lag_) {
    return absl::ResourceExhaustedError(absl::StrCat("max_learner_lag (", max_lag_,
                                                     "): the learner is ", next_seq_ - applied_seq_,
                                                     " events behind; retry with backoff"));
  }
  return absl::OkStatus();
}

absl::Status EventLog::WriteUnlocked(const LogEvent& event) {
  if (stage_ != nullptr) {
    StageLocked(event);
    return absl::OkStatus();
  }
  // Reserve the sequence number and write outside the lock (as AppendDecision), so concurrent
  // rewards share RocksDB's group commit instead of queueing on mu_ for one write (and one
  // fsync with sync_writes) each.
  const uint64_t seq = next_seq_++;
  in_flight_.insert(seq);
  const std::string id = event.event_id();
  writing_.insert(id);
  mu_.Unlock();
  storage::Batch batch = store_->NewBatch();
  batch.PutEvent(seq, event);
  const absl::Status committed = store_->Commit(batch);
  mu_.Lock();
  // A failed write leaves a hole in the sequence, which the learner reads past.
  in_flight_.erase(seq);
  writing_.erase(id);
  return committed;
}

absl::Status EventLog::AppendDecision(const storage::PendingDecision& pending, bool client_id) {
  LogEvent event;
  event.set_type(::bandit::storage::v1::DECISION);
  event.set_event_id(pending.event_id());
  event.set_model_id(pending.model_id());
  event.set_time_us(pending.decision_time_us());
  uint64_t seq = 0;
  {
    absl::MutexLock lock(&mu_);
    if (absl::Status s = CheckLagLocked(); !s.ok()) return s;
    if (client_id) {
      absl::StatusOr<bool> stored = Stored(pending.event_id());
      if (!stored.ok()) return stored.status();
      if (*stored || in_flight_ids_.contains(pending.event_id())) {
        return absl::AlreadyExistsError(
            absl::StrCat("event_id \"", pending.event_id(), "\" was already used"));
      }
      in_flight_ids_.insert(pending.event_id());
    }
    // Reserve the sequence number; the write happens outside the lock, so concurrent decisions
    // share RocksDB's group commit (one WAL write, and one fsync with sync_writes, per group).
    seq = next_seq_++;
    in_flight_.insert(seq);
  }
  storage::Batch batch = store_->NewBatch();
  batch.PutEvent(seq, event);
  batch.PutPending(pending);
  const absl::Status committed = store_->Commit(batch);
  absl::MutexLock lock(&mu_);
  // A failed write leaves a hole in the sequence: nothing was logged under it, and the learner
  // reads past holes below visible_seq().
  in_flight_.erase(seq);
  if (client_id) in_flight_ids_.erase(pending.event_id());
  return committed;
}

absl::Status EventLog::AppendGroupDecision(const std::vector<storage::PendingDecision>& rows,
                                           std::string_view client_event_id) {
  const std::string client_id(client_event_id);
  uint64_t first_seq = 0;
  {
    absl::MutexLock lock(&mu_);
    if (absl::Status s = CheckLagLocked(); !s.ok()) return s;
    if (!client_id.empty()) {
      std::vector<std::string> keys = {client_id};
      for (const storage::PendingDecision& p : rows) keys.push_back(p.event_id());
      bool used = in_flight_ids_.contains(client_id);
      for (size_t i = 0; i < keys.size() && !used; ++i) {
        absl::StatusOr<bool> stored = Stored(keys[i]);
        if (!stored.ok()) return stored.status();
        used = *stored;
      }
      if (used) {
        return absl::AlreadyExistsError(
            absl::StrCat("event_id \"", client_id, "\" was already used"));
      }
      in_flight_ids_.insert(client_id);
    }
    // Consecutive sequence numbers, written together outside the lock (as AppendDecision).
    first_seq = next_seq_;
    next_seq_ += rows.size();
    for (size_t i = 0; i < rows.size(); ++i) in_flight_.insert(first_seq + i);
  }
  storage::Batch batch = store_->NewBatch();
  for (size_t i = 0; i < rows.size(); ++i) {
    const storage::PendingDecision& p = rows[i];
    LogEvent event;
    event.set_type(::bandit::storage::v1::DECISION);
    event.set_event_id(p.event_id());
    event.set_model_id(p.model_id());
    event.set_time_us(p.decision_time_us());
    batch.PutEvent(first_seq + i, event);
    batch.PutPending(p);
  }
  const absl::Status committed = store_->Commit(batch);
  absl::MutexLock lock(&mu_);
  for (size_t i = 0; i < rows.size(); ++i) in_flight_.erase(first_seq + i);
  if (!client_id.empty()) in_flight_ids_.erase(client_id);
  return committed;
}

namespace {

RewardVerdict Verdict(RewardVerdictKind kind, std::shared_ptr<const ModelState> model,
                      std::string message = "") {
  return RewardVerdict{kind, std::move(message), std::move(model)};
}

}  // namespace

absl::StatusOr<EventLog::Lookup> EventLog::LookupLocked(const std::string& id,
                                                        const ModelRegistry& models,
                                                        const ModelState* expected_model) {
  Lookup l;
  absl::StatusOr<std::optional<storage::PendingDecision>> pending = store_->GetPending(id);
  if (!pending.ok()) return pending.status();
  l.pending = *std::move(pending);
  uint64_t model_id = 0;
  if (l.pending.has_value()) {
    model_id = l.pending->model_id();
  } else {
    absl::StatusOr<std::optional<storage::OutcomeRecord>> outcome = store_->GetOutcome(id);
    if (!outcome.ok()) return outcome.status();
    l.outcome = *std::move(outcome);
    if (!l.outcome.has_value()) {
      l.rejected = Verdict(RewardVerdictKind::kUnknown, nullptr,
                           absl::StrCat("event_id \"", id, "\" is unknown"));
      return l;
    }
    model_id = l.outcome->model_id();
  }
  if (expected_model != nullptr && model_id != expected_model->id()) {
    l.rejected = Verdict(RewardVerdictKind::kInvalid, nullptr,
                         absl::StrCat("model: event_id \"", id, "\" does not belong to model \"",
                                      expected_model->name(), "\""));
    return l;
  }
  l.model = models.ById(model_id);
  if (l.model == nullptr && l.pending.has_value()) {
    l.rejected = Verdict(RewardVerdictKind::kUnknown, nullptr,
                         absl::StrCat("event_id \"", id, "\": its model was deleted"));
  }
  return l;
}

template <typename Decide>
absl::StatusOr<RewardVerdict> EventLog::DecideLocked(std::string_view event_id,
                                                     const ModelRegistry& models,
                                                     const ModelState* expected_model,
                                                     Decide decide) {
  const std::string id(event_id);
  // One reward or activation of an event is written at a time: a second one waits for the
  // first's outcome, which its own verdict depends on (kDuplicate once the first is logged; a
  // fresh decision if the first write failed).
  auto idle = [this, &id]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return !writing_.contains(id); };
  mu_.Await(absl::Condition(&idle));
  absl::StatusOr<Lookup> l = LookupLocked(id, models, expected_model);
  if (!l.ok()) return l.status();
  if (l->rejected.has_value()) return *l->rejected;
  return decide(id, *std::move(l));
}

absl::StatusOr<RewardVerdict> EventLog::AppendReward(std::string_view event_id, double reward,
                                                     int64_t now_us, const ModelRegistry& models,
                                                     const ModelState* expected_model) {
  absl::MutexLock lock(&mu_);
  return DecideLocked(event_id, models, expected_model,
                      [&](const std::string& id, const Lookup& l) ABSL_EXCLUSIVE_LOCKS_REQUIRED(
                          mu_) { return RewardLocked(id, l, reward, now_us); });
}

absl::StatusOr<RewardVerdict> EventLog::RewardLocked(const std::string& id, const Lookup& l,
                                                     double reward, int64_t now_us) {
  const std::shared_ptr<const ModelState>& model = l.model;
  // The range comes first, so an invalid reward is never "duplicate" or "late".
  if (model != nullptr) {
    const auto& spec = model->spec();
    if (!std::isfinite(reward) || reward < spec.reward_min() || reward > spec.reward_max()) {
      return Verdict(RewardVerdictKind::kInvalid, model,
                     absl::StrCat("reward ", reward, " is outside the model's range [",
                                  spec.reward_min(), ", ", spec.reward_max(), "]"));
    }
  }
  if (rewarded_.contains(id)) return Verdict(RewardVerdictKind::kDuplicate, model);
  const bool learn_late =
      model != nullptr && model->spec().late_rewards() == bandit::v1::LEARN_LATE;
  bool late = false;
  if (l.pending.has_value()) {
    late = now_us > l.pending->deadline_us() || expired_.contains(id);
    if (late && !learn_late) {
      return Verdict(RewardVerdictKind::kLate, model,
                     absl::StrCat("event_id \"", id, "\": the reward window expired ",
                                  (now_us - l.pending->deadline_us()) / 1000,
                                  " ms ago; the default reward applies"));
    }
  } else {
    const auto kind = l.outcome->outcome();
    if (kind == ::bandit::storage::v1::REWARDED || kind == ::bandit::storage::v1::LATE_REWARDED) {
      return Verdict(RewardVerdictKind::kDuplicate, model);
    }
    // Only a defaulted decision can still learn its reward (a dropped one was never shown).
    late = true;
    if (kind != ::bandit::storage::v1::DEFAULTED || !learn_late) {
      return Verdict(RewardVerdictKind::kLate, model,
                     absl::StrCat("event_id \"", id,
                                  "\": the reward window expired; the default reward was applied"));
    }
  }
  if (absl::Status s = CheckLagLocked(); !s.ok()) return s;
  LogEvent event;
  event.set_type(::bandit::storage::v1::REWARD);
  event.set_event_id(id);
  event.set_model_id(model->id());
  event.set_reward(reward);
  event.set_time_us(now_us);
  event.set_late(late);
  // Marked before the write, so an expiry decided meanwhile sees the reward (and logs none).
  rewarded_.insert(id);
  if (absl::Status s = WriteUnlocked(event); !s.ok()) {
    rewarded_.erase(id);
    return s;
  }
  return Verdict(RewardVerdictKind::kAccepted, model);
}

absl::StatusOr<RewardVerdict> EventLog::AppendActivate(std::string_view event_id, int64_t now_us,
                                                       const ModelRegistry& models,
                                                       const ModelState* expected_model) {
  absl::MutexLock lock(&mu_);
  return DecideLocked(event_id, models, expected_model,
                      [&](const std::string& id, const Lookup& l) ABSL_EXCLUSIVE_LOCKS_REQUIRED(
                          mu_) { return ActivateLocked(id, l, now_us); });
}

absl::StatusOr<RewardVerdict> EventLog::ActivateLocked(const std::string& id, const Lookup& l,
                                                       int64_t now_us) {
  const std::shared_ptr<const ModelState>& model = l.model;
  if (!l.pending.has_value()) {
    if (l.outcome->outcome() == ::bandit::storage::v1::DROPPED) {
      return Verdict(RewardVerdictKind::kLate, model,
                     absl::StrCat("event_id \"", id,
                                  "\": the reward window ended before activation; dropped"));
    }
    return Verdict(RewardVerdictKind::kDuplicate, model);
  }
  const storage::PendingDecision& p = *l.pending;
  if (!p.deferred() || p.activated() || activated_.contains(id) || rewarded_.contains(id)) {
    return Verdict(RewardVerdictKind::kDuplicate, model);
  }
  if (now_us > p.deadline_us() || expired_.contains(id)) {
    return Verdict(RewardVerdictKind::kLate, model,
                   absl::StrCat("event_id \"", id, "\": the reward window ended ",
                                (now_us - p.deadline_us()) / 1000, " ms ago; dropped"));
  }
  if (absl::Status s = CheckLagLocked(); !s.ok()) return s;
  LogEvent event;
  event.set_type(::bandit::storage::v1::ACTIVATE);
  event.set_event_id(id);
  event.set_model_id(p.model_id());
  event.set_time_us(now_us);
  activated_.insert(id);
  if (absl::Status s = WriteUnlocked(event); !s.ok()) {
    activated_.erase(id);
    return s;
  }
  return Verdict(RewardVerdictKind::kAccepted, model);
}

absl::StatusOr<bool> EventLog::AppendExpire(std::string_view event_id, uint64_t model_id,
                                            int64_t now_us) {
  absl::StatusOr<int> n = AppendExpiries({DueExpiry{std::string(event_id), model_id}}, now_us);
  if (!n.ok()) return n.status();
  return *n == 1;
}

absl::StatusOr<int> EventLog::AppendExpiries(const std::vector<DueExpiry>& due, int64_t now_us) {
  absl::MutexLock lock(&mu_);
  storage::Batch batch = store_->NewBatch();
  std::vector<const std::string*> logged;
  absl::Status status;
  for (const DueExpiry& d : due) {
    // Marked as it is added (so a repeated id is added once) and unmarked if the commit fails.
    if (rewarded_.contains(d.event_id) || !expired_.insert(d.event_id).second) continue;
    // Re-checked under the lock: the scan read the row without it, and a reward may have been
    // logged and applied since (then there is nothing left to expire).
    absl::StatusOr<std::optional<storage::PendingDecision>> pending =
        store_->GetPending(d.event_id);
    if (!pending.ok() || !pending->has_value()) {
      expired_.erase(d.event_id);
      if (!pending.ok()) {
        status = pending.status();
        break;
      }
      continue;
    }
    LogEvent event;
    event.set_type(::bandit::storage::v1::EXPIRE);
    event.set_event_id(d.event_id);
    event.set_model_id(d.model_id);
    event.set_time_us(now_us);
    if (stage_ != nullptr) {
      // The replicated applier's expiries go into its staged WriteBatch with the stream cursor
      // (EndStaging undoes the mark if that commit fails), never into a commit of their own.
      StageLocked(event);
      logged.push_back(&d.event_id);
      continue;
    }
    batch.PutEvent(next_seq_ + logged.size(), event);
    logged.push_back(&d.event_id);
  }
  if (stage_ != nullptr) {
    if (!status.ok()) return status;  // staged marks are undone by EndStaging(false)
    return static_cast<int>(logged.size());
  }
  if (status.ok() && !logged.empty()) status = store_->Commit(batch);
  if (!status.ok()) {
    for (const std::string* id : logged) expired_.erase(*id);
    return status;
  }
  next_seq_ += logged.size();
  return static_cast<int>(logged.size());
}

void EventLog::StageLocked(const LogEvent& event) {
  const uint64_t seq = next_seq_++;
  in_flight_.insert(seq);
  stage_->PutEvent(seq, event);
  staged_.push_back(Staged{seq, event.type(), event.event_id()});
}

void EventLog::BeginStaging(storage::Batch* batch) {
  absl::MutexLock lock(&mu_);
  stage_ = batch;
  staged_.clear();
}

void EventLog::EndStaging(bool committed) {
  absl::MutexLock lock(&mu_);
  for (const Staged& s : staged_) {
    in_flight_.erase(s.seq);
    if (committed) continue;
    switch (s.type) {
      case ::bandit::storage::v1::REWARD:
        rewarded_.erase(s.event_id);
        break;
      case ::bandit::storage::v1::EXPIRE:
        expired_.erase(s.event_id);
        break;
      case ::bandit::storage::v1::ACTIVATE:
        activated_.erase(s.event_id);
        break;
      default:
        break;
    }
  }
  staged_.clear();
  stage_ = nullptr;
}

absl::Status EventLog::StageDecision(const storage::PendingDecision& pending, bool client_id) {
  absl::MutexLock lock(&mu_);
  if (stage_ == nullptr) return absl::FailedPreconditionError("StageDecision outside staging");
  if (client_id) {
    absl::StatusOr<bool> stored = Stored(pending.event_id());
    if (!stored.ok()) return stored.status();
    if (*stored) {
      return absl::AlreadyExistsError(
          absl::StrCat("event_id \"", pending.event_id(), "\" was already used"));
    }
  }
  LogEvent event;
  event.set_type(::bandit::storage::v1::DECISION);
  event.set_event_id(pending.event_id());
  event.set_model_id(pending.model_id());
  event.set_time_us(pending.decision_time_us());
  stage_->PutPending(pending);
  StageLocked(event);
  return absl::OkStatus();
}

void EventLog::MarkApplied(uint64_t end_seq, const std::vector<std::string>& finalized_ids) {
  absl::MutexLock lock(&mu_);
  applied_seq_ = std::max(applied_seq_, end_seq);
  for (const std::string& id : finalized_ids) {
    rewarded_.erase(id);
    expired_.erase(id);
    activated_.erase(id);
  }
}

uint64_t EventLog::end_seq() const {
  absl::MutexLock lock(&mu_);
  return next_seq_;
}

uint64_t EventLog::applied_seq() const {
  absl::MutexLock lock(&mu_);
  return applied_seq_;
}

uint64_t EventLog::VisibleLocked() const {
  return in_flight_.empty() ? next_seq_ : *in_flight_.begin();
}

uint64_t EventLog::visible_seq() const {
  absl::MutexLock lock(&mu_);
  return VisibleLocked();
}

uint64_t EventLog::WaitForApplied(uint64_t target, absl::Duration timeout) const {
  absl::MutexLock lock(&mu_);
  auto ready = [this, target]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return applied_seq_ >= target;
  };
  mu_.AwaitWithTimeout(absl::Condition(&ready), timeout);
  return applied_seq_;
}

uint64_t EventLog::WaitForEventsAfter(uint64_t seq, absl::Duration timeout) const {
  absl::MutexLock lock(&mu_);
  auto ready = [this, seq]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return VisibleLocked() > seq; };
  mu_.AwaitWithTimeout(absl::Condition(&ready), timeout);
  return VisibleLocked();
}

}  // namespace server
