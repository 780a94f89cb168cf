#include "server/model_admin.h"

#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"
#include "server/config.h"
#include "server/stored_records.h"
#include "spec/model_spec.h"

namespace server {
namespace {

using bandit::v1::Model;
using bandit::v1::ModelSpec;

storage::StoredModel ToStored(uint64_t model_id, const Model& model) {
  storage::StoredModel stored;
  stored.set_model_id(model_id);
  *stored.mutable_model() = ToModelRecord(model);
  return stored;
}

absl::Status AlreadyExists(const std::string& name) {
  return absl::AlreadyExistsError(absl::StrCat("spec.name: model \"", name, "\" already exists"));
}

absl::Status NotFound(const std::string& name, std::string_view hint = "") {
  return absl::NotFoundError(
      absl::StrCat("spec.name: model \"", name, "\" not found", bandit::Sv(hint)));
}

}  // namespace

absl::StatusOr<Model> ModelAdmin::WithArmCount(const ModelState& state) {
  Model m = state.model;
  // One point read: the learner and ImportModel keep the count in the model's counters.
  absl::StatusOr<storage::ModelCounters> c = core_->store->GetCounters(state.id());
  if (!c.ok()) return c.status();
  m.set_arm_count(c->stored_arms());
  return m;
}

absl::StatusOr<Model> ModelAdmin::CreateModel(const bandit::v1::CreateModelRequest& req) {
  if (core_->shared_log != nullptr) {
    if (absl::Status s = core_->shared_log->CheckServing(); !s.ok()) return s;
    ModelSpec spec = req.spec();
    spec::ApplySpecDefaults(&spec);
    if (absl::Status s = spec::ValidateSpec(spec); !s.ok()) return s;
    if (core_->models.ByName(spec.name()) != nullptr) return AlreadyExists(spec.name());
    return core_->shared_log->CreateModel(req);
  }
  return ApplyCreateModel(req, nullptr);
}

absl::StatusOr<Model> ModelAdmin::ApplyCreateModel(const bandit::v1::CreateModelRequest& req,
                                                   const AlsoCommit& also) {
  ModelSpec spec = req.spec();
  spec::ApplySpecDefaults(&spec);
  if (absl::Status s = spec::ValidateSpec(spec); !s.ok()) return s;
  absl::MutexLock lock(&core_->admin_mu);
  if (core_->models.ByName(spec.name()) != nullptr) return AlreadyExists(spec.name());
  absl::StatusOr<uint64_t> id = core_->store->GetNextModelId();
  if (!id.ok()) return id.status();
  Model m;
  *m.mutable_spec() = spec;
  m.set_version(1);
  SetTimestampMicros(core_->clock(), m.mutable_create_time());
  *m.mutable_update_time() = m.create_time();
  storage::Batch batch = core_->store->NewBatch();
  batch.PutModel(ToStored(*id, m));
  batch.SetNextModelId(*id + 1);
  if (also) also(batch);
  if (absl::Status s = core_->store->Commit(batch); !s.ok()) return s;
  core_->models.Put(MakeModelState(*id, m, RegretOptionsOf(core_->config), nullptr));
  return m;
}

absl::StatusOr<Model> ModelAdmin::GetModel(const bandit::v1::GetModelRequest& req) {
  absl::StatusOr<std::shared_ptr<const ModelState>> m = core_->models.Find(req.name(), "name");
  if (!m.ok()) return m.status();
  return WithArmCount(**m);
}

absl::StatusOr<bandit::v1::ListModelsResponse> ModelAdmin::ListModels() {
  bandit::v1::ListModelsResponse resp;
  for (const auto& state : core_->models.All()) {
    absl::StatusOr<Model> m = WithArmCount(*state);
    if (!m.ok()) return m.status();
    *resp.add_models() = *std::move(m);
  }
  return resp;
}

absl::StatusOr<Model> ModelAdmin::UpdateModel(const bandit::v1::UpdateModelRequest& req) {
  if (core_->shared_log != nullptr) {
    if (absl::Status s = core_->shared_log->CheckServing(); !s.ok()) return s;
    if (absl::Status s = spec::ValidateModelName(req.spec().name(), "spec.name"); !s.ok()) return s;
    if (core_->models.ByName(req.spec().name()) == nullptr) return NotFound(req.spec().name());
    return core_->shared_log->UpdateModel(req);
  }
  return ApplyUpdateModel(req, nullptr);
}

absl::StatusOr<Model> ModelAdmin::ApplyUpdateModel(const bandit::v1::UpdateModelRequest& req,
                                                   const AlsoCommit& also) {
  ModelSpec spec = req.spec();
  if (absl::Status s = spec::ValidateModelName(spec.name(), "spec.name"); !s.ok()) return s;
  spec::ApplySpecDefaults(&spec);
  absl::MutexLock lock(&core_->admin_mu);
  std::shared_ptr<const ModelState> current = core_->models.ByName(spec.name());
  if (current == nullptr) return NotFound(spec.name());
  if (absl::Status s = spec::CheckImmutableFields(current->spec(), spec); !s.ok()) return s;
  if (absl::Status s = spec::ValidateSpec(spec); !s.ok()) return s;
  Model m = current->model;
  *m.mutable_spec() = spec;
  m.set_version(current->version() + 1);
  SetTimestampMicros(core_->clock(), m.mutable_update_time());
  storage::Batch batch = core_->store->NewBatch();
  batch.PutModel(ToStored(current->id(), m));
  if (also) also(batch);
  if (absl::Status s = core_->store->Commit(batch); !s.ok()) return s;
  core_->models.Put(
      MakeModelState(current->id(), m, RegretOptionsOf(core_->config), current.get()));
  return m;
}

absl::Status ModelAdmin::DeleteModel(const bandit::v1::DeleteModelRequest& req) {
  if (core_->shared_log != nullptr) {
    if (absl::Status s = core_->shared_log->CheckServing(); !s.ok()) return s;
    if (absl::StatusOr<std::shared_ptr<const ModelState>> m = core_->models.Find(req.name(), "name");
        !m.ok())
      return m.status();
    return core_->shared_log->DeleteModel(req);
  }
  return ApplyDeleteModel(req, nullptr);
}

absl::Status ModelAdmin::ApplyDeleteModel(const bandit::v1::DeleteModelRequest& req,
                                          const AlsoCommit& also) {
  absl::MutexLock lock(&core_->admin_mu);
  absl::StatusOr<std::shared_ptr<const ModelState>> m = core_->models.Find(req.name(), "name");
  if (!m.ok()) return m.status();
  const uint64_t id = (*m)->id();
  if (std::shared_ptr<const TaskGroupState> g = core_->groups.OfModel(id); g != nullptr) {
    return absl::FailedPreconditionError(absl::StrCat("name: model \"", (*m)->name(),
                                                      "\" is a task of task group \"", g->name,
                                                      "\"; delete the group first"));
  }
  return core_->learner->RunExclusive([&]() -> absl::Status {
    storage::Batch batch = core_->store->NewBatch();
    batch.DeleteModelRow((*m)->name());
    batch.DeleteModelData(id);
    if (also) also(batch);
    if (absl::Status s = core_->store->Commit(batch); !s.ok()) return s;
    // Its pending decisions stay until they expire; the learner then drops them.
    core_->models.Remove(id);
    core_->cache->EraseModel(id);
    return absl::OkStatus();
  });
}

namespace {

// What ImportModel checks before any state is read: the format, the spec, every arm.
absl::StatusOr<std::pair<ModelSpec, std::vector<std::pair<std::string, bandit::Posterior>>>>
ValidateImport(const bandit::v1::ImportModelRequest& req) {
  const bandit::v1::ModelSnapshot& snap = req.snapshot();
  if (snap.format_version() != spec::kSnapshotFormatVersion) {
    return absl::InvalidArgumentError(absl::StrCat("snapshot.format_version ",
                                                   snap.format_version(), " is not supported (",
                                                   spec::kSnapshotFormatVersion, ")"));
  }
  ModelSpec spec = snap.spec();
  spec::ApplySpecDefaults(&spec);
  if (absl::Status s = spec::ValidateSpec(spec); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("snapshot.", s.message()));
  }
  // Every arm is validated before anything is replaced.
  absl::StatusOr<std::vector<std::pair<std::string, bandit::Posterior>>> arms =
      spec::DecodeSnapshotArms(snap, spec);
  if (!arms.ok()) return arms.status();
  return std::make_pair(std::move(spec), *std::move(arms));
}

}  // namespace

absl::StatusOr<bandit::v1::ImportModelResponse> ModelAdmin::ImportModel(
    const bandit::v1::ImportModelRequest& req) {
  if (core_->shared_log != nullptr) {
    // Only what needs no state is checked here; the rest at the import's position in the log.
    if (absl::Status s = ValidateImport(req).status(); !s.ok()) return s;
    if (absl::Status s = core_->shared_log->CheckServing(); !s.ok()) return s;
    return core_->shared_log->ImportModel(req);
  }
  return ApplyImportModel(req, nullptr);
}

absl::StatusOr<bandit::v1::ImportModelResponse> ModelAdmin::ApplyImportModel(
    const bandit::v1::ImportModelRequest& req, const AlsoCommit& also) {
  auto valid = ValidateImport(req);
  if (!valid.ok()) return valid.status();
  const ModelSpec& spec = valid->first;
  const std::vector<std::pair<std::string, bandit::Posterior>>* arms = &valid->second;

  absl::MutexLock lock(&core_->admin_mu);
  std::shared_ptr<const ModelState> current = core_->models.ByName(spec.name());
  uint64_t id = 0;
  Model m;
  if (current == nullptr) {
    if (!req.create()) return NotFound(spec.name(), " (set create)");
    absl::StatusOr<uint64_t> next = core_->store->GetNextModelId();
    if (!next.ok()) return next.status();
    id = *next;
    m.set_version(1);
    SetTimestampMicros(core_->clock(), m.mutable_create_time());
  } else {
    if (absl::Status s = spec::CheckImmutableFields(current->spec(), spec); !s.ok()) return s;
    id = current->id();
    m = current->model;
    m.set_version(current->version() + 1);
  }
  *m.mutable_spec() = spec;
  SetTimestampMicros(core_->clock(), m.mutable_update_time());
  absl::Status s = core_->learner->RunExclusive([&]() -> absl::Status {
    storage::Batch batch = core_->store->NewBatch();
    if (current == nullptr) batch.SetNextModelId(id + 1);
    batch.PutModel(ToStored(id, m));
    // The learner is paused, so the stored counters are current; arms new to the store raise
    // the arm count in the same batch.
    absl::StatusOr<storage::ModelCounters> counters = core_->store->GetCounters(id);
    if (!counters.ok()) return counters.status();
    int64_t added = 0;
    for (const auto& [arm, p] : *arms) {
      absl::StatusOr<std::optional<bandit::Posterior>> old = core_->store->GetArm(id, arm);
      if (!old.ok()) return old.status();
      if (!old->has_value()) ++added;
      batch.PutArm(id, arm, p);
    }
    counters->set_stored_arms(counters->stored_arms() + added);
    batch.PutCounters(id, *counters);
    if (also) also(batch);
    if (absl::Status c = core_->store->Commit(batch); !c.ok()) return c;
    // EraseModel also turns away reader fills that started before the import (ArmCache).
    core_->cache->EraseModel(id);
    core_->models.Put(MakeModelState(id, m, RegretOptionsOf(core_->config), current.get()));
    return absl::OkStatus();
  });
  if (!s.ok()) return s;
  bandit::v1::ImportModelResponse resp;
  *resp.mutable_model() = m;
  resp.set_arms_imported(static_cast<int64_t>(arms->size()));
  return resp;
}

}  // namespace server
