// banditctl reward: one reward (Reward), or a file of them (RewardStream).
#include <iostream>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "client/commands.h"
#include "client/connection.h"
#include "client/files.h"
#include "client/output.h"

namespace bandit::client {
namespace {

// Lines "event_id,reward[,model]" (comma, tab or space separated; the model names the task of a
// task-group decision); blank lines and '#' comments skipped.
// The whole file is parsed before anything is sent, so a typo on line 900 sends nothing.
absl::StatusOr<std::vector<bandit::v1::RewardRequest>> ParseRewardFile(const std::string& text,
                                                                       const std::string& path) {
  std::vector<bandit::v1::RewardRequest> out;
  int line_number = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    ++line_number;
    line = absl::StripAsciiWhitespace(line);
    if (line.empty() || line[0] == '#') continue;
    std::vector<absl::string_view> fields =
        absl::StrSplit(line, absl::ByAnyChar(", \t"), absl::SkipEmpty());
    double reward = 0;
    if (fields.size() < 2 || fields.size() > 3 || !absl::SimpleAtod(fields[1], &reward)) {
      return absl::InvalidArgumentError(absl::StrCat(
          path, ":", line_number, ": expected 'event_id,reward[,model]', got '", line, "'"));
    }
    bandit::v1::RewardRequest& request = out.emplace_back();
    request.set_event_id(std::string(fields[0]));
    request.set_reward(reward);
    if (fields.size() == 3) request.set_model(std::string(fields[2]));
  }
  return out;
}

}  // namespace

int RunRewardCommand(absl::Span<const std::string> args) {
  cli::FlagSet flags(
      "banditctl reward (--event_id=ID --reward=R | --file=REWARDS) [--model=NAME] [--json]");
  cli::ConnectionFlags connection;
  std::string event_id, file, model;
  double reward = 0;
  bool json = false;
  flags.String("event_id", &event_id, "event id from choose");
  flags.Double("reward", &reward, "observed reward");
  flags.String("model", &model,
               "model the event belongs to; required for a task-group decision (names the task)");
  flags.String("file", &file,
               "stream 'event_id,reward[,model]' lines from a file (- = stdin); --model fills in "
               "lines without one");
  flags.Bool("json", &json, "print the response as JSON");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;

  if (!file.empty()) {
    if (flags.IsSet("event_id") || flags.IsSet("reward")) {
      return cli::PrintUsageError("--file excludes --event_id and --reward", flags);
    }
    absl::StatusOr<std::string> text = cli::ReadFile(file);
    if (!text.ok()) return cli::PrintError(text.status());
    absl::StatusOr<std::vector<bandit::v1::RewardRequest>> rewards = ParseRewardFile(*text, file);
    if (!rewards.ok()) return cli::PrintError(rewards.status());
    for (bandit::v1::RewardRequest& r : *rewards) {
      if (r.model().empty()) r.set_model(model);
    }
    absl::StatusOr<bandit::v1::RewardStreamSummary> summary = client->RewardStream(*rewards);
    if (!summary.ok()) return cli::PrintError(summary.status());
    if (json) {
      std::cout << cli::ToJson(*summary, /*pretty=*/false) << "\n";
    } else {
      std::cout << cli::FormatTable({{"accepted", absl::StrCat(summary->accepted())},
                                     {"duplicate", absl::StrCat(summary->duplicate())},
                                     {"unknown", absl::StrCat(summary->unknown())},
                                     {"late", absl::StrCat(summary->late())},
                                     {"invalid", absl::StrCat(summary->invalid())}});
      for (const std::string& error : summary->errors()) std::cout << "error: " << error << "\n";
    }
    return cli::kExitOk;
  }

  if (event_id.empty()) return cli::PrintUsageError("missing --event_id", flags);
  if (!flags.IsSet("reward")) return cli::PrintUsageError("missing --reward", flags);
  bandit::v1::RewardRequest request;
  request.set_event_id(event_id);
  request.set_reward(reward);
  request.set_model(model);
  absl::StatusOr<bandit::v1::RewardResponse> response = client->Reward(request);
  if (!response.ok()) return cli::PrintError(response.status());
  if (json) {
    std::cout << cli::ToJson(*response, /*pretty=*/false) << "\n";
  } else {
    std::cout << (response->duplicate() ? "duplicate (an earlier reward was kept)" : "accepted")
              << "\n";
  }
  return cli::kExitOk;
}

int RunActivateCommand(absl::Span<const std::string> args) {
  cli::FlagSet flags("banditctl activate --event_id=ID [--model=NAME] [--json]");
  cli::ConnectionFlags connection;
  std::string event_id, model;
  bool json = false;
  flags.String("event_id", &event_id, "event id of a decision chosen with --defer_learning");
  flags.String("model", &model, "model the event belongs to (optional; checked by the server)");
  flags.Bool("json", &json, "print the response as JSON");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;
  if (event_id.empty()) return cli::PrintUsageError("missing --event_id", flags);
  bandit::v1::ActivateRequest request;
  request.set_event_id(event_id);
  request.set_model(model);
  absl::StatusOr<bandit::v1::ActivateResponse> response = client->Activate(request);
  if (!response.ok()) return cli::PrintError(response.status());
  if (json) {
    std::cout << cli::ToJson(*response, /*pretty=*/false) << "\n";
  } else {
    std::cout << (response->already_active() ? "already active" : "activated") << "\n";
  }
  return cli::kExitOk;
}

}  // namespace bandit::client
