#include "server/arm_reads.h"

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"

namespace server {

namespace {

// What readers see of a loaded posterior: aged to now with forgetting (the aged copy replaces
// the cached entry), checked against the model's dimension.
absl::StatusOr<std::shared_ptr<const bandit::Posterior>> AsOfNow(
    ArmCache& cache, const ModelState& model, std::string_view arm, int64_t now_us,
    absl::StatusOr<std::shared_ptr<const bandit::Posterior>> p) {
  if (!p.ok()) return p.status();
  if (model.posterior_options.forgetting_half_life > 0 && (*p)->update_count() > 0) {
    const double now_s = now_us * 1e-6;
    const double quantum =
        model.posterior_options.forgetting_half_life / bandit::Posterior::kTimeQuantaPerHalfLife;
    if (now_s - (*p)->reference_time() >= quantum) {
      auto aged = std::make_shared<const bandit::Posterior>((*p)->DiscountedTo(now_s));
      if (aged->reference_time() > (*p)->reference_time()) {
        cache.ReplaceIfCurrent(model.id(), arm, *p, aged);
        p = std::move(aged);
      }
    }
  }
  if ((*p)->dim() != model.layout.dim()) {
    return absl::InternalError(absl::StrCat("arm \"", bandit::Sv(arm), "\" of model \"",
                                            model.name(), "\" has a stored posterior of dimension ",
                                            (*p)->dim(), ", not ", model.layout.dim()));
  }
  return p;
}

}  // namespace

absl::StatusOr<std::shared_ptr<const bandit::Posterior>> ReadArm(storage::Store& store,
                                                                 ArmCache& cache,
                                                                 const ModelState& model,
                                                                 std::string_view arm,
                                                                 int64_t now_us) {
  return AsOfNow(
      cache, model, arm, now_us,
      cache.GetOrLoad(model.id(), arm,
                      [&]() -> absl::StatusOr<std::shared_ptr<const bandit::Posterior>> {
                        absl::StatusOr<std::optional<bandit::Posterior>> stored =
                            store.GetArm(model.id(), arm);
                        if (!stored.ok()) return stored.status();
                        if (!stored->has_value()) return model.prior;
                        return std::make_shared<const bandit::Posterior>(**std::move(stored));
                      }));
}

absl::Status ReadArms(storage::Store& store, ArmCache& cache, const ModelState& model, int k,
                      absl::FunctionRef<std::string_view(int)> arm_id, int64_t now_us,
                      std::vector<std::shared_ptr<const bandit::Posterior>>* out) {
  struct Miss {
    int index;
    uint64_t ticket;
  };
  thread_local std::vector<Miss> misses;
  thread_local std::vector<std::string_view> miss_ids;
  thread_local std::vector<std::optional<bandit::Posterior>> stored;
  misses.clear();
  miss_ids.clear();
  out->resize(k);
  for (int i = 0; i < k; ++i) {
    uint64_t ticket = 0;
    (*out)[i] = cache.Lookup(model.id(), arm_id(i), &ticket);
    if ((*out)[i] == nullptr) {
      misses.push_back({i, ticket});
      miss_ids.push_back(arm_id(i));
    }
  }
  if (!misses.empty()) {
    if (absl::Status s = store.GetArms(model.id(), miss_ids, &stored); !s.ok()) return s;
    for (size_t m = 0; m < misses.size(); ++m) {
      std::shared_ptr<const bandit::Posterior> loaded =
          stored[m].has_value() ? std::make_shared<const bandit::Posterior>(*std::move(stored[m]))
                                : model.prior;
      (*out)[misses[m].index] =
          cache.Fill(model.id(), miss_ids[m], misses[m].ticket, std::move(loaded));
    }
  }
  for (int i = 0; i < k; ++i) {
    absl::StatusOr<std::shared_ptr<const bandit::Posterior>> p =
        AsOfNow(cache, model, arm_id(i), now_us, std::move((*out)[i]));
    if (!p.ok()) return p.status();
    (*out)[i] = *std::move(p);
  }
  return absl::OkStatus();
}

}  // namespace server
