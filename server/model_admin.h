// Model administration: create, read, update, delete and import (warm start) models.
//
// A model's spec is stored with its defaults applied (spec/model_spec.h); immutable fields
// (name, dimensions, bias, ridge_lambda, forgetting_half_life) cannot change. Delete and import
// run while the learner applies no batch, and drop the model's cached arms.
//
// Threading: thread-safe; create, update, delete and import serialise on one mutex (shared
// with group administration).
#ifndef SERVER_MODEL_ADMIN_H_
#define SERVER_MODEL_ADMIN_H_

#include <functional>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "bandit/v1/bandit.pb.h"
#include "server/core_context.h"

namespace server {

class ModelAdmin {
 public:
  explicit ModelAdmin(CoreContext* core) : core_(core) {}

  // The stored model (version 1). INVALID_ARGUMENT naming the spec field; ALREADY_EXISTS when
  // the name is taken; the store's error (UNAVAILABLE, DATA_LOSS), nothing stored.
  absl::StatusOr<bandit::v1::Model> CreateModel(const bandit::v1::CreateModelRequest& req);
  // With arm_count. INVALID_ARGUMENT (malformed name), NOT_FOUND, the store's error.
  absl::StatusOr<bandit::v1::Model> GetModel(const bandit::v1::GetModelRequest& req);
  // Every model by name, with arm counts (O(stored arms)). The store's error.
  absl::StatusOr<bandit::v1::ListModelsResponse> ListModels();
  // Replaces the mutable fields; version + 1. INVALID_ARGUMENT naming the field (also for an
  // immutable field that differs); NOT_FOUND; the store's error, nothing changed.
  absl::StatusOr<bandit::v1::Model> UpdateModel(const bandit::v1::UpdateModelRequest& req);
  // Removes the model, its arms, logs and counters; its pending decisions are dropped when they
  // expire. INVALID_ARGUMENT, NOT_FOUND, FAILED_PRECONDITION naming the group when the model is
  // a task of a task group (delete the group first), the store's error.
  absl::Status DeleteModel(const bandit::v1::DeleteModelRequest& req);
  // Replaces (or with req.create, creates) a model's spec and the posteriors of the arms the
  // snapshot lists (other arms keep theirs), validated whole before anything is written. INVALID_ARGUMENT naming the field
  // ("snapshot.arms[3].posterior ..."); NOT_FOUND without create; the store's error.
  absl::StatusOr<bandit::v1::ImportModelResponse> ImportModel(
      const bandit::v1::ImportModelRequest& req);

  // On a replicated log (core->shared_log set) Create / Update / Delete publish the request
  // (checked here first) and answer what this replica's applier made of it; ImportModel checks
  // what needs no state (format_version, the spec, every arm: INVALID_ARGUMENT naming the
  // field), publishes the request in chunks (server/replicated/import_chunks.h) and answers the
  // applier's result at the last chunk (NOT_FOUND, INVALID_ARGUMENT for an immutable field that
  // differs, ... as above, the same on every replica). The applier
  // (server/replicated/replica.h) applies the stream's admin records with the Apply* below: the
  // local change with the contracts above, `also` adding the applier's cursor (and, for an
  // import, the removal of its buffered chunks) to the change's WriteBatch (called just before
  // the commit, not when the request is refused first; may be empty).
  using AlsoCommit = std::function<void(storage::Batch&)>;
  absl::StatusOr<bandit::v1::Model> ApplyCreateModel(const bandit::v1::CreateModelRequest& req,
                                                     const AlsoCommit& also);
  absl::StatusOr<bandit::v1::Model> ApplyUpdateModel(const bandit::v1::UpdateModelRequest& req,
                                                     const AlsoCommit& also);
  absl::Status ApplyDeleteModel(const bandit::v1::DeleteModelRequest& req, const AlsoCommit& also);
  absl::StatusOr<bandit::v1::ImportModelResponse> ApplyImportModel(
      const bandit::v1::ImportModelRequest& req, const AlsoCommit& also);

 private:
  absl::StatusOr<bandit::v1::Model> WithArmCount(const ModelState& state);
  CoreContext* const core_;  // core_->admin_mu serialises create / update / delete / import
};

}  // namespace server

#endif  // SERVER_MODEL_ADMIN_H_
