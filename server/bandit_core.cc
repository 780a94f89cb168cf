#include "server/bandit_core.h"

#include <algorithm>
#include <cstdio>
#include <random>

#include "absl/time/clock.h"
#include "server/config.h"
#include "server/learner_batch.h"
#include "server/stored_records.h"
#include "spec/model_spec.h"

namespace server {
namespace {

void CountStoreFault(ServerCounters& c, storage::StoreFault fault) {
  switch (fault) {
    case storage::StoreFault::kWriteFailed:
      return c.CountError(ErrorKind::kStorageWrite);
    case storage::StoreFault::kReadFailed:
      return c.CountError(ErrorKind::kStorageRead);
    case storage::StoreFault::kCorruption:
      return c.CountError(ErrorKind::kStorageCorruption);
    case storage::StoreFault::kBackground:
      return c.CountError(ErrorKind::kStorageBackground);
    case storage::StoreFault::kResumed:
      c.storage_resumes.fetch_add(1);
      return;
  }
}

}  // namespace

absl::StatusOr<std::unique_ptr<BanditCore>> BanditCore::Create(
    const bandit::server::v1::ServerConfig& config, Clock clock,
    const storage::StoreOptions* store_options) {
  auto core = std::unique_ptr<BanditCore>(new BanditCore());
  CoreContext& c = core->core_;
  c.config = config;
  c.clock = std::move(clock);
  storage::StoreOptions so = store_options != nullptr ? *store_options : StoreOptionsOf(config);
  so.on_fault = [counters = &c.counters, also = so.on_fault](storage::StoreFault fault) {
    CountStoreFault(*counters, fault);
    if (also) also(fault);
  };
  absl::StatusOr<std::unique_ptr<storage::Store>> store = storage::Store::Open(so);
  if (!store.ok()) return store.status();
  c.store = *std::move(store);
  c.cache = std::make_unique<ArmCache>(config.arm_cache_capacity());
  c.log = std::make_unique<EventLog>(c.store.get(), config.max_learner_lag());
  LearnerOptions lo;
  lo.batch_size = config.learner_batch_size();
  lo.expiry_interval_ms = config.expiry_interval_ms();
  lo.batch_delay_us = config.learner_batch_delay_us();
  lo.retention_us = config.decision_log_retention_s() * 1000000;
  lo.replicated = config.has_replicated_log();
  c.learner = std::make_unique<Learner>(c.store.get(), &c.models, c.cache.get(), c.log.get(),
                                        &c.counters, lo, c.clock);
  std::random_device rd;
  const uint64_t salt =
      (static_cast<uint64_t>(rd()) << 32) ^ rd() ^ static_cast<uint64_t>(c.clock());
  core->admin_ = std::make_unique<ModelAdmin>(&c);
  core->decisions_ = std::make_unique<Decisions>(&c, salt);
  core->rewards_ = std::make_unique<Rewards>(&c);
  core->reports_ = std::make_unique<Reports>(&c);
  core->groups_ = std::make_unique<GroupAdmin>(&c, core->reports_.get());
  core->checkpoints_ = std::make_unique<CheckpointWriter>(&c);
  if (absl::Status s = core->Restore(); !s.ok()) return s;
  c.store->StartVerification();  // after the start-up writes: what it finds turns health off
  c.learner->Start();
  return core;
}

BanditCore::~BanditCore() { Shutdown(); }

void BanditCore::Shutdown() {
  if (shut_down_.exchange(true)) return;
  // Create failed before the learner existed (e.g. the store did not open): nothing to stop.
  if (core_.learner == nullptr) return;
  core_.learner->Stop();
  if (absl::Status s = core_.learner->Drain(); !s.ok()) {
    core_.counters.CountError(ErrorKind::kLearnerBatch);
    std::fprintf(stderr, "shutdown drain: %s\n", s.ToString().c_str());
  }
}

bandit::v1::DrainResponse BanditCore::WaitForLearner(const bandit::v1::DrainRequest& req) {
  if (core_.shared_log != nullptr) {
    // On a replicated log: caught up with what the stream holds, not with this replica's log.
    absl::Duration wait = absl::Seconds(1);
    if (req.has_max_wait()) {
      wait = std::clamp(absl::Seconds(req.max_wait().seconds()) +
                            absl::Nanoseconds(req.max_wait().nanos()),
                        absl::ZeroDuration(), absl::Seconds(1));
    }
    const absl::Time deadline = absl::Now() + wait;
    bandit::v1::DrainResponse resp;
    resp.set_caught_up(core_.shared_log->WaitCaughtUp(wait));
    if (req.has_after_applied()) {
      core_.log->WaitForApplied(req.after_applied() + 1,
                                std::max(deadline - absl::Now(), absl::ZeroDuration()));
    }
    resp.set_applied(core_.log->applied_seq());
    resp.set_logged(core_.log->end_seq());
    return resp;
  }
  const uint64_t logged_before = core_.log->visible_seq();
  uint64_t target = logged_before;
  if (req.has_after_applied()) target = std::max(target, req.after_applied() + 1);
  absl::Duration wait = absl::Seconds(1);
  if (req.has_max_wait()) {
    wait = std::clamp(absl::Seconds(req.max_wait().seconds()) +
                          absl::Nanoseconds(req.max_wait().nanos()),
                      absl::ZeroDuration(), absl::Seconds(1));
  }
  bandit::v1::DrainResponse resp;
  resp.set_applied(core_.log->WaitForApplied(target, wait));
  resp.set_logged(core_.log->end_seq());
  resp.set_caught_up(resp.applied() >= logged_before);
  return resp;
}

absl::Status BanditCore::Restore() {
  CoreContext& c = core_;
  absl::StatusOr<std::vector<storage::StoredModel>> stored = c.store->ListModels();
  if (!stored.ok()) return stored.status();
  for (const storage::StoredModel& m : *stored) {
    bandit::v1::Model model = ToApiModel(m.model());
    // Older rows were written before some defaults existed as fields; re-applying is a no-op
    // for current rows.
    spec::ApplySpecDefaults(model.mutable_spec());
    std::shared_ptr<const ModelState> state =
        MakeModelState(m.model_id(), model, RegretOptionsOf(c.config), nullptr);
    // The rejection totals continue from what was stored (before the tail's Drain stores them).
    absl::StatusOr<storage::ModelCounters> stored_counters = c.store->GetCounters(m.model_id());
    if (!stored_counters.ok()) return stored_counters.status();
    if (!stored_counters->has_stored_arms()) {
      // A row from before the arm count was kept: count once (the learner has not started).
      absl::StatusOr<int64_t> arms = c.store->CountArms(m.model_id());
      if (!arms.ok()) return arms.status();
      stored_counters->set_stored_arms(*arms);
      storage::Batch batch = c.store->NewBatch();
      batch.PutCounters(m.model_id(), *stored_counters);
      if (absl::Status s = c.store->Commit(batch); !s.ok()) return s;
    }
    state->runtime->duplicate = stored_counters->duplicate_rewards();
    state->runtime->unknown = stored_counters->unknown_rewards();
    state->runtime->late = stored_counters->late_rewards();
    c.models.Put(std::move(state));
  }
  if (absl::Status s = groups_->Restore(); !s.ok()) return s;
  // The regret estimators first, from the slots as the learner last committed them: draining
  // the tail below finalises samples kept there (Finish rewrites a slot only where the
  // estimator says the sample is held) and observes new ones in order. Restored after the
  // drain, a crash with an unapplied tail left those samples pending in the store for good,
  // and the restarted server's interval differed from a server that never stopped.
  for (const auto& model : c.models.All()) {
    absl::StatusOr<storage::ModelCounters> counters = c.store->GetCounters(model->id());
    if (!counters.ok()) return counters.status();
    std::vector<bandit::RegretSample> reservoir, recent;
    auto collect = [](std::vector<bandit::RegretSample>* out) {
      return [out](int, bandit::RegretSample x) {
        out->push_back(std::move(x));
        return true;
      };
    };
    if (absl::Status s = c.store->ScanRegretSlots(model->id(), storage::RegretPart::kReservoir,
                                                  collect(&reservoir));
        !s.ok())
      return s;
    if (absl::Status s =
            c.store->ScanRegretSlots(model->id(), storage::RegretPart::kRecent, collect(&recent));
        !s.ok())
      return s;
    std::sort(recent.begin(), recent.end(),
              [](const auto& a, const auto& b) { return a.index < b.index; });
    absl::MutexLock lock(&model->regret->mu);
    model->regret->estimator.Restore(DecisionsLearned(*counters), counters->reward_sum(),
                                     std::move(reservoir), std::move(recent));
  }
  if (absl::Status s = c.log->Recover(); !s.ok()) return s;
  // Apply the unapplied tail before serving, so counters and posteriors are current.
  if (absl::Status s = c.learner->Drain(); !s.ok()) return s;
  for (const auto& model : c.models.All()) {
    absl::StatusOr<storage::ModelCounters> counters = c.store->GetCounters(model->id());
    if (!counters.ok()) return counters.status();
    model->runtime->decisions = counters->decisions();
  }
  return absl::OkStatus();
}

}  // namespace server
