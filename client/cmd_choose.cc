// banditctl choose: one decision.
#include <iostream>
#include <map>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "client/commands.h"
#include "client/connection.h"
#include "client/feature_args.h"
#include "client/output.h"

namespace bandit::client {
namespace {

// "a=1,2;b=3,4" -> {a: [1, 2], b: [3, 4]}.
absl::StatusOr<std::map<std::string, std::vector<double>>> ParseArmFeatures(
    const std::string& text) {
  std::map<std::string, std::vector<double>> out;
  if (text.empty()) return out;
  for (absl::string_view part : absl::StrSplit(text, ';', absl::SkipWhitespace())) {
    std::pair<absl::string_view, absl::string_view> kv =
        absl::StrSplit(part, absl::MaxSplits('=', 1));
    std::string arm(absl::StripAsciiWhitespace(kv.first));
    if (arm.empty()) {
      return absl::InvalidArgumentError(
          absl::StrCat("--arm_features entry needs arm=values: '", part, "'"));
    }
    absl::StatusOr<std::vector<double>> values = cli::ParseDoubleList(std::string(kv.second));
    if (!values.ok()) return values.status();
    out[arm] = *std::move(values);
  }
  return out;
}

}  // namespace

int RunChooseCommand(absl::Span<const std::string> args) {
  cli::FlagSet flags(
      "banditctl choose --model=NAME (--context=1,2,3 | --named=a:1,b:2) --arms=a,b,c "
      "[--arm_features='a=1,2;b=3,4'] [--event_id=ID] [--top_n=N] [--defer_learning] "
      "[--exploration=own|policy_sharing] [--json]");
  cli::ConnectionFlags connection;
  std::string model, context, named, arms, arm_features, event_id, exploration;
  int64_t top_n = 0;
  bool json = false, defer_learning = false;
  flags.String("model", &model, "model name");
  flags.String("context", &context, "dense context, comma-separated");
  flags.String("named", &named, "named context features name:value, comma-separated");
  flags.String("arms", &arms, "candidate arm ids, comma-separated");
  flags.String("arm_features", &arm_features, "per-arm features arm=v1,v2;arm2=...");
  flags.String("event_id", &event_id, "client event id (default: server-generated)");
  flags.Int64("top_n", &top_n, "ranking entries to return, 0 = all");
  flags.Bool("defer_learning", &defer_learning,
             "learn only once activated (banditctl activate) or rewarded; else dropped");
  flags.String("exploration", &exploration,
               "task groups: own|policy_sharing (default: the group's default_exploration)");
  flags.Bool("json", &json, "print the ChooseResponse as JSON");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;

  if (model.empty()) return cli::PrintUsageError("missing --model", flags);
  if (arms.empty()) return cli::PrintUsageError("missing --arms", flags);
  if (top_n < 0 || top_n > INT32_MAX) return cli::PrintUsageError("--top_n out of range", flags);
  bandit::v1::ChooseRequest request;
  request.set_model(model);
  request.set_event_id(event_id);
  request.set_top_n(static_cast<int32_t>(top_n));
  request.set_defer_learning(defer_learning);
  if (exploration == "own") {
    request.set_exploration(bandit::v1::OWN);
  } else if (exploration == "policy_sharing") {
    request.set_exploration(bandit::v1::POLICY_SHARING);
  } else if (!exploration.empty()) {
    return cli::PrintUsageError("--exploration must be own or policy_sharing", flags);
  }
  absl::StatusOr<bandit::v1::Features> features = cli::ParseFeatures(context, named);
  if (!features.ok()) return cli::PrintUsageError(std::string(features.status().message()), flags);
  *request.mutable_context() = *std::move(features);
  absl::StatusOr<std::map<std::string, std::vector<double>>> per_arm =
      ParseArmFeatures(arm_features);
  if (!per_arm.ok()) return cli::PrintUsageError(std::string(per_arm.status().message()), flags);
  for (absl::string_view arm : absl::StrSplit(arms, ',', absl::SkipWhitespace())) {
    bandit::v1::Candidate* candidate = request.add_candidates();
    candidate->set_arm_id(std::string(absl::StripAsciiWhitespace(arm)));
    if (auto it = per_arm->find(candidate->arm_id()); it != per_arm->end()) {
      for (double v : it->second) candidate->mutable_features()->add_dense(v);
      per_arm->erase(it);
    }
  }
  if (!per_arm->empty()) {
    return cli::PrintUsageError(
        absl::StrCat("--arm_features names an arm not in --arms: ", per_arm->begin()->first),
        flags);
  }

  absl::StatusOr<bandit::v1::ChooseResponse> response = client->Choose(request);
  if (!response.ok()) return cli::PrintError(response.status());
  if (json) {
    std::cout << cli::ToJson(*response, /*pretty=*/false) << "\n";
    return cli::kExitOk;
  }
  std::cout << "event_id       " << response->event_id() << "\n"
            << "arm            " << response->arm_id() << "\n"
            << "propensity     " << absl::StrFormat("%.6g", response->propensity()) << "\n"
            << "model_version  " << response->model_version() << "\n";
  if (!response->group().empty()) {
    std::cout << "group          " << response->group() << "\n"
              << "acting_task    " << response->acting_task() << "\n";
  }
  if (response->ranking_size() > 0) {
    std::vector<std::vector<std::string>> rows = {{"ARM", "SCORE", "MEAN", "SD"}};
    for (const bandit::v1::ArmRanking& r : response->ranking()) {
      rows.push_back({r.arm_id(), absl::StrFormat("%.6g", r.score()),
                      absl::StrFormat("%.6g", r.mean()), absl::StrFormat("%.6g", r.sd())});
    }
    std::cout << "\n" << cli::FormatTable(rows);
  }
  return cli::kExitOk;
}

}  // namespace bandit::client
