#include "bandit/policy.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <new>
#include <string>
#include <vector>

#include "bandit/policies_internal.h"
#include "bandit/posterior.h"
#include "bandit/random.h"
#include "tests/testutil/status_matchers.h"

// Allocation counter for the "warmed-up Choose does not allocate" test: counts every global
// operator new while enabled (only the test thread enables it). Eigen's heap goes through
// malloc directly and is not seen here; the policies hold no Eigen temporaries by design
// (noalias GEMV into a preallocated scratch vector).
namespace {
std::atomic<bool> g_count_allocations{false};
std::atomic<long> g_allocations{0};
}  // namespace

// noinline: GCC otherwise inlines the pair into call sites and flags free() on memory from a
// new-expression (-Wmismatched-new-delete), though the replacement makes them match.
__attribute__((noinline)) void* operator new(std::size_t size) {
  if (g_count_allocations.load(std::memory_order_relaxed)) g_allocations.fetch_add(1);
  if (void* p = std::malloc(size == 0 ? 1 : size)) return p;
  throw std::bad_alloc();
}
__attribute__((noinline)) void operator delete(void* p) noexcept { std::free(p); }
__attribute__((noinline)) void operator delete(void* p, std::size_t) noexcept { std::free(p); }

namespace bandit {
namespace {

using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr int kDim = 3;
constexpr int kArms = 5;

// Five arms trained with a few random updates each (different counts and success rates, so
// the arms differ in mean, sd and weight), and per-arm feature columns with a bias entry.
struct Fixture {
  std::vector<Posterior> posteriors;
  std::vector<const Posterior*> pointers;
  Eigen::MatrixXd features;

  explicit Fixture(uint64_t seed, int arms = kArms, int updates_base = 3) {
    Rng rng(seed);
    posteriors.reserve(arms);
    for (int k = 0; k < arms; ++k) {
      Posterior p(kDim, PosteriorOptions{});
      const double success = 0.2 + 0.6 * k / std::max(arms - 1, 1);
      for (int t = 0; t < updates_base + 2 * k; ++t) {
        Eigen::VectorXd x(kDim);
        x << 1.0, rng.Normal(), rng.Normal();
        p.Update(x, rng.Uniform() < success ? 1.0 : 0.0);
      }
      posteriors.push_back(std::move(p));
    }
    for (const Posterior& p : posteriors) pointers.push_back(&p);
    features.resize(kDim, arms);
    for (int k = 0; k < arms; ++k) features.col(k) << 1.0, 0.5 * rng.Normal(), 0.5 * rng.Normal();
  }

  Candidates candidates(int64_t round = 0) const {
    return Candidates{features, std::span<const Posterior* const>(pointers), round};
  }
};

PolicyConfig Config(PolicyKind kind) {
  PolicyConfig c;
  c.kind = kind;
  c.alpha = 1.0;
  c.ts_scale = 1.0;
  c.epsilon = 0.3;
  c.decay = 50.0;
  c.ucb_c = 0.5;
  c.temperature = 0.2;
  return c;
}

bool IsIntegrated(PolicyKind kind) {
  return kind == PolicyKind::kLinearTs || kind == PolicyKind::kBetaTs;
}

constexpr PolicyKind kAllKinds[] = {
    PolicyKind::kLinUcb,          PolicyKind::kLinearTs, PolicyKind::kEpsilonGreedy,
    PolicyKind::kDecayingEpsilon, PolicyKind::kUcb1,     PolicyKind::kBetaTs,
    PolicyKind::kSoftmax,
};

// ---------------------------------------------------------------------------------------------
// Names and validation.

TEST(PolicyKindTest, NamesRoundTrip) {
  for (PolicyKind kind : kAllKinds) {
    absl::StatusOr<PolicyKind> parsed = ParsePolicyKind(PolicyKindName(kind));
    ASSERT_THAT(parsed, IsOk());
    EXPECT_EQ(*parsed, kind);
  }
  EXPECT_EQ(PolicyKindName(PolicyKind::kLinearTs), "linear_ts");
  EXPECT_THAT(ParsePolicyKind("thompson"),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("thompson")));
}

TEST(ValidatePolicyConfigTest, DefaultIsValid) {
  EXPECT_THAT(ValidatePolicyConfig(PolicyConfig{}), IsOk());
}

TEST(ValidatePolicyConfigTest, RejectsBadFieldsNamingThem) {
  struct Case {
    const char* field;
    void (*mutate)(PolicyConfig&);
  };
  const Case cases[] = {
      {"alpha", [](PolicyConfig& c) { c.alpha = -1.0; }},
      {"alpha", [](PolicyConfig& c) { c.alpha = std::nan(""); }},
      {"ts_scale", [](PolicyConfig& c) { c.ts_scale = 0.0; }},
      {"epsilon", [](PolicyConfig& c) { c.epsilon = 1.5; }},
      {"epsilon", [](PolicyConfig& c) { c.epsilon = -0.1; }},
      {"decay", [](PolicyConfig& c) { c.decay = 0.0; }},
      {"ucb_c", [](PolicyConfig& c) { c.ucb_c = -2.0; }},
      {"temperature", [](PolicyConfig& c) { c.temperature = 0.0; }},
      {"exploration_floor", [](PolicyConfig& c) { c.exploration_floor = 1.01; }},
      {"optimistic_value", [](PolicyConfig& c) { c.optimistic_value = INFINITY; }},
      {"optimistic_count", [](PolicyConfig& c) { c.optimistic_count = -1.0; }},
      {"kind", [](PolicyConfig& c) { c.kind = static_cast<PolicyKind>(99); }},
  };
  for (const Case& c : cases) {
    PolicyConfig config;
    c.mutate(config);
    EXPECT_THAT(ValidatePolicyConfig(config),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr(c.field)))
        << c.field;
  }
  PolicyConfig config;
  config.alpha = -1.0;
  EXPECT_THAT(ValidatePolicyConfig(config),
              StatusIs(absl::StatusCode::kInvalidArgument, "alpha must be >= 0, got -1"));
}

// ---------------------------------------------------------------------------------------------
// The scoring kernel.

TEST(ScoreCandidatesTest, MatchesPosteriorMeanAndStdDev) {
  Fixture f(1);
  std::vector<double> means, sds;
  ScoreCandidates(f.candidates(), &means, &sds);
  ASSERT_EQ(means.size(), static_cast<size_t>(kArms));
  ASSERT_EQ(sds.size(), static_cast<size_t>(kArms));
  for (int k = 0; k < kArms; ++k) {
    EXPECT_NEAR(means[k], f.posteriors[k].Mean(f.features.col(k)), 1e-12);
    EXPECT_NEAR(sds[k], f.posteriors[k].StdDev(f.features.col(k)), 1e-12);
  }
}

TEST(ScoreCandidatesTest, SharedColumnIsUsedForEveryCandidate) {
  Fixture f(2);
  const Eigen::MatrixXd shared = f.features.col(1);  // dim x 1
  const Eigen::MatrixXd replicated = shared.replicate(1, kArms);
  const Candidates one{shared, f.pointers, 0};
  const Candidates all{replicated, f.pointers, 0};
  std::vector<double> m1, s1, m2, s2;
  ScoreCandidates(one, &m1, &s1);
  ScoreCandidates(all, &m2, &s2);
  for (int k = 0; k < kArms; ++k) {
    EXPECT_NEAR(m1[k], f.posteriors[k].Mean(shared.col(0)), 1e-12);
    EXPECT_NEAR(s1[k], f.posteriors[k].StdDev(shared.col(0)), 1e-12);
    EXPECT_EQ(m1[k], m2[k]);
    EXPECT_EQ(s1[k], s2[k]);
  }
  // And the policies see the same thing either way.
  for (PolicyKind kind : kAllKinds) {
    auto policy = MakePolicy(Config(kind));
    std::vector<double> p1, p2;
    policy->Probabilities(one, &p1);
    policy->Probabilities(all, &p2);
    EXPECT_EQ(p1, p2) << PolicyKindName(kind);
  }
}

// ---------------------------------------------------------------------------------------------
// Propensities: for every policy they form a distribution, match Choose's empirical
// frequencies, and Choose reports the same number.

struct PropensityCase {
  PolicyKind kind;
  double floor;
  bool optimistic;
};

std::string CaseName(const testing::TestParamInfo<PropensityCase>& info) {
  std::string name(PolicyKindName(info.param.kind));
  if (info.param.floor > 0) name += "_floor";
  if (info.param.optimistic) name += "_optimistic";
  return name;
}

class PropensityTest : public testing::TestWithParam<PropensityCase> {};

TEST_P(PropensityTest, MatchesChoiceFrequenciesAndSumsToOne) {
  const PropensityCase& pc = GetParam();
  PolicyConfig config = Config(pc.kind);
  config.exploration_floor = pc.floor;
  if (pc.optimistic) {
    config.optimistic_value = 1.0;
    config.optimistic_count = 4.0;
  }
  ASSERT_THAT(ValidatePolicyConfig(config), IsOk());
  auto policy = MakePolicy(config);
  Fixture f(3);
  const Candidates candidates = f.candidates(/*round=*/40);

  std::vector<double> probs;
  policy->Probabilities(candidates, &probs);
  ASSERT_EQ(probs.size(), static_cast<size_t>(kArms));
  // The quadrature bounds for the integrated propensities are ~1e-6; allow 1e-4 there.
  const double sum_tol = IsIntegrated(pc.kind) ? 1e-4 : 1e-6;
  double sum = 0.0;
  for (double p : probs) {
    EXPECT_GE(p, pc.floor / kArms - 1e-15);
    EXPECT_LE(p, 1.0);
    sum += p;
  }
  EXPECT_NEAR(sum, 1.0, sum_tol);

  constexpr int kDraws = 100000;
  std::vector<int> counts(kArms, 0);
  Rng rng(12345);
  Decision d;
  for (int t = 0; t < kDraws; ++t) {
    policy->Choose(candidates, rng, &d);
    ASSERT_GE(d.chosen, 0);
    ASSERT_LT(d.chosen, kArms);
    ++counts[d.chosen];
    if (t < 300) {
      EXPECT_NEAR(d.propensity, policy->ProbabilityOf(candidates, d.chosen), 1e-12);
      // Linear TS computes the full distribution on one shared grid (ProbabilitiesOfMax), a
      // different quadrature from the per-arm one: they agree within its 1e-5 error budget.
      EXPECT_NEAR(d.propensity, probs[d.chosen], pc.kind == PolicyKind::kLinearTs ? 1e-5 : 1e-12);
      EXPECT_GT(d.propensity, 0.0);
      // The ranking holds every candidate once, best score first.
      ASSERT_EQ(d.ranking.size(), static_cast<size_t>(kArms));
      std::vector<bool> seen(kArms, false);
      for (size_t i = 0; i < d.ranking.size(); ++i) {
        seen[d.ranking[i].index] = true;
        if (i > 0) {
          EXPECT_GE(d.ranking[i - 1].score, d.ranking[i].score);
        }
      }
      EXPECT_EQ(std::count(seen.begin(), seen.end(), true), kArms);
    }
  }
  for (int k = 0; k < kArms; ++k) {
    // counts[k] ~ Binomial(n, p_k): 4 standard errors, plus the integration error of p_k.
    const double p = probs[k];
    const double tol =
        4.0 * std::sqrt(p * (1.0 - p) / kDraws) + (IsIntegrated(pc.kind) ? 1e-4 : 1e-12);
    EXPECT_NEAR(static_cast<double>(counts[k]) / kDraws, p, tol) << "arm " << k;
  }
}

std::vector<PropensityCase> AllPropensityCases() {
  std::vector<PropensityCase> cases;
  for (PolicyKind kind : kAllKinds) {
    cases.push_back({kind, 0.0, false});
    cases.push_back({kind, 0.2, false});
  }
  for (PolicyKind kind : {PolicyKind::kLinearTs, PolicyKind::kEpsilonGreedy, PolicyKind::kUcb1,
                          PolicyKind::kBetaTs, PolicyKind::kSoftmax}) {
    cases.push_back({kind, 0.1, true});
  }
  return cases;
}

INSTANTIATE_TEST_SUITE_P(AllPolicies, PropensityTest, testing::ValuesIn(AllPropensityCases()),
                         CaseName);

// With identical posteriors and a shared context every deterministic policy ties everywhere:
// ties must be broken uniformly and the propensities must say 1/K.
TEST(TieBreakingTest, IdenticalArmsAreChosenUniformly) {
  Fixture f(4);
  std::vector<const Posterior*> same(kArms, &f.posteriors[2]);
  const Eigen::MatrixXd shared = f.features.col(0);
  const Candidates candidates{shared, same, 0};
  for (PolicyKind kind : {PolicyKind::kLinUcb, PolicyKind::kEpsilonGreedy, PolicyKind::kUcb1,
                          PolicyKind::kSoftmax, PolicyKind::kLinearTs}) {
    auto policy = MakePolicy(Config(kind));
    std::vector<double> probs;
    policy->Probabilities(candidates, &probs);
    for (double p : probs) EXPECT_NEAR(p, 1.0 / kArms, 1e-9) << PolicyKindName(kind);
    constexpr int kDraws = 20000;
    std::vector<int> counts(kArms, 0);
    Rng rng(99);
    Decision d;
    // Linear TS logs one arm's ProbabilityOfMax, a numerical integral with float CDF tails and
    // no renormalisation (gaussian_max.h: relative error ~1e-7; 1.6e-8 here).
    const double tolerance = kind == PolicyKind::kLinearTs ? 1e-7 : 1e-9;
    for (int t = 0; t < kDraws; ++t) {
      policy->Choose(candidates, rng, &d);
      ++counts[d.chosen];
      EXPECT_NEAR(d.propensity, 1.0 / kArms, tolerance) << PolicyKindName(kind);
    }
    const double sigma = std::sqrt(0.2 * 0.8 / kDraws);
    for (int k = 0; k < kArms; ++k) {
      EXPECT_NEAR(static_cast<double>(counts[k]) / kDraws, 0.2, 4 * sigma)
          << PolicyKindName(kind) << " arm " << k;
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Policy-specific behaviour.

TEST(LinearTsTest, SampledScoreHasPosteriorMeanAndVariance) {
  Fixture f(5);
  PolicyConfig config = Config(PolicyKind::kLinearTs);
  config.ts_scale = 0.7;
  auto policy = MakePolicy(config);
  const Candidates candidates = f.candidates();
  constexpr int kDraws = 100000;
  std::vector<double> sum(kArms, 0.0), sum_sq(kArms, 0.0);
  Rng rng(2024);
  Decision d;
  for (int t = 0; t < kDraws; ++t) {
    policy->Choose(candidates, rng, &d);
    for (const ArmScore& s : d.ranking) {
      sum[s.index] += s.score;
      sum_sq[s.index] += s.score * s.score;
    }
  }
  for (int k = 0; k < kArms; ++k) {
    const double mean = f.posteriors[k].Mean(f.features.col(k));
    const double sd = 0.7 * f.posteriors[k].StdDev(f.features.col(k));
    const double sample_mean = sum[k] / kDraws;
    const double sample_var = (sum_sq[k] - kDraws * sample_mean * sample_mean) / (kDraws - 1);
    // CLT: the sample mean has sd sd/sqrt(n); the sample variance of a normal has sd
    // sd^2 sqrt(2/(n-1)). Four of each.
    EXPECT_NEAR(sample_mean, mean, 4.0 * sd / std::sqrt(kDraws)) << "arm " << k;
    EXPECT_NEAR(sample_var, sd * sd, 4.0 * sd * sd * std::sqrt(2.0 / (kDraws - 1))) << "arm " << k;
  }
}

TEST(LinUcbTest, ScoreIsMeanPlusAlphaSd) {
  Fixture f(6);
  PolicyConfig config = Config(PolicyKind::kLinUcb);
  config.alpha = 2.5;
  auto policy = MakePolicy(config);
  Rng rng(1);
  Decision d;
  policy->Choose(f.candidates(), rng, &d);
  double best = -INFINITY;
  int best_k = -1;
  for (const ArmScore& s : d.ranking) {
    const double mean = f.posteriors[s.index].Mean(f.features.col(s.index));
    const double sd = f.posteriors[s.index].StdDev(f.features.col(s.index));
    EXPECT_NEAR(s.mean, mean, 1e-12);
    EXPECT_NEAR(s.sd, sd, 1e-12);
    EXPECT_NEAR(s.score, mean + 2.5 * sd, 1e-12);
    if (s.score > best) {
      best = s.score;
      best_k = s.index;
    }
  }
  EXPECT_EQ(d.chosen, best_k);
  EXPECT_EQ(d.propensity, 1.0);
  EXPECT_EQ(d.ranking[0].index, best_k);
}

TEST(EpsilonGreedyTest, OptimisticInitialisationMakesUnplayedArmGreedy) {
  Fixture f(7);
  Posterior fresh(kDim, PosteriorOptions{});
  std::vector<const Posterior*> arms = f.pointers;
  arms[3] = &fresh;
  const Candidates candidates{f.features, arms, 0};
  PolicyConfig config = Config(PolicyKind::kEpsilonGreedy);
  config.epsilon = 0.1;
  config.optimistic_value = 10.0;
  config.optimistic_count = 1.0;
  auto policy = MakePolicy(config);
  std::vector<double> probs;
  policy->Probabilities(candidates, &probs);
  // n = 0 for the fresh arm, so its adjusted mean is v0 = 10, far above any trained arm
  // (whose adjusted means are (n m + 10) / (n + 1) <= ~3.3 for n >= 3 and |m| < 1.5).
  for (int k = 0; k < kArms; ++k) {
    EXPECT_NEAR(probs[k], (k == 3 ? 0.9 : 0.0) + 0.1 / kArms, 1e-12) << k;
  }
}

TEST(DecayingEpsilonTest, EpsilonHalvesAfterDecayRounds) {
  PolicyConfig config = Config(PolicyKind::kDecayingEpsilon);
  config.epsilon = 1.0;
  config.decay = 100.0;
  const DecayingEpsilonPolicy policy(config);
  EXPECT_EQ(policy.Epsilon(0), 1.0);
  EXPECT_DOUBLE_EQ(policy.Epsilon(100), 0.5);
  EXPECT_DOUBLE_EQ(policy.Epsilon(300), 0.25);

  Fixture f(8);
  auto p = MakePolicy(config);
  std::vector<double> at0, at100;
  p->Probabilities(f.candidates(0), &at0);
  p->Probabilities(f.candidates(100), &at100);
  for (double q : at0) EXPECT_NEAR(q, 1.0 / kArms, 1e-12);
  const auto greedy = std::max_element(at100.begin(), at100.end()) - at100.begin();
  for (int k = 0; k < kArms; ++k) {
    EXPECT_NEAR(at100[k], (k == greedy ? 0.5 : 0.0) + 0.5 / kArms, 1e-12);
  }
}

TEST(Ucb1Test, ScoresFollowTheFormulaAndUnplayedArmsComeFirst) {
  Fixture f(9);
  PolicyConfig config = Config(PolicyKind::kUcb1);
  config.ucb_c = 2.0;
  auto policy = MakePolicy(config);
  Rng rng(3);
  Decision d;
  policy->Choose(f.candidates(), rng, &d);
  double total = 0.0;
  for (const Posterior& p : f.posteriors) total += p.weight_sum();
  for (const ArmScore& s : d.ranking) {
    const Posterior& p = f.posteriors[s.index];
    const double mean = p.reward_sum() / p.weight_sum();
    EXPECT_NEAR(s.mean, mean, 1e-12);
    EXPECT_NEAR(s.score, mean + 2.0 * std::sqrt(std::log(total) / p.weight_sum()), 1e-12);
  }

  Posterior fresh_a(kDim, PosteriorOptions{}), fresh_b(kDim, PosteriorOptions{});
  std::vector<const Posterior*> arms = f.pointers;
  arms[1] = &fresh_a;
  arms[4] = &fresh_b;
  std::vector<double> probs;
  policy->Probabilities(Candidates{f.features, arms, 0}, &probs);
  EXPECT_THAT(probs, testing::ElementsAre(0.0, 0.5, 0.0, 0.0, 0.5));
}

TEST(SoftmaxTest, ProbabilitiesAreBoltzmannWeights) {
  Fixture f(10);
  PolicyConfig config = Config(PolicyKind::kSoftmax);
  config.temperature = 0.05;  // small: exp(mean / T) would overflow without the max shift
  auto policy = MakePolicy(config);
  std::vector<double> probs;
  policy->Probabilities(f.candidates(), &probs);
  double z = 0.0;
  std::vector<double> w(kArms);
  for (int k = 0; k < kArms; ++k) {
    w[k] = std::exp(f.posteriors[k].Mean(f.features.col(k)) / 0.05);
    z += w[k];
  }
  for (int k = 0; k < kArms; ++k) EXPECT_NEAR(probs[k], w[k] / z, 1e-12);
}

TEST(BetaTsTest, IncompleteBetaMatchesClosedForms) {
  for (double x : {1e-6, 0.01, 0.3, 0.5, 0.77, 0.999}) {
    EXPECT_NEAR(internal::RegularizedIncompleteBeta(1.0, 4.0, x), 1.0 - std::pow(1.0 - x, 4),
                1e-13);
    EXPECT_NEAR(internal::RegularizedIncompleteBeta(3.0, 1.0, x), x * x * x, 1e-13);
    EXPECT_NEAR(internal::RegularizedIncompleteBeta(2.0, 2.0, x), 3 * x * x - 2 * x * x * x, 1e-13);
  }
  // Symmetry I_x(a, b) = 1 - I_{1-x}(b, a) at non-integer parameters.
  EXPECT_NEAR(internal::RegularizedIncompleteBeta(7.5, 30.25, 0.2),
              1.0 - internal::RegularizedIncompleteBeta(30.25, 7.5, 0.8), 1e-13);
}

TEST(BetaTsTest, ProbabilityOfMaxMatchesClosedForms) {
  // Uniform X1 against X2 with density 2x: P(X2 > X1) = int 2x * x dx = 2/3.
  const std::vector<double> a = {1.0, 2.0}, b = {1.0, 1.0};
  EXPECT_NEAR(internal::ProbabilityOfMaxBeta(a, b, 1), 2.0 / 3.0, 1e-8);
  EXPECT_NEAR(internal::ProbabilityOfMaxBeta(a, b, 0), 1.0 / 3.0, 1e-8);
  // Three uniforms: 1/3 each.
  const std::vector<double> u(3, 1.0);
  EXPECT_NEAR(internal::ProbabilityOfMaxBeta(u, u, 2), 1.0 / 3.0, 1e-8);
  // A sharp arm against a flat one: P(uniform > X) = E[1 - X] = b / (a + b) for X ~ Beta(a, b).
  const std::vector<double> a2 = {1.0, 300.0}, b2 = {1.0, 700.0};
  EXPECT_NEAR(internal::ProbabilityOfMaxBeta(a2, b2, 0), 0.7, 1e-7);
  EXPECT_NEAR(internal::ProbabilityOfMaxBeta(a2, b2, 1), 0.3, 1e-7);
}

// ---------------------------------------------------------------------------------------------
// Reproducibility and allocation.

TEST(DeterminismTest, SameSeedAndEventGiveTheSameDecision) {
  Fixture f(11);
  for (PolicyKind kind : kAllKinds) {
    PolicyConfig config = Config(kind);
    config.exploration_floor = 0.3;
    auto policy = MakePolicy(config);
    for (const char* event : {"event-1", "event-2", "a-much-longer-event-identifier"}) {
      Rng r1(77, event), r2(77, event);
      Decision d1, d2;
      policy->Choose(f.candidates(), r1, &d1);
      policy->Choose(f.candidates(), r2, &d2);
      EXPECT_EQ(d1.chosen, d2.chosen) << PolicyKindName(kind);
      EXPECT_EQ(d1.propensity, d2.propensity);
      ASSERT_EQ(d1.ranking.size(), d2.ranking.size());
      for (size_t i = 0; i < d1.ranking.size(); ++i) {
        EXPECT_EQ(d1.ranking[i].index, d2.ranking[i].index);
        EXPECT_EQ(d1.ranking[i].score, d2.ranking[i].score);
      }
    }
  }
}

TEST(DeterminismTest, DifferentEventsExploreDifferently) {
  // Not a property of one pair, but over 200 events a randomised policy must vary.
  Fixture f(12);
  auto policy = MakePolicy(Config(PolicyKind::kLinearTs));
  std::vector<int> counts(kArms, 0);
  for (int e = 0; e < 200; ++e) {
    Rng rng(5, "event-" + std::to_string(e));
    Decision d;
    policy->Choose(f.candidates(), rng, &d);
    ++counts[d.chosen];
  }
  EXPECT_GT(std::count_if(counts.begin(), counts.end(), [](int c) { return c > 0; }), 1);
}

TEST(AllocationTest, WarmedUpChooseDoesNotAllocate) {
  Fixture f(13);
  for (PolicyKind kind : kAllKinds) {
    PolicyConfig config = Config(kind);
    config.exploration_floor = 0.1;
    auto policy = MakePolicy(config);
    const Candidates candidates = f.candidates(10);
    Rng rng(1);
    Decision d;
    std::vector<double> probs;
    for (int i = 0; i < 5; ++i) {  // first calls size the thread-local scratch buffers
      policy->Choose(candidates, rng, &d);
      policy->Probabilities(candidates, &probs);
      (void)policy->ProbabilityOf(candidates, i % kArms);
    }
    g_allocations = 0;
    g_count_allocations = true;
    for (int i = 0; i < 100; ++i) {
      policy->Choose(candidates, rng, &d);
      policy->Probabilities(candidates, &probs);
      (void)policy->ProbabilityOf(candidates, i % kArms);
    }
    g_count_allocations = false;
    EXPECT_EQ(g_allocations.load(), 0) << PolicyKindName(kind);
  }
}

}  // namespace
}  // namespace bandit
