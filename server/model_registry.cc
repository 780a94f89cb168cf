#include "server/model_registry.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"
#include "spec/model_spec.h"

namespace server {

std::shared_ptr<const ModelState> MakeModelState(uint64_t model_id, const bandit::v1::Model& model,
                                                 const bandit::RegretOptions& regret_options,
                                                 const ModelState* previous) {
  auto state = std::make_shared<ModelState>();
  state->model_id = model_id;
  state->model = model;
  state->model.clear_arm_count();
  const bandit::v1::ModelSpec& spec = model.spec();
  state->layout = spec::ToFeatureLayout(spec);
  state->posterior_options = spec::ToPosteriorOptions(spec);
  state->policy = bandit::MakePolicy(spec::ToPolicyConfig(spec));
  state->prior =
      std::make_shared<const bandit::Posterior>(state->layout.dim(), state->posterior_options);
  state->reward_window_us = spec::RewardWindowMicros(spec);
  if (previous != nullptr) {
    state->regret = previous->regret;
    state->runtime = previous->runtime;
  } else {
    bandit::RegretOptions o = regret_options;
    o.seed = spec.seed() ^ model_id;
    state->regret = std::make_shared<RegretTracker>(o);
    state->runtime = std::make_shared<RuntimeCounters>();
  }
  return state;
}

absl::StatusOr<std::shared_ptr<const ModelState>> ModelRegistry::Find(
    std::string_view name, std::string_view field) const {
  if (absl::Status s = spec::ValidateModelName(name, field); !s.ok()) return s;
  std::shared_ptr<const ModelState> m = ByName(name);
  if (m == nullptr) {
    return absl::NotFoundError(
        absl::StrCat(bandit::Sv(field), ": model \"", bandit::Sv(name), "\" not found"));
  }
  return m;
}

std::shared_ptr<const ModelState> ModelRegistry::ByName(std::string_view name) const {
  absl::ReaderMutexLock lock(&mu_);
  auto it = by_name_.find(std::string(name));
  return it == by_name_.end() ? nullptr : it->second;
}

std::shared_ptr<const ModelState> ModelRegistry::ById(uint64_t id) const {
  absl::ReaderMutexLock lock(&mu_);
  auto it = by_id_.find(id);
  return it == by_id_.end() ? nullptr : it->second;
}

std::vector<std::shared_ptr<const ModelState>> ModelRegistry::All() const {
  absl::ReaderMutexLock lock(&mu_);
  std::vector<std::shared_ptr<const ModelState>> out;
  for (const auto& [name, state] : by_name_) out.push_back(state);
  std::sort(out.begin(), out.end(),
            [](const auto& a, const auto& b) { return a->name() < b->name(); });
  return out;
}

void ModelRegistry::Put(std::shared_ptr<const ModelState> state) {
  absl::MutexLock lock(&mu_);
  by_id_[state->id()] = state;
  by_name_[state->name()] = std::move(state);
}

void ModelRegistry::Remove(uint64_t id) {
  absl::MutexLock lock(&mu_);
  auto it = by_id_.find(id);
  if (it == by_id_.end()) return;
  by_name_.erase(it->second->name());
  by_id_.erase(it);
}

}  // namespace server
