#include "server/arm_reads.h"

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"

namespace server {

absl::StatusOr<std::shared_ptr<const bandit::Posterior>> ReadArm(storage::Store& store,
                                                                 ArmCache& cache,
                                                                 const ModelState& model,
                                                                 std::string_view arm,
                                                                 int64_t now_us) {
  absl::StatusOr<std::shared_ptr<const bandit::Posterior>> p = cache.GetOrLoad(
      model.id(), arm, [&]() -> absl::StatusOr<std::shared_ptr<const bandit::Posterior>> {
        absl::StatusOr<std::optional<bandit::Posterior>> stored = store.GetArm(model.id(), arm);
        if (!stored.ok()) return stored.status();
        if (!stored->has_value()) return model.prior;
        return std::make_shared<const bandit::Posterior>(**std::move(stored));
      });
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

}  // namespace server
