#include "server/group_admin.h"

#include <Eigen/Core>
#include <cmath>
#include <map>
#include <set>
#include <span>
#include <string>
#include <unordered_set>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/types/span.h"
#include "bandit/absl_compat.h"
#include "bandit/features.h"
#include "bandit/policy_sharing.h"
#include "server/arm_reads.h"
#include "server/stored_records.h"
#include "spec/model_spec.h"

namespace server {
namespace {

constexpr int kMaxTasks = 64;

absl::Status GroupNotFound(std::string_view name) {
  return absl::NotFoundError(absl::StrCat("name: task group \"", bandit::Sv(name), "\" not found"));
}

// What CreateGroup checks before any state is read.
absl::Status ValidateGroup(const bandit::v1::TaskGroup& in) {
  if (absl::Status s = spec::ValidateModelName(in.name(), "group.name"); !s.ok()) return s;
  const int n = in.tasks_size();
  if (n == 0) return absl::InvalidArgumentError("group.tasks must name at least one model");
  if (n > kMaxTasks) {
    return absl::InvalidArgumentError(
        absl::StrCat("group.tasks has ", n, " models, more than ", kMaxTasks));
  }
  if (absl::Status s = bandit::ValidateTaskWeights(
          std::span<const double>(in.weights().data(), in.weights().size()), n);
      !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("group.weights: ", s.message()));
  }
  if (!bandit::v1::ExplorationMode_IsValid(in.default_exploration())) {
    return absl::InvalidArgumentError(
        absl::StrCat("group.default_exploration ", in.default_exploration(), " is not known"));
  }
  for (int i = 0; i < n; ++i) {
    if (absl::Status s = spec::ValidateModelName(in.tasks(i), absl::StrCat("group.tasks[", i, "]"));
        !s.ok())
      return s;
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<bandit::v1::TaskGroup> GroupAdmin::CreateGroup(
    const bandit::v1::CreateGroupRequest& req) {
  if (core_->shared_log != nullptr) {
    if (absl::Status s = ValidateGroup(req.group()); !s.ok()) return s;
    if (absl::Status s = core_->shared_log->CheckServing(); !s.ok()) return s;
    return core_->shared_log->CreateGroup(req);
  }
  return ApplyCreateGroup(req, nullptr);
}

absl::StatusOr<bandit::v1::TaskGroup> GroupAdmin::ApplyCreateGroup(
    const bandit::v1::CreateGroupRequest& req, const AlsoCommit& also) {
  const bandit::v1::TaskGroup& in = req.group();
  if (absl::Status s = ValidateGroup(in); !s.ok()) return s;
  const int n = in.tasks_size();
  absl::MutexLock lock(&core_->admin_mu);
  if (core_->groups.ByName(in.name()) != nullptr) {
    return absl::AlreadyExistsError(
        absl::StrCat("group.name: task group \"", in.name(), "\" already exists"));
  }
  auto g = std::make_shared<TaskGroupState>();
  g->name = in.name();
  g->weights.assign(in.weights().begin(), in.weights().end());
  g->default_exploration = in.default_exploration() == bandit::v1::POLICY_SHARING
                               ? bandit::v1::POLICY_SHARING
                               : bandit::v1::OWN;
  g->create_time_us = core_->clock();
  g->recent = std::make_shared<RecentDecisions>(kRecentGroupDecisions);
  std::unordered_set<std::string> seen;
  std::shared_ptr<const ModelState> first;
  for (int i = 0; i < n; ++i) {
    const std::string field = absl::StrCat("group.tasks[", i, "]");
    const std::string& name = in.tasks(i);
    if (!seen.insert(name).second) {
      return absl::InvalidArgumentError(
          absl::StrCat(field, ": model \"", name, "\" is listed twice"));
    }
    std::shared_ptr<const ModelState> m = core_->models.ByName(name);
    if (m == nullptr) {
      return absl::NotFoundError(absl::StrCat(field, ": model \"", name, "\" not found"));
    }
    if (std::shared_ptr<const TaskGroupState> other = core_->groups.OfModel(m->id());
        other != nullptr) {
      return absl::InvalidArgumentError(absl::StrCat(field, ": model \"", name,
                                                     "\" is already a task of task group \"",
                                                     other->name, "\" (a model joins one group)"));
    }
    if (first == nullptr) {
      first = m;
    } else {
      // One feature vector must serve every task: the same layout.
      const bandit::FeatureLayout& a = first->layout;
      const bandit::FeatureLayout& b = m->layout;
      auto mismatch = [&](std::string_view what, auto va, auto vb) {
        return absl::InvalidArgumentError(absl::StrCat(
            field, ": model \"", name, "\" has ", bandit::Sv(what), " ", vb, " but model \"",
            first->name(), "\" has ", va, " (the tasks of a group share one feature layout)"));
      };
      if (a.context_dim != b.context_dim)
        return mismatch("context_dim", a.context_dim, b.context_dim);
      if (a.arm_feature_dim != b.arm_feature_dim) {
        return mismatch("arm_feature_dim", a.arm_feature_dim, b.arm_feature_dim);
      }
      if (a.bias != b.bias) return mismatch("bias", a.bias, b.bias);
    }
    g->tasks.push_back(name);
    g->task_ids.push_back(m->id());
  }
  storage::Batch batch = core_->store->NewBatch();
  batch.PutGroup(g->ToStored());
  if (also) also(batch);
  if (absl::Status s = core_->store->Commit(batch); !s.ok()) return s;
  bandit::v1::TaskGroup out = g->ToApi();
  core_->groups.Put(std::move(g));
  return out;
}

absl::StatusOr<bandit::v1::GetGroupResponse> GroupAdmin::GetGroup(
    const bandit::v1::GetGroupRequest& req) {
  if (absl::Status s = spec::ValidateModelName(req.name(), "name"); !s.ok()) return s;
  std::shared_ptr<const TaskGroupState> g = core_->groups.ByName(req.name());
  if (g == nullptr) return GroupNotFound(req.name());
  bandit::v1::GetGroupResponse resp;
  *resp.mutable_group() = g->ToApi();
  for (const std::string& task : g->tasks) {
    bandit::v1::GetRegretRequest r;
    r.set_model(task);
    absl::StatusOr<bandit::v1::GetRegretResponse> regret = reports_->GetRegret(r);
    if (!regret.ok()) return regret.status();
    *resp.add_task_regret() = *std::move(regret);
  }
  absl::StatusOr<bandit::v1::GroupDiversity> d = Diversity(*g);
  if (!d.ok()) return d.status();
  *resp.mutable_diversity() = *std::move(d);
  return resp;
}

absl::StatusOr<bandit::v1::GroupDiversity> GroupAdmin::Diversity(const TaskGroupState& group) {
  std::vector<std::shared_ptr<const ModelState>> tasks;
  for (uint64_t id : group.task_ids) {
    std::shared_ptr<const ModelState> m = core_->models.ById(id);
    if (m == nullptr) return absl::InternalError("a task of the group has no model");
    tasks.push_back(std::move(m));
  }
  const bandit::FeatureLayout& layout = tasks.front()->layout;
  const int d = layout.dim();
  const std::vector<RecentDecision> recent = group.recent->Snapshot();
  // Arm blocks of phi = e_a (x) x, one per arm seen among the candidates.
  std::map<std::string, Eigen::MatrixXd> blocks;
  for (const RecentDecision& r : recent) {
    for (const std::string& arm : r.arms) blocks.try_emplace(arm, Eigen::MatrixXd::Zero(d, d));
  }
  bandit::v1::GroupDiversity out;
  const int64_t now = core_->clock();
  int64_t n = 0;
  for (const RecentDecision& r : recent) {
    const int k = static_cast<int>(r.arms.size());
    const Eigen::MatrixXd x =
        bandit::BuildFeatures(layout, absl::MakeConstSpan(r.context), r.arm_features, k);
    for (const auto& task : tasks) {
      int best = 0;
      double best_mean = -INFINITY;
      for (int i = 0; i < k; ++i) {
        absl::StatusOr<std::shared_ptr<const bandit::Posterior>> p =
            ReadArm(*core_->store, *core_->cache, *task, r.arms[i], now);
        if (!p.ok()) return p.status();
        const double mean = (*p)->Mean(x.col(bandit::FeatureColumn(layout, i)));
        if (mean > best_mean) {
          best_mean = mean;
          best = i;
        }
      }
      const auto col = x.col(bandit::FeatureColumn(layout, best));
      blocks[r.arms[best]] += col * col.transpose();
      (*out.mutable_greedy_picks())[r.arms[best]] += 1;
      ++n;
    }
  }
  out.set_decisions(static_cast<int64_t>(recent.size()));
  out.set_dimension(d * static_cast<int>(blocks.size()));
  if (n == 0) return out;
  // The matrix is block diagonal, so its eigenvalues are the blocks' and, by the chain rule of
  // entropy, log erank = H(trace_a / trace) + sum_a (trace_a / trace) log erank_a.
  std::vector<double> eigenvalues;
  std::vector<std::pair<double, double>> trace_and_rank;
  double trace = 0.0;
  for (auto& [arm, block] : blocks) {
    const bandit::Spectrum s = bandit::CovarianceSpectrum(block / static_cast<double>(n));
    eigenvalues.insert(eigenvalues.end(), s.eigenvalues.begin(), s.eigenvalues.end());
    trace_and_rank.emplace_back(s.trace, s.effective_rank);
    trace += s.trace;
  }
  std::sort(eigenvalues.begin(), eigenvalues.end());
  for (double e : eigenvalues) out.add_eigenvalues(e);
  out.set_min_eigenvalue(eigenvalues.empty() ? 0.0 : eigenvalues.front());
  if (trace > 0.0) {
    double log_rank = 0.0;
    for (const auto& [t, rank] : trace_and_rank) {
      if (t <= 0.0) continue;
      const double q = t / trace;
      log_rank += -q * std::log(q) + q * std::log(rank);
    }
    out.set_effective_rank(std::exp(log_rank));
  }
  return out;
}

bandit::v1::ListGroupsResponse GroupAdmin::ListGroups() const {
  bandit::v1::ListGroupsResponse resp;
  for (const auto& g : core_->groups.All()) *resp.add_groups() = g->ToApi();
  return resp;
}

absl::Status GroupAdmin::DeleteGroup(const bandit::v1::DeleteGroupRequest& req) {
  if (core_->shared_log != nullptr) {
    if (absl::Status s = spec::ValidateModelName(req.name(), "name"); !s.ok()) return s;
    if (absl::Status s = core_->shared_log->CheckServing(); !s.ok()) return s;
    return core_->shared_log->DeleteGroup(req);
  }
  return ApplyDeleteGroup(req, nullptr);
}

absl::Status GroupAdmin::ApplyDeleteGroup(const bandit::v1::DeleteGroupRequest& req,
                                          const AlsoCommit& also) {
  if (absl::Status s = spec::ValidateModelName(req.name(), "name"); !s.ok()) return s;
  absl::MutexLock lock(&core_->admin_mu);
  if (core_->groups.ByName(req.name()) == nullptr) return GroupNotFound(req.name());
  storage::Batch batch = core_->store->NewBatch();
  batch.DeleteGroup(req.name());
  if (also) also(batch);
  if (absl::Status s = core_->store->Commit(batch); !s.ok()) return s;
  core_->groups.Remove(req.name());
  return absl::OkStatus();
}

absl::Status GroupAdmin::Restore() {
  absl::StatusOr<std::vector<storage::StoredGroup>> stored = core_->store->ListGroups();
  if (!stored.ok()) return stored.status();
  for (const storage::StoredGroup& sg : *stored) {
    for (uint64_t id : sg.task_model_ids()) {
      if (core_->models.ById(id) == nullptr) {
        return absl::DataLossError(
            absl::StrCat("task group \"", sg.name(), "\" names model id ", id, ", which is gone"));
      }
    }
    core_->groups.Put(TaskGroupState::FromStored(sg));
  }
  return absl::OkStatus();
}

}  // namespace server
