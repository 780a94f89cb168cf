// banditctl regret: a model's regret estimate as an aligned table (or JSON).
#include <iostream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/commands.h"
#include "client/connection.h"
#include "client/output.h"

namespace bandit::client {

int RunRegretCommand(absl::Span<const std::string> args) {
  cli::FlagSet flags("banditctl regret --model=NAME [--series] [--json]");
  cli::ConnectionFlags connection;
  std::string model;
  bool json = false;
  bool series = false;
  flags.String("model", &model, "model name");
  flags.Bool("series", &series, "also print the cumulative regret series");
  flags.Bool("json", &json, "print the GetRegretResponse as one line of JSON");
  int exit_code = 0;
  std::vector<std::string> positional;
  auto client = cli::ParseAndConnect(flags, connection, args, &positional, &exit_code);
  if (client == nullptr) return exit_code;
  if (model.empty() && positional.size() == 1) model = positional[0];
  if (model.empty() || positional.size() > (flags.IsSet("model") ? 0u : 1u)) {
    return cli::PrintUsageError("need one --model", flags);
  }

  absl::StatusOr<bandit::v1::GetRegretResponse> r = client->GetRegret(model);
  if (!r.ok()) return cli::PrintError(r.status());
  if (json) {
    std::cout << cli::ToJson(*r, /*pretty=*/false) << "\n";
    return cli::kExitOk;
  }
  auto num = [](double v) { return absl::StrFormat("%.4f", v); };
  auto interval = [&](double lo, double hi) {
    return absl::StrCat("[", num(lo), ", ", num(hi), "]");
  };
  std::vector<std::vector<std::string>> rows = {
      {"model", r->model(), ""},
      {"decisions", absl::StrCat(r->decisions()), ""},
      {"finalized", absl::StrCat(r->finalized()), ""},
      {"  rewarded", absl::StrCat(r->rewards_received()), ""},
      {"  defaulted", absl::StrCat(r->defaulted()), ""},
      {"pending", absl::StrCat(r->pending()), ""},
      {"duplicate rewards", absl::StrCat(r->duplicate_rewards()), ""},
      {"unknown rewards", absl::StrCat(r->unknown_rewards()), ""},
      {"late rewards", absl::StrCat(r->late_rewards()), ""},
      {"mean reward", num(r->mean_reward()), ""},
      {"cumulative regret", num(r->cumulative_regret()),
       interval(r->cumulative_regret_lo(), r->cumulative_regret_hi())},
      {absl::StrCat("recent regret rate (", r->recent_window(), ")"), num(r->recent_regret_rate()),
       interval(r->recent_regret_rate_lo(), r->recent_regret_rate_hi())},
  };
  std::cout << cli::FormatTable(rows);
  if (series && r->series_size() > 0) {
    std::vector<std::vector<std::string>> points = {{"DECISIONS", "CUMULATIVE_REGRET"}};
    for (const bandit::v1::RegretPoint& p : r->series()) {
      points.push_back({absl::StrCat(p.decisions()), num(p.cumulative_regret())});
    }
    std::cout << "\n" << cli::FormatTable(points);
  }
  return cli::kExitOk;
}

}  // namespace bandit::client
