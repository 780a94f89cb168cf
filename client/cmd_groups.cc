// banditctl groups create|get|list|delete: task groups (models that learn from each other's
// decisions; see README "Task groups: API").
#include <iostream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "client/commands.h"
#include "client/connection.h"
#include "client/feature_args.h"
#include "client/output.h"

namespace bandit::client {
namespace {

using cli::ConnectionFlags;
using cli::FlagSet;

constexpr char kGroupsUsage[] =
    "usage: banditctl groups <create|get|list|delete> [flags]\n"
    "  create  --name --tasks=a,b,c [--weights=1,2,1] [--exploration=own|policy_sharing]\n"
    "  get     --name [--json]   the group, each task's regret and the diversity report\n"
    "  list    [--json]\n"
    "  delete  --name            the tasks stay, as plain models\n"
    "run `banditctl groups <verb> --help` for a verb's flags\n";

std::string ModeName(bandit::v1::ExplorationMode mode) {
  return mode == bandit::v1::POLICY_SHARING ? "policy_sharing" : "own";
}

int Create(absl::Span<const std::string> args) {
  FlagSet flags(
      "banditctl groups create --name=NAME --tasks=a,b,c [--weights=w1,w2,w3] "
      "[--exploration=own|policy_sharing] [--json]");
  ConnectionFlags connection;
  std::string name, tasks, weights, exploration;
  bool json = false;
  flags.String("name", &name, "group name [a-z0-9_-]{1,64}");
  flags.String("tasks", &tasks, "member models, comma-separated (same context layout)");
  flags.String("weights", &weights, "policy-sharing weights, one per task (default uniform)");
  flags.String("exploration", &exploration,
               "default exploration of Choose for a task: own (default) | policy_sharing");
  flags.Bool("json", &json, "print the TaskGroup as JSON");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;
  if (name.empty()) return cli::PrintUsageError("missing --name", flags);
  if (tasks.empty()) return cli::PrintUsageError("missing --tasks", flags);
  bandit::v1::TaskGroup group;
  group.set_name(name);
  for (absl::string_view t : absl::StrSplit(tasks, ',', absl::SkipWhitespace())) {
    group.add_tasks(std::string(absl::StripAsciiWhitespace(t)));
  }
  if (!weights.empty()) {
    absl::StatusOr<std::vector<double>> w = cli::ParseDoubleList(weights);
    if (!w.ok()) return cli::PrintUsageError(std::string(w.status().message()), flags);
    for (double v : *w) group.add_weights(v);
  }
  if (exploration == "policy_sharing") {
    group.set_default_exploration(bandit::v1::POLICY_SHARING);
  } else if (exploration.empty() || exploration == "own") {
    group.set_default_exploration(bandit::v1::OWN);
  } else {
    return cli::PrintUsageError("--exploration must be own or policy_sharing", flags);
  }
  absl::StatusOr<bandit::v1::TaskGroup> created = client->CreateGroup(group);
  if (!created.ok()) return cli::PrintError(created.status());
  if (json) {
    std::cout << cli::ToJson(*created, /*pretty=*/false) << "\n";
  } else {
    std::cout << "created " << created->name() << " (" << absl::StrJoin(created->tasks(), ", ")
              << "; " << ModeName(created->default_exploration()) << ")\n";
  }
  return cli::kExitOk;
}

int Get(absl::Span<const std::string> args) {
  FlagSet flags("banditctl groups get --name=NAME [--json]");
  ConnectionFlags connection;
  std::string name;
  bool json = false;
  flags.String("name", &name, "group name");
  flags.Bool("json", &json, "print the GetGroupResponse as JSON");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;
  if (name.empty()) return cli::PrintUsageError("missing --name", flags);
  absl::StatusOr<bandit::v1::GetGroupResponse> g = client->GetGroup(name);
  if (!g.ok()) return cli::PrintError(g.status());
  if (json) {
    std::cout << cli::ToJson(*g, /*pretty=*/false) << "\n";
    return cli::kExitOk;
  }
  const bandit::v1::TaskGroup& group = g->group();
  std::cout << "group          " << group.name() << "\n"
            << "exploration    " << ModeName(group.default_exploration()) << "\n"
            << "weights        "
            << (group.weights().empty() ? "uniform" : absl::StrJoin(group.weights(), ","))
            << "\n\n";
  std::vector<std::vector<std::string>> rows = {
      {"TASK", "DECISIONS", "REWARDED", "PENDING", "REGRET", "REGRET_LO", "REGRET_HI"}};
  for (const bandit::v1::GetRegretResponse& r : g->task_regret()) {
    rows.push_back({r.model(), absl::StrCat(r.decisions()), absl::StrCat(r.rewards_received()),
                    absl::StrCat(r.pending()), absl::StrFormat("%.4g", r.cumulative_regret()),
                    absl::StrFormat("%.4g", r.cumulative_regret_lo()),
                    absl::StrFormat("%.4g", r.cumulative_regret_hi())});
  }
  std::cout << cli::FormatTable(rows);
  const bandit::v1::GroupDiversity& d = g->diversity();
  std::cout << "\ndiversity over " << d.decisions() << " recent decisions (greedy arm blocks, "
            << "dimension " << d.dimension() << ")\n"
            << "min_eigenvalue " << absl::StrFormat("%.4g", d.min_eigenvalue()) << "\n"
            << "effective_rank " << absl::StrFormat("%.4g", d.effective_rank()) << "\n";
  return cli::kExitOk;
}

int List(absl::Span<const std::string> args) {
  FlagSet flags("banditctl groups list [--json]");
  ConnectionFlags connection;
  bool json = false;
  flags.Bool("json", &json, "print one line of JSON");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;
  absl::StatusOr<bandit::v1::ListGroupsResponse> list = client->ListGroups();
  if (!list.ok()) return cli::PrintError(list.status());
  if (json) {
    std::cout << cli::ToJson(*list, /*pretty=*/false) << "\n";
    return cli::kExitOk;
  }
  std::vector<std::vector<std::string>> rows = {{"NAME", "TASKS", "WEIGHTS", "EXPLORATION"}};
  for (const bandit::v1::TaskGroup& g : list->groups()) {
    rows.push_back({g.name(), absl::StrJoin(g.tasks(), ","),
                    g.weights().empty() ? "uniform" : absl::StrJoin(g.weights(), ","),
                    ModeName(g.default_exploration())});
  }
  std::cout << cli::FormatTable(rows);
  return cli::kExitOk;
}

int Delete(absl::Span<const std::string> args) {
  FlagSet flags("banditctl groups delete --name=NAME");
  ConnectionFlags connection;
  std::string name;
  flags.String("name", &name, "group name");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;
  if (name.empty()) return cli::PrintUsageError("missing --name", flags);
  if (absl::Status s = client->DeleteGroup(name); !s.ok()) return cli::PrintError(s);
  std::cout << "deleted " << name << "\n";
  return cli::kExitOk;
}

}  // namespace

int RunGroupsCommand(absl::Span<const std::string> args) {
  if (args.empty() || args[0] == "--help" || args[0] == "help") {
    (args.empty() ? std::cerr : std::cout) << kGroupsUsage;
    return args.empty() ? cli::kExitUsage : cli::kExitOk;
  }
  const std::string& verb = args[0];
  absl::Span<const std::string> rest = args.subspan(1);
  if (verb == "create") return Create(rest);
  if (verb == "get") return Get(rest);
  if (verb == "list") return List(rest);
  if (verb == "delete") return Delete(rest);
  std::cerr << "banditctl: unknown groups verb '" << verb << "'\n" << kGroupsUsage;
  return cli::kExitUsage;
}

}  // namespace bandit::client
