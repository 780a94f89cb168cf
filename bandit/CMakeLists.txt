# The math: posteriors, policies, regret and off-policy estimators. Eigen and Abseil only, no I/O.
add_library(bandit STATIC
  beta_ts.cc
  decaying_epsilon.cc
  epsilon_greedy.cc
  features.cc
  gaussian_max.cc
  incomplete_gamma.cc
  linear_ts.cc
  linucb.cc
  multitask_simulator.cc
  off_policy.cc
  policy.cc
  policy_sharing.cc
  posterior.cc
  regret.cc
  simulator.cc
  softmax.cc
  sparse_scoring.cc
  ucb1.cc)
bandit_module(bandit bandit)
target_link_libraries(bandit PUBLIC Eigen3::Eigen absl::status absl::statusor absl::strings
  absl::span)
