// `banditctl replay`: off-policy evaluation of target policies on a logged event stream
// (client/replay.h), and `--train --out`: a warm-start ModelSnapshot learned along a log
// (client/model_snapshot.h) for `banditctl models import`. No server involved.
//
// Called from banditctl's main thread only.
#ifndef CLIENT_CMD_REPLAY_H_
#define CLIENT_CMD_REPLAY_H_

#include <string>

#include "absl/types/span.h"

namespace bandit::client {

// The arguments after `replay`. Exit code 0 on success, 1 when reading or writing failed,
// 2 on a usage error (usage printed to stderr).
int RunReplayCommand(absl::Span<const std::string> args);

}  // namespace bandit::client

#endif  // CLIENT_CMD_REPLAY_H_
