// Conversions between a stored decision and what the math and the decision log need.
//
// Threading: pure functions.
#ifndef SERVER_DECISION_FEATURES_H_
#define SERVER_DECISION_FEATURES_H_

#include <cstdint>

#include <Eigen/Core>

#include "bandit/features.h"
#include "server/model_registry.h"
#include "storage/store.h"

namespace server {

// The candidates' feature vectors x_{t,a}: layout.dim() x K, or x 1 when the model has no
// per-arm features (every candidate shares the context).
Eigen::MatrixXd DecisionFeatures(const bandit::FeatureLayout& layout,
                                 const storage::PendingDecision& pending);

bandit::v1::DecisionRecord ToDecisionRecord(const ModelState& model,
                                            const storage::PendingDecision& pending, double reward,
                                            bool rewarded, int64_t finalize_us);

void SetTimestampMicros(int64_t us, google::protobuf::Timestamp* ts);
int64_t TimestampMicros(const google::protobuf::Timestamp& ts);

}  // namespace server

#endif  // SERVER_DECISION_FEATURES_H_
