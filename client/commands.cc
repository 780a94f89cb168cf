#include "client/commands.h"

namespace bandit::client {

absl::Span<const RpcCommand> RpcCommands() {
  static constexpr RpcCommand kCommands[] = {
      {"models", "create|list|get|update|delete|import models", RunModelsCommand},
      {"choose", "ask a model for a decision", RunChooseCommand},
      {"reward", "report the reward of a decision (or stream a file of them)", RunRewardCommand},
      {"activate", "mark a deferred decision (choose --defer_learning) as shown", RunActivateCommand},
      {"regret", "show a model's regret estimate", RunRegretCommand},
      {"arm", "show one arm's posterior", RunArmCommand},
      {"groups", "create|get|list|delete task groups (tasks learning together)", RunGroupsCommand},
      {"export", "write a model's decision log as JSON lines", RunExportCommand},
      {"checkpoint", "write a checkpoint of the server's data directory (backup, new replica)",
       RunCheckpointCommand},
  };
  return kCommands;
}

}  // namespace bandit::client
