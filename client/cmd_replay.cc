// banditctl replay: off-policy evaluation of a policy grid on a log, and warm-start training.
#include <unistd.h>

#include <cstdio>
#include <functional>
#include <iostream>
#include <memory>
#include <set>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/flags.h"
#include "client/offline_commands.h"
#include "client/output.h"
#include "replay/decision_log_reader.h"
#include "replay/dsjson_reader.h"
#include "replay/model_snapshot.h"
#include "replay/obd_reader.h"
#include "replay/replay.h"

namespace bandit::client {
namespace {

using cli::FlagSet;
using cli::SplitList;
using replay::DecisionLogReader;
using replay::DecisionLogReaderOptions;
using replay::DsjsonReader;
using replay::DsjsonReaderOptions;
using replay::LogReader;
using replay::ObdReader;
using replay::ObdReaderOptions;
using replay::ReadOptions;
using replay::ReplayEngine;
using replay::ReplayOptions;
using replay::ReplayProgress;
using replay::ReplayResult;
using replay::ReplayTarget;

constexpr char kUsageLine[] =
    "banditctl replay --log=FILE [--format=obd|dsjson|export] [--policy=linucb,linear_ts,...]\n"
    "       [--alpha=0.1,0.5,1] [--ts_scale=...] [--epsilon=...] [--estimators=all] [--json]\n"
    "       banditctl replay --train=FILE --out=SNAPSHOT.pb [--policy=linucb --alpha=0.5] [--name]";

constexpr char kHelp[] =
    R"(Evaluates target policies off-policy on a logged event stream, in one pass in log order
(two with the doubly robust estimator). Every policy in --policy is expanded over its grid:
  linucb            one target per --alpha          (score = mean + alpha * sd)
  linear_ts         one per --ts_scale              (Thompson sampling, posterior scaled by v)
  epsilon_greedy    one per --epsilon
  decaying_epsilon  one per --epsilon (with --epsilon_decay)
  ucb1              one per --ucb_c                 (context-free)
  softmax           one per --temperature
  beta_ts           one                             (context-free)
  greedy            linucb with alpha 0
  KIND:key=v,...    exactly this target, e.g. linucb:alpha=0.5,exploration_floor=0.05
                    (keys: the ModelSpec field names alpha, ts_scale, epsilon, epsilon_decay,
                    ucb_c, temperature, exploration_floor, optimistic_value, optimistic_count)
The targets "logged" (the logging policy itself, a sanity row: every estimator is the observed
mean reward) and "uniform" (uniform over the event's candidates) are always evaluated first.

Each policy target keeps one ridge posterior per action on x = [1 | context | arm features
(--arm_features)] and learns along the log as it would have online: it is scored at event i
with what it learned from events before i only, so the estimates are honest forward-looking
estimates (not fitted to the events they score).

Feature mapping by --format:
  obd     Open Bandit Dataset CSV (e.g. obd/bts/men/men.csv). Candidates: every item of
          item_context.csv (beside the log, or --items), ids "0".."K-1". Logged action item_id,
          propensity propensity_score, reward click, position kept (--position filters).
          context = [ hashed user_feature_* one-hots (--user_feature_dim buckets) |
                      user-item_affinity_* columns (34 for men) ]
          arm features = [ item_feature_0 | hashed item_feature_1..3 (--item_category_dim) ]
          A categorical value h of column user_feature_j is the one-hot feature named
          "user_feature_j=h", folded into the fixed dimension by the signed hashing trick
          (bucket = StableHash(name) mod dim, sign from another hash bit): no vocabulary pass,
          the same user gets the same vector in the random and bts logs, and the few
          collisions cancel in expectation thanks to the signs.
  dsjson  Vowpal Wabbit decision-service JSON lines. reward = -_label_cost, propensity
          _label_probability, logged _labelIndex (or _label_Action - 1), actions "1".."K" by
          position in c._multi. Shared features of c hashed into --context_dim, each _multi
          entry's features into --arm_feature_dim: a property p of namespace ns is "ns^p";
          numbers give their value, true gives 1, a string s the one-hot "ns^p=s".
  export  the service's own decision log (`banditctl export`, DecisionRecord JSON lines):
          context and arm features as recorded; --model keeps one model's records.

Estimators (--estimators, default all; each with a 95% normal interval, std error, effective
sample size and event count):
  replay       mean reward over events where the target's own draw equals the logged action
               (Li et al. 2011); unbiased when the log is uniform, uses only matched events
  ips          inverse propensity: mean of (pi(a|x) / p) r
  clipped_ips  weights capped at --clip (biased low, lower variance)
  snips        self-normalised IPS: sum w r / sum w
  dr           doubly robust: cross-fitted ridge reward model (folds by event parity) plus the
               IPS correction of its residual; needs a second pass over the log

Training (--train FILE --out SNAPSHOT): learns posteriors along FILE (same --format) with the
first target of the grid, on every logged (action, reward), and writes a bandit.v1.ModelSnapshot
(binary proto, format_version 1; spec with the policy, its hyperparameters, context_dim,
arm_feature_dim, bias and ridge_lambda matching the posteriors) for
`banditctl models import --file=SNAPSHOT --create`.
Progress (rows/s, ETA) goes to stderr; --noprogress turns it off.
)";

struct ReplayFlags {
  std::string format = "obd";
  std::string log;
  std::string items;
  std::string policy = "linucb,linear_ts,epsilon_greedy";
  std::string alpha = "1";
  std::string ts_scale = "1";
  std::string epsilon = "0.1";
  double epsilon_decay = 100;
  std::string ucb_c = "2";
  std::string temperature = "0.1";
  double exploration_floor = 0;
  std::string estimators = "all";
  double ridge_lambda = 1;
  double forgetting_half_life = 0;
  bool arm_features = false;
  bool bias = true;
  bool skip_bad = false;
  int64_t position = 0;
  int64_t user_feature_dim = 24;
  int64_t item_category_dim = 7;
  int64_t context_dim = 32;
  int64_t arm_feature_dim = 32;
  std::string model;
  double clip = 100;
  bool doubly_robust = true;
  int64_t seed = 1;
  int64_t max_events = 0;
  bool json = false;
  bool progress = true;
  std::string train;
  std::string out;
  std::string name = "replay";

  void Register(FlagSet& f) {
    f.String("format", &format, "log format: obd | dsjson | export");
    f.String("log", &log, "log to evaluate on");
    f.String("items", &items, "OBD item_context.csv (default: beside the log)");
    f.String("policy", &policy, "comma-separated policies or KIND:key=v targets (see --help)");
    f.String("alpha", &alpha, "LinUCB alpha grid");
    f.String("ts_scale", &ts_scale, "linear TS scale grid");
    f.String("epsilon", &epsilon, "epsilon grid (epsilon_greedy, decaying_epsilon)");
    f.Double("epsilon_decay", &epsilon_decay, "decaying epsilon: rounds over which epsilon halves");
    f.String("ucb_c", &ucb_c, "UCB1 width grid");
    f.String("temperature", &temperature, "softmax temperature grid");
    f.Double("exploration_floor", &exploration_floor, "exploration floor of every policy target");
    f.String("estimators", &estimators, "all, or a subset of replay,ips,clipped_ips,snips,dr");
    f.Double("ridge_lambda", &ridge_lambda, "ridge prior precision of the policies' posteriors");
    f.Double("forgetting_half_life", &forgetting_half_life,
             "forgetting half-life in seconds of event time; 0 = none");
    f.Bool("arm_features", &arm_features, "append the per-candidate features to x");
    f.Bool("bias", &bias, "constant 1 first in x");
    f.Bool("skip_bad", &skip_bad, "skip malformed rows (counted) instead of failing");
    f.Int64("position", &position, "OBD: keep only rows at this position (1..3); 0 = all");
    f.Int64("user_feature_dim", &user_feature_dim, "OBD: hash buckets of user_feature_*");
    f.Int64("item_category_dim", &item_category_dim, "OBD: hash buckets of item_feature_1..3");
    f.Int64("context_dim", &context_dim, "dsjson: hash buckets of the shared features");
    f.Int64("arm_feature_dim", &arm_feature_dim, "dsjson: hash buckets of per-action features");
    f.String("model", &model, "export: keep only this model's records");
    f.Double("clip", &clip, "weight cap M of clipped IPS");
    f.Bool("doubly_robust", &doubly_robust, "fit the DR reward model (second pass)");
    f.Int64("seed", &seed, "seed of the targets' draws (target i uses seed + i)");
    f.Int64("max_events", &max_events, "stop after this many events; 0 = all");
    f.Bool("json", &json, "print the result as JSON");
    f.Bool("progress", &progress, "progress (rows/s, ETA) on stderr");
    f.String("train", &train, "learn posteriors along this log (first target of the grid)");
    f.String("out", &out, "with --train: write the ModelSnapshot (binary proto) here");
    f.String("name", &name, "with --train: the snapshot's model name");
  }
};

absl::StatusOr<std::unique_ptr<LogReader>> OpenReader(const ReplayFlags& f,
                                                      const std::string& path) {
  ReadOptions read;
  read.skip_bad = f.skip_bad;
  if (f.format == "obd") {
    ObdReaderOptions o;
    o.read = read;
    o.item_context_path = f.items;
    o.position = static_cast<int>(f.position);
    o.user_feature_dim = static_cast<int>(f.user_feature_dim);
    o.item_category_dim = static_cast<int>(f.item_category_dim);
    auto r = ObdReader::Open(path, o);
    if (!r.ok()) return r.status();
    return std::unique_ptr<LogReader>(std::move(*r));
  }
  if (f.format == "dsjson") {
    DsjsonReaderOptions o;
    o.read = read;
    o.context_dim = static_cast<int>(f.context_dim);
    o.arm_feature_dim = static_cast<int>(f.arm_feature_dim);
    auto r = DsjsonReader::Open(path, o);
    if (!r.ok()) return r.status();
    return std::unique_ptr<LogReader>(std::move(*r));
  }
  if (f.format == "export") {
    DecisionLogReaderOptions o;
    o.read = read;
    o.model = f.model;
    auto r = DecisionLogReader::Open(path, o);
    if (!r.ok()) return r.status();
    return std::unique_ptr<LogReader>(std::move(*r));
  }
  return absl::InvalidArgumentError(
      absl::StrCat("--format must be obd, dsjson or export, got ", f.format));
}

// The policy grid as target specs ParseReplayTarget understands.
absl::StatusOr<std::vector<ReplayTarget>> ExpandTargets(const ReplayFlags& f) {
  std::vector<ReplayTarget> out;
  const std::string floor =
      f.exploration_floor > 0 ? absl::StrCat(",exploration_floor=", f.exploration_floor) : "";
  auto add = [&](const std::string& spec, const std::string& name) -> absl::Status {
    auto t = replay::ParseReplayTarget(spec);
    if (!t.ok()) return t.status();
    if (!name.empty()) t->name = name;
    out.push_back(*std::move(t));
    return absl::OkStatus();
  };
  auto grid = [&](const std::string& kind, const std::string& key, const std::string& values,
                  const std::string& extra) -> absl::Status {
    const std::vector<std::string> vs = SplitList(values);
    if (vs.empty()) return absl::InvalidArgumentError(absl::StrCat("--", key, " is empty"));
    for (const std::string& v : vs) {
      if (auto s = add(absl::StrCat(kind, ":", key, "=", v, extra, floor), ""); !s.ok()) return s;
    }
    return absl::OkStatus();
  };
  // A target list with ':' specs must not be split inside a spec's own commas: split on ','
  // only where the next item starts a new policy (a name without '=').
  std::vector<std::string> items;
  for (const std::string& piece : SplitList(f.policy)) {
    if (!items.empty() && piece.find('=') != std::string::npos &&
        piece.find(':') == std::string::npos && items.back().find(':') != std::string::npos) {
      absl::StrAppend(&items.back(), ",", piece);
    } else {
      items.push_back(piece);
    }
  }
  for (const std::string& p : items) {
    absl::Status s;
    if (p.find(':') != std::string::npos) {
      s = add(p, "");
    } else if (p == "linucb") {
      s = grid("linucb", "alpha", f.alpha, "");
    } else if (p == "greedy") {
      s = add(absl::StrCat("linucb:alpha=0", floor), "greedy");
    } else if (p == "linear_ts") {
      s = grid("linear_ts", "ts_scale", f.ts_scale, "");
    } else if (p == "epsilon_greedy") {
      s = grid("epsilon_greedy", "epsilon", f.epsilon, "");
    } else if (p == "decaying_epsilon") {
      s = grid("decaying_epsilon", "epsilon", f.epsilon, absl::StrCat(",epsilon_decay=", f.epsilon_decay));
    } else if (p == "ucb1") {
      s = grid("ucb1", "ucb_c", f.ucb_c, "");
    } else if (p == "softmax") {
      s = grid("softmax", "temperature", f.temperature, "");
    } else if (p == "beta_ts") {
      s = add(floor.empty() ? std::string("beta_ts") : absl::StrCat("beta_ts:", floor.substr(1)),
              "");
    } else if (p == "logged" || p == "uniform") {
      continue;  // always evaluated
    } else {
      s = absl::InvalidArgumentError(absl::StrCat("--policy: unknown policy \"", p, "\""));
    }
    if (!s.ok()) return s;
  }
  return out;
}

absl::StatusOr<std::vector<OffPolicyEstimator>> ParseEstimators(const std::string& text) {
  if (text == "all")
    return std::vector<OffPolicyEstimator>(kAllOffPolicyEstimators.begin(),
                                           kAllOffPolicyEstimators.end());
  std::set<int> chosen;
  for (const std::string& name : SplitList(text)) {
    bool found = false;
    for (OffPolicyEstimator e : kAllOffPolicyEstimators) {
      if (name == OffPolicyEstimatorName(e)) {
        chosen.insert(static_cast<int>(e));
        found = true;
      }
    }
    if (!found) {
      return absl::InvalidArgumentError(absl::StrCat("--estimators: unknown estimator \"", name,
                                                     "\" (replay, ips, clipped_ips, snips, dr)"));
    }
  }
  if (chosen.empty()) return absl::InvalidArgumentError("--estimators: empty list");
  std::vector<OffPolicyEstimator> out;
  for (int e : chosen) out.push_back(static_cast<OffPolicyEstimator>(e));
  return out;
}

// stderr progress: one rewritten line on a terminal, a line per report otherwise.
std::function<void(const ReplayProgress&)> ProgressPrinter(const std::string& what) {
  const bool tty = isatty(fileno(stderr)) != 0;
  return [what, tty](const ReplayProgress& p) {
    std::fprintf(stderr, "%s%s: pass %d/%d  %lld rows  %.0f rows/s  %.1f s  ETA %.1f s  %3.0f%%%s",
                 tty ? "\r" : "", what.c_str(), p.pass, p.passes, static_cast<long long>(p.events),
                 p.rows_per_second, p.elapsed_seconds, p.eta_seconds, 100.0 * p.fraction,
                 tty ? "" : "\n");
    if (tty && p.fraction >= 1.0) std::fputc('\n', stderr);
    std::fflush(stderr);
  };
}

int Train(const ReplayFlags& f, const ReplayOptions& base, const std::vector<ReplayTarget>& grid) {
  if (grid.empty()) {
    return cli::PrintError(absl::InvalidArgumentError("--train needs a policy in --policy"));
  }
  auto reader = OpenReader(f, f.train);
  if (!reader.ok()) return cli::PrintError(reader.status());
  ReplayOptions o = base;
  o.targets = {grid.front()};
  o.include_baselines = false;
  o.doubly_robust = false;  // only the learners matter here: one pass
  if (f.progress) o.progress = ProgressPrinter("train");
  auto engine = ReplayEngine::Create(o, (*reader)->context_dim(), (*reader)->arm_feature_dim());
  if (!engine.ok()) return cli::PrintError(engine.status());
  if (auto s = (*engine)->Run(**reader); !s.ok()) return cli::PrintError(s);
  auto arms = (*engine)->LearnedPosteriors(0);
  if (!arms.ok()) return cli::PrintError(arms.status());

  replay::SnapshotSpec spec;
  spec.name = f.name;
  spec.policy = grid.front().policy;
  spec.layout = (*engine)->layout();
  spec.posterior = o.posterior;
  auto snapshot = replay::MakeModelSnapshot(spec, *arms);
  if (!snapshot.ok()) return cli::PrintError(snapshot.status());
  if (auto s = replay::WriteModelSnapshot(*snapshot, f.out); !s.ok()) return cli::PrintError(s);
  const ReplayResult r = (*engine)->Result();
  int64_t updates = 0;
  for (const auto& [id, p] : *arms) updates += p.update_count();
  std::cout << absl::StrFormat(
      "trained %s on %d events (%d skipped): %d arms, %d updates, dim %d; wrote %s (%s, "
      "context_dim %d, arm_feature_dim %d, bias %s, ridge_lambda %g)\n",
      grid.front().name, r.events, r.read.skipped, arms->size(), updates, (*engine)->dim(), f.out,
      spec.name, spec.layout.context_dim, spec.layout.arm_feature_dim,
      spec.layout.bias ? "true" : "false", spec.posterior.ridge_lambda);
  return cli::kExitOk;
}

}  // namespace

int RunReplayCommand(absl::Span<const std::string> args) {
  ReplayFlags f;
  FlagSet flags(kUsageLine, kHelp);
  f.Register(flags);
  std::vector<std::string> positional;
  int exit_code = cli::kExitOk;
  if (!cli::ParseCommandLine(flags, args, &positional, &exit_code)) return exit_code;
  if (f.log.empty() && positional.size() == 1) f.log = positional[0];
  if (positional.size() > (f.log.empty() || flags.IsSet("log") ? 0u : 1u)) {
    return cli::PrintUsageError("unexpected arguments", flags);
  }
  if (f.log.empty() && f.train.empty()) return cli::PrintUsageError("need --log or --train", flags);
  if (!f.train.empty() && f.out.empty()) return cli::PrintUsageError("--train needs --out", flags);
  if (f.train.empty() && !f.out.empty()) return cli::PrintUsageError("--out needs --train", flags);

  auto grid = ExpandTargets(f);
  if (!grid.ok()) return cli::PrintUsageError(std::string(grid.status().message()), flags);
  auto ests = ParseEstimators(f.estimators);
  if (!ests.ok()) return cli::PrintUsageError(std::string(ests.status().message()), flags);

  ReplayOptions o;
  o.targets = *grid;
  o.posterior.ridge_lambda = f.ridge_lambda;
  o.posterior.forgetting_half_life = f.forgetting_half_life;
  o.bias = f.bias;
  o.use_arm_features = f.arm_features;
  o.estimators.clip = f.clip;
  bool want_dr = false;
  for (OffPolicyEstimator e : *ests) want_dr |= e == OffPolicyEstimator::kDr;
  o.doubly_robust = f.doubly_robust && want_dr;
  o.seed = static_cast<uint64_t>(f.seed);
  o.max_events = f.max_events;

  if (!f.train.empty()) {
    if (int code = Train(f, o, *grid); code != cli::kExitOk) return code;
    if (f.log.empty()) return cli::kExitOk;
  }

  auto reader = OpenReader(f, f.log);
  if (!reader.ok()) return cli::PrintError(reader.status());
  if (f.progress) o.progress = ProgressPrinter("replay");
  auto engine = ReplayEngine::Create(o, (*reader)->context_dim(), (*reader)->arm_feature_dim());
  if (!engine.ok()) return cli::PrintError(engine.status());
  if (auto s = (*engine)->Run(**reader); !s.ok()) return cli::PrintError(s);
  const ReplayResult r = (*engine)->Result();
  if (f.json) {
    std::cout << replay::FormatReplayJson(r, *ests) << "\n";
  } else {
    const FeatureLayout& layout = (*engine)->layout();
    std::cout << absl::StrFormat("%s log %s: x = %d features (bias %s, context %d, arm %d)\n",
                                 f.format, f.log, layout.dim(), layout.bias ? "1" : "0",
                                 layout.context_dim, layout.arm_feature_dim);
    std::cout << replay::FormatReplayTable(r, *ests);
  }
  return cli::kExitOk;
}

}  // namespace bandit::client
