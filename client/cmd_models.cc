// banditctl models create|list|get|update|delete|import
#include <google/protobuf/util/json_util.h>
#include <google/protobuf/util/time_util.h>

#include <cmath>
#include <iostream>

#include "absl/strings/str_cat.h"
#include "bandit/policy.h"
#include "client/commands.h"
#include "client/connection.h"
#include "client/files.h"
#include "client/output.h"
#include "spec/model_spec.h"

namespace bandit::client {
namespace {

using cli::ConnectionFlags;
using cli::FlagSet;
using google::protobuf::util::TimeUtil;

constexpr char kModelsUsage[] =
    "usage: banditctl models <create|list|get|update|delete|import> [flags]\n"
    "  create  --name --policy ... | --spec_json   create a model\n"
    "  list    [--json]                            list models\n"
    "  get     --name                              show a model\n"
    "  update  --name <changed fields>             change mutable fields (read-modify-write)\n"
    "  delete  --name                              delete a model and its state\n"
    "  import  --file=snapshot.pb [--create] [--name]  load a ModelSnapshot (warm start)\n"
    "run `banditctl models <verb> --help` for a verb's flags\n";

// The ModelSpec fields as flags. Only flags given on the command line are applied, so `update`
// changes exactly what was asked for and `create` leaves the server's defaults in place.
struct SpecFlags {
  std::string spec_json;
  std::string name;
  std::string policy;
  int64_t context_dim = 0;
  int64_t arm_feature_dim = 0;
  bool bias = true;
  double alpha = 1;
  double ts_scale = 1;
  double ridge_lambda = 1;
  double exploration_floor = 0;
  double forgetting_half_life = 0;  // seconds
  std::string reward_window = "1h";  // absl duration or seconds
  double default_reward = 0;
  double reward_min = 0;
  double reward_max = 1;
  int64_t max_candidates = 1000;
  int64_t seed = 0;
  double epsilon = 0.1;
  double epsilon_decay = 100;
  double ucb_c = 2;
  double temperature = 0.1;
  double optimistic_value = 0;
  double optimistic_count = 0;
  std::string imputation;    // default_reward | predicted_mean
  std::string late_rewards;  // reject | learn

  void Register(FlagSet& flags, bool with_json) {
    if (with_json)
      flags.String("spec_json", &spec_json, "ModelSpec as JSON, or @file; flags override it");
    flags.String("name", &name, "model name [a-z0-9_-]{1,64}");
    flags.String("policy", &policy,
                 "linucb|linear_ts|epsilon_greedy|decaying_epsilon|ucb1|beta_ts|softmax");
    flags.Int64("context_dim", &context_dim, "dense context length (immutable)");
    flags.Int64("arm_feature_dim", &arm_feature_dim, "per-arm feature length (immutable)");
    flags.Bool("bias", &bias, "prepend a constant 1 to the context (immutable)");
    flags.Double("alpha", &alpha, "LinUCB width");
    flags.Double("ts_scale", &ts_scale, "linear TS posterior scale v");
    flags.Double("ridge_lambda", &ridge_lambda, "ridge prior precision (immutable)");
    flags.Double("exploration_floor", &exploration_floor, "exploration floor in [0, 1)");
    flags.Double("forgetting_half_life", &forgetting_half_life,
                 "forgetting half-life in seconds, 0 = none (immutable)");
    flags.String("reward_window", &reward_window,
                 "reward wait before default_reward applies, e.g. 60s, 1h, or seconds");
    flags.Double("default_reward", &default_reward, "reward of a decision whose window expired");
    flags.Double("reward_min", &reward_min, "smallest valid reward");
    flags.Double("reward_max", &reward_max, "largest valid reward");
    flags.Int64("max_candidates", &max_candidates, "most candidates per Choose");
    flags.Int64("seed", &seed, "decision seed (>= 0)");
    flags.Double("epsilon", &epsilon, "epsilon-greedy exploration probability");
    flags.Double("epsilon_decay", &epsilon_decay, "decaying-epsilon decay constant");
    flags.Double("ucb_c", &ucb_c, "UCB1 width");
    flags.Double("temperature", &temperature, "softmax temperature");
    flags.Double("optimistic_value", &optimistic_value, "optimistic initialisation target");
    flags.Double("optimistic_count", &optimistic_count, "pseudo-observations of optimistic_value");
    flags.String("imputation", &imputation,
                 "reward a decision is learned with until its reward arrives: "
                 "default_reward|predicted_mean");
    flags.String("late_rewards", &late_rewards, "rewards after the window: reject|learn");
  }

  // Applies --spec_json (if any) and then every flag that was set onto `spec`.
  absl::Status Apply(const FlagSet& flags, bandit::v1::ModelSpec& spec) const {
    if (!spec_json.empty()) {
      std::string json = spec_json;
      if (json[0] == '@') {
        absl::StatusOr<std::string> text = cli::ReadFile(json.substr(1));
        if (!text.ok()) return text.status();
        json = *std::move(text);
      }
      google::protobuf::util::JsonParseOptions options;
      options.ignore_unknown_fields = false;
      auto status = google::protobuf::util::JsonStringToMessage(json, &spec, options);
      if (!status.ok()) {
        return absl::InvalidArgumentError(absl::StrCat("bad --spec_json: ", status.ToString()));
      }
    }
    if (flags.IsSet("name")) spec.set_name(name);
    if (flags.IsSet("policy")) {
      // The library's policy names, mapped to the proto enum by spec/ (the one mapping).
      absl::StatusOr<bandit::PolicyKind> kind = bandit::ParsePolicyKind(policy);
      if (!kind.ok()) {
        return absl::InvalidArgumentError(absl::StrCat("unknown --policy '", policy, "'"));
      }
      spec.set_policy(spec::ToProtoPolicy(*kind));
    }
    auto int32_flag = [&](const char* flag, int64_t value, auto setter) -> absl::Status {
      if (!flags.IsSet(flag)) return absl::OkStatus();
      if (value < 0 || value > INT32_MAX) {
        return absl::InvalidArgumentError(absl::StrCat("--", flag, " out of range: ", value));
      }
      setter(static_cast<int32_t>(value));
      return absl::OkStatus();
    };
    if (auto s =
            int32_flag("context_dim", context_dim, [&](int32_t v) { spec.set_context_dim(v); });
        !s.ok())
      return s;
    if (auto s = int32_flag("arm_feature_dim", arm_feature_dim,
                            [&](int32_t v) { spec.set_arm_feature_dim(v); });
        !s.ok())
      return s;
    if (auto s = int32_flag("max_candidates", max_candidates,
                            [&](int32_t v) { spec.set_max_candidates(v); });
        !s.ok())
      return s;
    if (flags.IsSet("bias")) spec.set_bias(bias);
    if (flags.IsSet("alpha")) spec.set_alpha(alpha);
    if (flags.IsSet("ts_scale")) spec.set_ts_scale(ts_scale);
    if (flags.IsSet("ridge_lambda")) spec.set_ridge_lambda(ridge_lambda);
    if (flags.IsSet("exploration_floor")) spec.set_exploration_floor(exploration_floor);
    if (flags.IsSet("forgetting_half_life")) {
      if (!(forgetting_half_life >= 0) || !std::isfinite(forgetting_half_life)) {
        return absl::InvalidArgumentError("--forgetting_half_life must be a finite number >= 0");
      }
      *spec.mutable_forgetting_half_life() = TimeUtil::NanosecondsToDuration(
          static_cast<int64_t>(std::llround(forgetting_half_life * 1e9)));
    }
    if (flags.IsSet("reward_window")) {
      absl::StatusOr<absl::Duration> window = cli::ParseDurationFlag("reward_window", reward_window);
      if (!window.ok()) return window.status();
      *spec.mutable_reward_window() =
          TimeUtil::NanosecondsToDuration(absl::ToInt64Nanoseconds(*window));
    }
    if (flags.IsSet("default_reward")) spec.set_default_reward(default_reward);
    if (flags.IsSet("reward_min")) spec.set_reward_min(reward_min);
    if (flags.IsSet("reward_max")) spec.set_reward_max(reward_max);
    if (flags.IsSet("seed")) {
      if (seed < 0) return absl::InvalidArgumentError("--seed must be >= 0");
      spec.set_seed(static_cast<uint64_t>(seed));
    }
    if (flags.IsSet("epsilon")) spec.set_epsilon(epsilon);
    if (flags.IsSet("epsilon_decay")) spec.set_epsilon_decay(epsilon_decay);
    if (flags.IsSet("ucb_c")) spec.set_ucb_c(ucb_c);
    if (flags.IsSet("temperature")) spec.set_temperature(temperature);
    if (flags.IsSet("optimistic_value")) spec.set_optimistic_value(optimistic_value);
    if (flags.IsSet("optimistic_count")) spec.set_optimistic_count(optimistic_count);
    if (flags.IsSet("imputation")) {
      if (imputation == "default_reward") {
        spec.set_imputation(bandit::v1::IMPUTE_DEFAULT_REWARD);
      } else if (imputation == "predicted_mean") {
        spec.set_imputation(bandit::v1::IMPUTE_PREDICTED_MEAN);
      } else {
        return absl::InvalidArgumentError(absl::StrCat(
            "--imputation must be default_reward or predicted_mean, got '", imputation, "'"));
      }
    }
    if (flags.IsSet("late_rewards")) {
      if (late_rewards == "reject") {
        spec.set_late_rewards(bandit::v1::REJECT_LATE);
      } else if (late_rewards == "learn") {
        spec.set_late_rewards(bandit::v1::LEARN_LATE);
      } else {
        return absl::InvalidArgumentError(
            absl::StrCat("--late_rewards must be reject or learn, got '", late_rewards, "'"));
      }
    }
    return absl::OkStatus();
  }
};

// The model name from --name or a single positional argument.
absl::StatusOr<std::string> NameArgument(const FlagSet& flags, const std::string& flag_value,
                                         const std::vector<std::string>& positional) {
  if (positional.size() > 1) return absl::InvalidArgumentError("too many arguments");
  if (flags.IsSet("name") && !positional.empty()) {
    return absl::InvalidArgumentError("give the name once, as --name or as an argument");
  }
  std::string name = positional.empty() ? flag_value : positional[0];
  if (name.empty()) return absl::InvalidArgumentError("missing --name");
  return name;
}

int PrintModel(const bandit::v1::Model& model, bool json) {
  std::cout << cli::ToJson(model, /*pretty=*/!json) << "\n";
  return cli::kExitOk;
}

// The flags of create and update: the spec fields, --json and the connection.
struct SpecCommandFlags {
  FlagSet flags;
  ConnectionFlags connection;
  SpecFlags spec_flags;
  bool json = false;
  explicit SpecCommandFlags(std::string usage_line) : flags(std::move(usage_line)) {
    spec_flags.Register(flags, /*with_json=*/true);
    flags.Bool("json", &json, "print the model as one line of JSON");
  }
};

int Create(absl::Span<const std::string> args) {
  SpecCommandFlags f("banditctl models create --name=NAME --policy=POLICY --context_dim=N [flags]");
  FlagSet& flags = f.flags;
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, f.connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;
  bandit::v1::ModelSpec spec;
  if (absl::Status s = f.spec_flags.Apply(flags, spec); !s.ok()) {
    return cli::PrintUsageError(std::string(s.message()), flags);
  }
  if (spec.name().empty()) return cli::PrintUsageError("missing --name", flags);
  absl::StatusOr<bandit::v1::Model> model = client->CreateModel(spec);
  if (!model.ok()) return cli::PrintError(model.status());
  return PrintModel(*model, f.json);
}

int Update(absl::Span<const std::string> args) {
  SpecCommandFlags f("banditctl models update --name=NAME [--alpha=... --policy=... ...]");
  FlagSet& flags = f.flags;
  int exit_code = 0;
  std::vector<std::string> positional;
  auto client = cli::ParseAndConnect(flags, f.connection, args, &positional, &exit_code);
  if (client == nullptr) return exit_code;
  absl::StatusOr<std::string> name = NameArgument(flags, f.spec_flags.name, positional);
  if (!name.ok()) return cli::PrintUsageError(std::string(name.status().message()), flags);
  // UpdateModel replaces all mutable fields, so start from the current spec: fields not named
  // on the command line keep their values instead of resetting to defaults.
  absl::StatusOr<bandit::v1::Model> current = client->GetModel(*name);
  if (!current.ok()) return cli::PrintError(current.status());
  bandit::v1::ModelSpec spec = current->spec();
  if (absl::Status s = f.spec_flags.Apply(flags, spec); !s.ok()) {
    return cli::PrintUsageError(std::string(s.message()), flags);
  }
  spec.set_name(*name);
  absl::StatusOr<bandit::v1::Model> model = client->UpdateModel(spec);
  if (!model.ok()) return cli::PrintError(model.status());
  return PrintModel(*model, f.json);
}

int Get(absl::Span<const std::string> args) {
  FlagSet flags("banditctl models get --name=NAME [--json]");
  ConnectionFlags connection;
  std::string name_flag;
  bool json = false;
  flags.String("name", &name_flag, "model name");
  flags.Bool("json", &json, "print one line of JSON");
  int exit_code = 0;
  std::vector<std::string> positional;
  auto client = cli::ParseAndConnect(flags, connection, args, &positional, &exit_code);
  if (client == nullptr) return exit_code;
  absl::StatusOr<std::string> name = NameArgument(flags, name_flag, positional);
  if (!name.ok()) return cli::PrintUsageError(std::string(name.status().message()), flags);
  absl::StatusOr<bandit::v1::Model> model = client->GetModel(*name);
  if (!model.ok()) return cli::PrintError(model.status());
  return PrintModel(*model, json);
}

int Delete(absl::Span<const std::string> args) {
  FlagSet flags("banditctl models delete --name=NAME");
  ConnectionFlags connection;
  std::string name_flag;
  flags.String("name", &name_flag, "model name");
  int exit_code = 0;
  std::vector<std::string> positional;
  auto client = cli::ParseAndConnect(flags, connection, args, &positional, &exit_code);
  if (client == nullptr) return exit_code;
  absl::StatusOr<std::string> name = NameArgument(flags, name_flag, positional);
  if (!name.ok()) return cli::PrintUsageError(std::string(name.status().message()), flags);
  if (absl::Status s = client->DeleteModel(*name); !s.ok()) return cli::PrintError(s);
  std::cout << "deleted " << *name << "\n";
  return cli::kExitOk;
}

std::string Timestamp(const google::protobuf::Timestamp& t) {
  if (t.seconds() == 0 && t.nanos() == 0) return "-";
  return TimeUtil::ToString(t);
}

int List(absl::Span<const std::string> args) {
  FlagSet flags("banditctl models list [--json]");
  ConnectionFlags connection;
  bool json = false;
  flags.Bool("json", &json, "print one line of JSON");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;
  absl::StatusOr<bandit::v1::ListModelsResponse> list = client->ListModels();
  if (!list.ok()) return cli::PrintError(list.status());
  if (json) {
    std::cout << cli::ToJson(*list, /*pretty=*/false) << "\n";
    return cli::kExitOk;
  }
  std::vector<std::vector<std::string>> rows = {
      {"NAME", "POLICY", "CONTEXT_DIM", "ARM_DIM", "VERSION", "ARMS", "UPDATED"}};
  for (const bandit::v1::Model& m : list->models()) {
    rows.push_back(
        {m.spec().name(), std::string(PolicyKindName(spec::ToPolicyKind(m.spec().policy()))),
         absl::StrCat(m.spec().context_dim()), absl::StrCat(m.spec().arm_feature_dim()),
         absl::StrCat(m.version()), absl::StrCat(m.arm_count()), Timestamp(m.update_time())});
  }
  std::cout << cli::FormatTable(rows);
  return cli::kExitOk;
}

int Import(absl::Span<const std::string> args) {
  FlagSet flags("banditctl models import --file=SNAPSHOT [--create] [--name=NEW_NAME]");
  ConnectionFlags connection;
  std::string file;
  std::string name;
  bool create = false;
  bool json = false;
  flags.String("file", &file, "ModelSnapshot, binary proto (banditctl replay --out); - = stdin");
  flags.Bool("create", &create, "create the model if it does not exist");
  flags.String("name", &name, "import under this name instead of the snapshot's");
  flags.Bool("json", &json, "print one line of JSON");
  int exit_code = 0;
  std::vector<std::string> positional;
  auto client = cli::ParseAndConnect(flags, connection, args, &positional, &exit_code);
  if (client == nullptr) return exit_code;
  if (file.empty() && positional.size() == 1) file = positional[0];
  if (file.empty() || positional.size() > (flags.IsSet("file") ? 0u : 1u)) {
    return cli::PrintUsageError("need exactly one snapshot file (--file)", flags);
  }
  absl::StatusOr<std::string> bytes = cli::ReadFile(file);
  if (!bytes.ok()) return cli::PrintError(bytes.status());
  bandit::v1::ModelSnapshot snapshot;
  if (!snapshot.ParseFromString(*bytes)) {
    return cli::PrintError(
        absl::InvalidArgumentError(absl::StrCat(file, " is not a binary ModelSnapshot")));
  }
  if (!name.empty()) snapshot.mutable_spec()->set_name(name);
  absl::StatusOr<bandit::v1::ImportModelResponse> response = client->ImportModel(snapshot, create);
  if (!response.ok()) return cli::PrintError(response.status());
  if (json) {
    std::cout << cli::ToJson(*response, /*pretty=*/false) << "\n";
  } else {
    std::cout << "imported " << response->arms_imported() << " arms into "
              << response->model().spec().name() << " (version " << response->model().version()
              << ")\n";
  }
  return cli::kExitOk;
}

}  // namespace

int RunModelsCommand(absl::Span<const std::string> args) {
  if (args.empty() || args[0] == "--help" || args[0] == "help") {
    (args.empty() ? std::cerr : std::cout) << kModelsUsage;
    return args.empty() ? cli::kExitUsage : cli::kExitOk;
  }
  const std::string& verb = args[0];
  absl::Span<const std::string> rest = args.subspan(1);
  if (verb == "create") return Create(rest);
  if (verb == "list") return List(rest);
  if (verb == "get") return Get(rest);
  if (verb == "update") return Update(rest);
  if (verb == "delete") return Delete(rest);
  if (verb == "import") return Import(rest);
  std::cerr << "banditctl: unknown models verb '" << verb << "'\n" << kModelsUsage;
  return cli::kExitUsage;
}

}  // namespace bandit::client
