#include "server/decision_features.h"

namespace server {

Eigen::MatrixXd DecisionFeatures(const bandit::FeatureLayout& layout,
                                 const storage::PendingDecision& p) {
  const int k = p.candidate_arms_size();
  const int cols = layout.arm_feature_dim > 0 ? k : 1;
  Eigen::MatrixXd x(layout.dim(), cols);
  Eigen::Map<const Eigen::VectorXd> context(p.context().data(), p.context_size());
  for (int c = 0; c < cols; ++c) {
    bandit::WriteSharedPart(layout, context, x, c);
    if (layout.arm_feature_dim > 0) {
      x.col(c).segment(layout.arm_offset(), layout.arm_feature_dim) =
          Eigen::Map<const Eigen::VectorXd>(p.arm_features().data() + c * layout.arm_feature_dim,
                                            layout.arm_feature_dim);
    }
  }
  return x;
}

void SetTimestampMicros(int64_t us, google::protobuf::Timestamp* ts) {
  int64_t s = us / 1000000, rem = us % 1000000;
  if (rem < 0) {
    rem += 1000000;
    --s;
  }
  ts->set_seconds(s);
  ts->set_nanos(static_cast<int32_t>(rem * 1000));
}

int64_t TimestampMicros(const google::protobuf::Timestamp& ts) {
  return ts.seconds() * 1000000 + ts.nanos() / 1000;
}

bandit::v1::DecisionRecord ToDecisionRecord(const ModelState& model,
                                            const storage::PendingDecision& p, double reward,
                                            bool rewarded, int64_t finalize_us) {
  bandit::v1::DecisionRecord r;
  r.set_model(model.name());
  r.set_event_id(p.event_id());
  SetTimestampMicros(p.decision_time_us(), r.mutable_decision_time());
  SetTimestampMicros(finalize_us, r.mutable_finalize_time());
  *r.mutable_context() = p.context();
  *r.mutable_candidate_arms() = p.candidate_arms();
  *r.mutable_arm_features() = p.arm_features();
  r.set_chosen_index(p.chosen_index());
  r.set_chosen_arm(p.candidate_arms(p.chosen_index()));
  r.set_propensity(p.propensity());
  r.set_policy(p.policy());
  r.set_model_version(p.model_version());
  r.set_reward(reward);
  r.set_outcome(rewarded ? bandit::v1::REWARDED : bandit::v1::DEFAULTED);
  return r;
}

}  // namespace server
