// banditctl subcommands that need no server: `simulate` (replay/simulate.h,
// replay/simulate_multiclass.h) and `replay` (replay/replay.h, replay/model_snapshot.h). They
// link the offline libraries of replay/ and banditctl's flag parser, not gRPC.
//
// Each takes the arguments after its name and returns the exit code: 0 on success, 1 when
// reading or writing failed (after printing "banditctl: <CODE>: <message>"), 2 on a usage error
// (after printing the usage).
//
// Called from banditctl's main thread only.
#ifndef CLIENT_OFFLINE_COMMANDS_H_
#define CLIENT_OFFLINE_COMMANDS_H_

#include <string>

#include "absl/types/span.h"

namespace bandit::client {

// simulate [--env --arms --dim --rounds --seed --checkpoints --plot --policies]
// simulate --data=FILE.csv [...]: the multiclass bake-off
// simulate --env=multitask [--tasks --task_set --arms --dim --rounds --seeds --json --plot ...]:
//   the task-group study (replay/simulate_multitask.h)
int RunSimulateCommand(absl::Span<const std::string> args);

// replay --log=FILE [--format --policy ...] | --train=FILE --out=SNAPSHOT
int RunReplayCommand(absl::Span<const std::string> args);

}  // namespace bandit::client

#endif  // CLIENT_OFFLINE_COMMANDS_H_
