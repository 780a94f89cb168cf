#include "replay/simulate_multitask.h"

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "replay/svg_plot.h"

namespace bandit::replay {
namespace {

// Linear-Gaussian reward noise, as in the single-task demo (replay/simulate.cc).
constexpr double kNoiseSd = 0.5;

const char* TaskSetName(TaskSet t) { return t == TaskSet::kDiverse ? "diverse" : "similar"; }

// "independent_egreedy" -> strategy (data sharing set by the caller); false if unknown.
bool ParseStrategy(const std::string& name, MultitaskStrategy* out) {
  const bool shared = name.rfind("shared_", 0) == 0;
  const bool independent = name.rfind("independent_", 0) == 0;
  if (!shared && !independent) return false;
  const std::string policy = name.substr(shared ? 7 : 12);
  if (policy == "egreedy") {
    out->policy.kind = PolicyKind::kEpsilonGreedy;
  } else if (policy == "linucb") {
    out->policy.kind = PolicyKind::kLinUcb;
  } else {
    return false;
  }
  out->policy_sharing = shared;
  return true;
}

MultitaskEnvironmentOptions EnvironmentFor(const MultitaskSimulateOptions& o, uint64_t seed) {
  MultitaskEnvironmentOptions e;
  e.base.kind = o.env;
  e.base.arms = o.arms;
  e.base.dim = o.dim;
  e.base.noise_sd = kNoiseSd;
  e.base.seed = seed;
  e.tasks = o.tasks;
  e.similarity = o.task_set == TaskSet::kDiverse ? 0.0 : o.similarity;
  return e;
}

MultitaskSimulationOptions SimulationFor(const MultitaskSimulateOptions& o, uint64_t seed) {
  MultitaskSimulationOptions s;
  s.rounds = o.rounds;
  s.seed = seed;
  s.posterior.ridge_lambda = o.ridge_lambda;
  s.observation = o.observation;
  s.cold_tasks = o.cold_tasks;
  s.cold_start_round = o.cold_start_round;
  s.fresh_contexts = o.fresh_contexts;
  s.checkpoints = static_cast<int>(std::min<int64_t>(o.plot_path.empty() ? 10 : 200, o.rounds));
  return s;
}

std::vector<StrategyOutcome> EmptyOutcomes(const MultitaskSimulateOptions& o) {
  std::vector<StrategyOutcome> outcomes;
  for (const std::string& name : o.strategies) {
    for (bool data_sharing : o.data_sharing) {
      StrategyOutcome out;
      ParseStrategy(name, &out.strategy);
      out.strategy.policy.epsilon = o.epsilon;
      out.strategy.policy.alpha = o.alpha;
      out.strategy.data_sharing = data_sharing;
      out.name = MultitaskStrategyName(out.strategy);
      out.regret.assign(o.seeds, 0.0);
      out.final_suboptimality.assign(o.seeds, 0.0);
      out.cold_regret.assign(o.seeds, 0.0);
      out.cold_final_suboptimality.assign(o.seeds, 0.0);
      out.greedy_effective_rank.assign(o.seeds, 0.0);
      out.optimal_effective_rank.assign(o.seeds, 0.0);
      out.greedy_arms_covered.assign(o.seeds, 0.0);
      out.optimal_arms_covered.assign(o.seeds, 0.0);
      outcomes.push_back(std::move(out));
    }
  }
  return outcomes;
}

std::string Label(const StrategyOutcome& s) {
  return absl::StrCat(s.name, s.strategy.data_sharing ? " +data" : "");
}

std::string Interval(const SeedInterval& i, const char* format) {
  return absl::StrCat(absl::StrFormat(format, i.mean), " [", absl::StrFormat(format, i.lo), ", ",
                      absl::StrFormat(format, i.hi), "]");
}

void IntervalJson(const std::string& prefix, const SeedInterval& i, nlohmann::json* j) {
  (*j)[prefix + "_mean"] = i.mean;
  (*j)[prefix + "_lo"] = i.lo;
  (*j)[prefix + "_hi"] = i.hi;
}

}  // namespace

absl::Status ValidateMultitaskSimulateOptions(const MultitaskSimulateOptions& o) {
  if (o.tasks < 1)
    return absl::InvalidArgumentError(absl::StrCat("tasks must be >= 1, got ", o.tasks));
  if (!(o.similarity >= 0.0 && o.similarity <= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("similarity must be in [0, 1], got ", o.similarity));
  }
  if (o.arms < 1)
    return absl::InvalidArgumentError(absl::StrCat("arms must be >= 1, got ", o.arms));
  if (o.dim < 1 || o.dim > 4096) {
    return absl::InvalidArgumentError(absl::StrCat("dim must be in [1, 4096], got ", o.dim));
  }
  if (o.seeds < 1)
    return absl::InvalidArgumentError(absl::StrCat("seeds must be >= 1, got ", o.seeds));
  if (o.threads < 1 || o.threads > 64) {
    return absl::InvalidArgumentError(absl::StrCat("threads must be in [1, 64], got ", o.threads));
  }
  if (o.strategies.empty()) return absl::InvalidArgumentError("strategies: empty list");
  if (o.data_sharing.empty()) return absl::InvalidArgumentError("data_sharing: empty list");
  for (const std::string& name : o.strategies) {
    MultitaskStrategy s;
    if (!ParseStrategy(name, &s)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "strategies: unknown name ", name,
          " (independent_egreedy, shared_egreedy, independent_linucb, shared_linucb)"));
    }
    s.policy.epsilon = o.epsilon;
    s.policy.alpha = o.alpha;
    MultitaskSimulationOptions sim = SimulationFor(o, o.seed);
    if (absl::Status st = ValidateMultitaskSimulation(s, sim, o.tasks); !st.ok()) return st;
  }
  if (absl::Status st = ValidateMultitaskEnvironmentOptions(EnvironmentFor(o, o.seed)); !st.ok()) {
    return st;
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<StrategyOutcome>> RunMultitaskStudy(const MultitaskSimulateOptions& o) {
  if (absl::Status s = ValidateMultitaskSimulateOptions(o); !s.ok()) return s;
  std::vector<StrategyOutcome> outcomes = EmptyOutcomes(o);
  // regret curves per (outcome, seed), summed afterwards so threads never share a slot.
  std::vector<std::vector<std::vector<double>>> curves(outcomes.size(),
                                                       std::vector<std::vector<double>>(o.seeds));
  std::vector<int64_t> rounds_at;
  auto run_seed = [&](int k) {
    const uint64_t seed = o.seed + static_cast<uint64_t>(k);
    const MultitaskEnvironment env(EnvironmentFor(o, seed));
    const MultitaskSimulationOptions sim = SimulationFor(o, seed);
    for (size_t i = 0; i < outcomes.size(); ++i) {
      MultitaskResult r = SimulateMultitask(env, outcomes[i].strategy, sim);
      outcomes[i].regret[k] = r.regret;
      outcomes[i].final_suboptimality[k] = r.final_suboptimality;
      outcomes[i].cold_regret[k] = r.cold_regret;
      outcomes[i].cold_final_suboptimality[k] = r.cold_final_suboptimality;
      outcomes[i].greedy_effective_rank[k] = r.greedy_effective_rank;
      outcomes[i].optimal_effective_rank[k] = r.optimal_effective_rank;
      outcomes[i].greedy_arms_covered[k] = r.greedy_arms_covered;
      outcomes[i].optimal_arms_covered[k] = r.optimal_arms_covered;
      curves[i][k] = std::move(r.regret_at);
      if (k == 0 && i == 0) rounds_at = r.rounds_at;
    }
  };
  if (o.threads == 1) {
    for (int k = 0; k < o.seeds; ++k) run_seed(k);
  } else {
    // Seed k runs on thread k % threads; every write goes to seed k's own slots.
    std::vector<std::thread> workers;
    for (int w = 0; w < std::min(o.threads, o.seeds); ++w) {
      workers.emplace_back([&, w] {
        for (int k = w; k < o.seeds; k += o.threads) run_seed(k);
      });
    }
    for (std::thread& t : workers) t.join();
  }
  for (size_t i = 0; i < outcomes.size(); ++i) {
    outcomes[i].rounds_at = rounds_at;
    outcomes[i].mean_regret_at.assign(rounds_at.size(), 0.0);
    for (int k = 0; k < o.seeds; ++k) {
      for (size_t c = 0; c < rounds_at.size(); ++c) {
        outcomes[i].mean_regret_at[c] += curves[i][k][c] / o.seeds;
      }
    }
  }
  return outcomes;
}

std::vector<MechanismEffect> MechanismEffects(const std::vector<StrategyOutcome>& outcomes) {
  std::vector<MechanismEffect> effects;
  auto add = [&](const char* mechanism, const StrategyOutcome& without,
                 const StrategyOutcome& with) {
    MechanismEffect e;
    e.mechanism = mechanism;
    e.without = Label(without);
    e.with = Label(with);
    e.regret_reduction = PairedDifference(without.regret, with.regret);
    e.suboptimality_reduction =
        PairedDifference(without.final_suboptimality, with.final_suboptimality);
    e.cold_regret_reduction = PairedDifference(without.cold_regret, with.cold_regret);
    effects.push_back(std::move(e));
  };
  for (const StrategyOutcome& a : outcomes) {
    for (const StrategyOutcome& b : outcomes) {
      const MultitaskStrategy& s = a.strategy;
      const MultitaskStrategy& t = b.strategy;
      if (s.policy.kind != t.policy.kind) continue;
      if (s.policy_sharing == t.policy_sharing && !s.data_sharing && t.data_sharing) {
        add("data_sharing", a, b);
      }
    }
  }
  for (const StrategyOutcome& a : outcomes) {
    for (const StrategyOutcome& b : outcomes) {
      const MultitaskStrategy& s = a.strategy;
      const MultitaskStrategy& t = b.strategy;
      if (s.policy.kind != t.policy.kind) continue;
      if (s.data_sharing == t.data_sharing && !s.policy_sharing && t.policy_sharing) {
        add("policy_sharing", a, b);
      }
    }
  }
  return effects;
}

absl::Status RunMultitaskSimulation(const MultitaskSimulateOptions& o, std::ostream& out) {
  absl::StatusOr<std::vector<StrategyOutcome>> outcomes = RunMultitaskStudy(o);
  if (!outcomes.ok()) return outcomes.status();
  const std::vector<MechanismEffect> effects = MechanismEffects(*outcomes);
  const char* env_name =
      o.env == EnvironmentKind::kLogisticBernoulli ? "logistic-Bernoulli" : "linear-Gaussian";
  const char* observation =
      o.observation == RewardObservation::kEveryTask ? "every_task" : "served_task";
  const double similarity = o.task_set == TaskSet::kDiverse ? 0.0 : o.similarity;

  if (o.json) {
    nlohmann::json j;
    j["env"] = o.env == EnvironmentKind::kLogisticBernoulli ? "logistic" : "linear";
    j["task_set"] = TaskSetName(o.task_set);
    j["similarity"] = similarity;
    j["tasks"] = o.tasks;
    j["arms"] = o.arms;
    j["dim"] = o.dim;
    j["rounds"] = o.rounds;
    j["seeds"] = o.seeds;
    j["seed"] = o.seed;
    j["epsilon"] = o.epsilon;
    j["alpha"] = o.alpha;
    j["observation"] = observation;
    j["cold_tasks"] = o.cold_tasks;
    j["cold_start_round"] = o.cold_start_round;
    j["interval"] = "95% Student-t over seeds";
    j["strategies"] = nlohmann::json::array();
    for (const StrategyOutcome& s : *outcomes) {
      nlohmann::json e;
      e["name"] = s.name;
      e["task_set"] = TaskSetName(o.task_set);
      e["data_sharing"] = s.strategy.data_sharing;
      e["policy_sharing"] = s.strategy.policy_sharing;
      e["policy"] = std::string(PolicyKindName(s.strategy.policy.kind));
      const SeedInterval regret = MeanInterval(s.regret);
      IntervalJson("regret", regret, &e);
      e["regret_sd"] = regret.sd;
      IntervalJson("final_suboptimality", MeanInterval(s.final_suboptimality), &e);
      if (o.cold_tasks > 0) {
        IntervalJson("cold_regret", MeanInterval(s.cold_regret), &e);
        IntervalJson("cold_final_suboptimality", MeanInterval(s.cold_final_suboptimality), &e);
      }
      e["greedy_effective_rank_mean"] = MeanInterval(s.greedy_effective_rank).mean;
      e["optimal_effective_rank_mean"] = MeanInterval(s.optimal_effective_rank).mean;
      e["greedy_arms_covered_mean"] = MeanInterval(s.greedy_arms_covered).mean;
      e["optimal_arms_covered_mean"] = MeanInterval(s.optimal_arms_covered).mean;
      e["regret_per_seed"] = s.regret;
      j["strategies"].push_back(std::move(e));
    }
    j["effects"] = nlohmann::json::array();
    for (const MechanismEffect& m : effects) {
      nlohmann::json e;
      e["mechanism"] = m.mechanism;
      e["without"] = m.without;
      e["with"] = m.with;
      IntervalJson("regret_reduction", m.regret_reduction, &e);
      IntervalJson("suboptimality_reduction", m.suboptimality_reduction, &e);
      if (o.cold_tasks > 0) IntervalJson("cold_regret_reduction", m.cold_regret_reduction, &e);
      j["effects"].push_back(std::move(e));
    }
    out << j.dump(2) << "\n";
  } else {
    out << absl::StrFormat(
        "multitask %s: %d %s tasks (similarity %.2f), %d arms, d = %d, %d rounds (each task "
        "served once a round), %d seeds from %d; rewards observed: %s\n",
        env_name, o.tasks, TaskSetName(o.task_set), similarity, o.arms, o.dim, o.rounds, o.seeds,
        o.seed, observation);
    if (o.cold_tasks > 0) {
      out << absl::StrFormat("%d cold task(s) join at round %d\n", o.cold_tasks,
                             o.cold_start_round);
    }
    const StrategyOutcome& first = outcomes->front();
    out << absl::StrFormat(
        "diversity of the tasks' optimal policies: %.1f of %d arms are some task's best, pooled "
        "covariance effective rank %.1f of K d = %d (mean over seeds)\n",
        MeanInterval(first.optimal_arms_covered).mean, o.arms,
        MeanInterval(first.optimal_effective_rank).mean, o.arms * o.dim);
    out << "regret = online regret summed over tasks; final = mean suboptimality of the final\n"
           "greedy policies on fresh contexts; [lo, hi] = 95% Student-t interval over seeds.\n\n";
    out << absl::StrFormat("%-27s %-29s %-26s", "strategy", "regret", "final suboptimality");
    if (o.cold_tasks > 0) out << absl::StrFormat(" %-29s", "cold tasks' regret");
    out << "\n";
    for (const StrategyOutcome& s : *outcomes) {
      out << absl::StrFormat("%-27s %-29s %-26s", Label(s),
                             Interval(MeanInterval(s.regret), "%.0f"),
                             Interval(MeanInterval(s.final_suboptimality), "%.4f"));
      if (o.cold_tasks > 0) {
        out << absl::StrFormat(" %-29s", Interval(MeanInterval(s.cold_regret), "%.0f"));
      }
      out << "\n";
    }
    out << "\nEffect of each mechanism, paired on the same seeds (reduction = without - with;\n"
           "> 0: it helps):\n";
    out << absl::StrFormat("%-15s %-49s %-26s %-29s", "mechanism", "without -> with",
                           "regret reduction", "suboptimality reduction");
    if (o.cold_tasks > 0) out << " cold regret reduction";
    out << "\n";
    for (const MechanismEffect& m : effects) {
      out << absl::StrFormat(
          "%-15s %-49s %-26s %-29s", m.mechanism, absl::StrCat(m.without, " -> ", m.with),
          Interval(m.regret_reduction, "%.0f"), Interval(m.suboptimality_reduction, "%.4f"));
      if (o.cold_tasks > 0) out << " " << Interval(m.cold_regret_reduction, "%.0f");
      out << "\n";
    }
  }

  if (!o.plot_path.empty()) {
    std::vector<PlotSeries> curves;
    for (const StrategyOutcome& s : *outcomes) {
      PlotSeries c;
      c.name = Label(s);
      c.x.push_back(0);
      c.y.push_back(0);
      for (size_t i = 0; i < s.rounds_at.size(); ++i) {
        c.x.push_back(static_cast<double>(s.rounds_at[i]));
        c.y.push_back(s.mean_regret_at[i]);
      }
      curves.push_back(std::move(c));
    }
    PlotOptions plot;
    plot.title =
        absl::StrFormat("Regret summed over %d %s tasks, %d arms, d = %d, mean of %d seeds",
                        o.tasks, TaskSetName(o.task_set), o.arms, o.dim, o.seeds);
    plot.x_label = "round";
    plot.y_label = "cumulative expected regret, all tasks";
    std::ofstream file(o.plot_path, std::ios::trunc);
    file << LineChartSvg(curves, plot);
    file.close();
    if (!file) return absl::InternalError(absl::StrCat("cannot write ", o.plot_path));
    if (!o.json) out << "wrote " << o.plot_path << "\n";
  }
  return absl::OkStatus();
}

}  // namespace bandit::replay
