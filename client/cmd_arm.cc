// banditctl arm: one arm's posterior, optionally evaluated at a context.
#include <iostream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "client/commands.h"
#include "client/connection.h"
#include "client/feature_args.h"
#include "client/output.h"

namespace bandit::client {

int RunArmCommand(absl::Span<const std::string> args) {
  cli::FlagSet flags(
      "banditctl arm --model=NAME --arm=ID [--context=1,2 | --named=a:1] [--arm_features=1,2] "
      "[--json]");
  cli::ConnectionFlags connection;
  std::string model, arm, context, named, arm_features;
  bool json = false;
  flags.String("model", &model, "model name");
  flags.String("arm", &arm, "arm id");
  flags.String("context", &context, "dense context at which to report mean and sd");
  flags.String("named", &named, "named context features name:value, comma-separated");
  flags.String("arm_features", &arm_features, "the arm's features, comma-separated");
  flags.Bool("json", &json, "print the GetArmResponse as one line of JSON");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;
  if (model.empty()) return cli::PrintUsageError("missing --model", flags);
  if (arm.empty()) return cli::PrintUsageError("missing --arm", flags);

  bandit::v1::GetArmRequest request;
  request.set_model(model);
  request.set_arm_id(arm);
  absl::StatusOr<bandit::v1::Features> features = cli::ParseFeatures(context, named);
  if (!features.ok()) return cli::PrintUsageError(std::string(features.status().message()), flags);
  const bool at_context = !context.empty() || !named.empty();
  *request.mutable_context() = *std::move(features);
  absl::StatusOr<bandit::v1::Features> arm_f = cli::ParseFeatures(arm_features, "");
  if (!arm_f.ok()) return cli::PrintUsageError(std::string(arm_f.status().message()), flags);
  *request.mutable_arm_features() = *std::move(arm_f);

  absl::StatusOr<bandit::v1::GetArmResponse> r = client->GetArm(request);
  if (!r.ok()) return cli::PrintError(r.status());
  if (json) {
    std::cout << cli::ToJson(*r, /*pretty=*/false) << "\n";
    return cli::kExitOk;
  }
  auto num = [](double v) { return absl::StrFormat("%.6g", v); };
  std::vector<std::vector<std::string>> rows = {
      {"arm", r->arm_id()},
      {"at prior", r->at_prior() ? "yes" : "no"},
      {"updates", absl::StrCat(r->update_count())},
      {"weight sum", num(r->weight_sum())},
      {"reward sum", num(r->reward_sum())},
  };
  if (at_context) {
    rows.push_back({"mean", num(r->mean())});
    rows.push_back({"sd", num(r->sd())});
  }
  std::cout << cli::FormatTable(rows);
  std::vector<std::string> theta;
  for (double v : r->theta()) theta.push_back(num(v));
  std::cout << "theta  [" << absl::StrJoin(theta, ", ") << "]\n";
  return cli::kExitOk;
}

}  // namespace bandit::client
