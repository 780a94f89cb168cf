// What banditctl's subcommands print: exit codes, error lines, proto JSON and aligned tables.
//
// Not thread-safe (writes std::cout / std::cerr); used only from banditctl's main thread.
#ifndef CLIENT_OUTPUT_H_
#define CLIENT_OUTPUT_H_

#include <google/protobuf/message.h>

#include <string>
#include <vector>

#include "absl/status/status.h"

namespace bandit::client::cli {

class FlagSet;

// Exit codes of every subcommand.
inline constexpr int kExitOk = 0;
inline constexpr int kExitError = 1;  // an RPC, an input file or an output file failed
inline constexpr int kExitUsage = 2;  // bad flags or arguments

// Prints "banditctl: <CODE>: <message>" to stderr and returns kExitError.
int PrintError(const absl::Status& status);
// Prints "banditctl: <message>" and the usage to stderr and returns kExitUsage.
int PrintUsageError(const std::string& message, const FlagSet& flags);

// Proto3 JSON with proto field names and every primitive field printed (also defaults).
std::string ToJson(const google::protobuf::Message& message, bool pretty);

// Left-aligned first column, right-aligned others, columns separated by two spaces.
std::string FormatTable(const std::vector<std::vector<std::string>>& rows);

}  // namespace bandit::client::cli

#endif  // CLIENT_OUTPUT_H_
