// banditctl subcommands that talk to a running bandit server over gRPC.
//
// Each Run* function takes the arguments after the subcommand name (e.g. for
// `banditctl models list --json` it gets {"list", "--json"}), prints its result to stdout and
// returns the process exit code: 0 on success, 1 when an RPC or input file failed (after printing
// "banditctl: <CODE>: <message>" to stderr), 2 on a usage error (after printing the usage).
// Every command accepts --server=host:port (default localhost:50051), --timeout and --token.
//
// Called from banditctl's main thread only.
#ifndef CLIENT_COMMANDS_H_
#define CLIENT_COMMANDS_H_

#include <string>

#include "absl/types/span.h"

namespace bandit::client {

// models create|list|get|update|delete|import
int RunModelsCommand(absl::Span<const std::string> args);
// choose --model --context=1,2 | --named=a:1 --arms=a,b [--event_id --top_n --json]
int RunChooseCommand(absl::Span<const std::string> args);
// reward --event_id --reward | --file=event_id,reward lines (streamed)
int RunRewardCommand(absl::Span<const std::string> args);
// activate --event_id [--model]: a deferred decision was shown
int RunActivateCommand(absl::Span<const std::string> args);
// regret --model [--json --series]
int RunRegretCommand(absl::Span<const std::string> args);
// arm --model --arm [--context | --named] [--arm_features]
int RunArmCommand(absl::Span<const std::string> args);
// groups create|get|list|delete: task groups
int RunGroupsCommand(absl::Span<const std::string> args);
// export --model [--start --end --out]: decision log as JSON lines
int RunExportCommand(absl::Span<const std::string> args);
// checkpoint DIR [--json]: a checkpoint of the server's data directory (admin)
int RunCheckpointCommand(absl::Span<const std::string> args);

struct RpcCommand {
  const char* name;
  const char* summary;  // one line for the top-level usage
  int (*run)(absl::Span<const std::string> args);
};

// The commands above, in usage order.
absl::Span<const RpcCommand> RpcCommands();

}  // namespace bandit::client

#endif  // CLIENT_COMMANDS_H_
