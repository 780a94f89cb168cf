// Shared plumbing of the banditctl RPC subcommands: a small flag parser, the common connection
// flags (--server, --timeout, --token), error printing and proto-to-JSON output.
//
// Not thread-safe; used only from banditctl's main thread.
#ifndef CLIENT_CMD_COMMON_H_
#define CLIENT_CMD_COMMON_H_

#include <google/protobuf/message.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "bandit/v1/bandit.pb.h"
#include "client/bandit_client.h"

namespace bandit::client::cli {

// Exit codes of every subcommand.
inline constexpr int kExitOk = 0;
inline constexpr int kExitError = 1;  // the RPC or an input file failed
inline constexpr int kExitUsage = 2;  // bad flags or arguments

// Flags of one subcommand. Accepted spellings: --name=value, --name value, and for booleans
// --name, --name=true|false, --noname. Unknown flags and malformed values are INVALID_ARGUMENT.
// The registered pointers must outlive Parse().
class FlagSet {
 public:
  explicit FlagSet(std::string usage_line) : usage_line_(std::move(usage_line)) {}

  void String(const std::string& name, std::string* value, const std::string& help);
  void Double(const std::string& name, double* value, const std::string& help);
  void Int64(const std::string& name, int64_t* value, const std::string& help);
  void Bool(const std::string& name, bool* value, const std::string& help);

  // Parses `args`; anything not starting with "--" (and everything after "--") goes to
  // `positional` when it is non-null, else is an error.
  absl::Status Parse(absl::Span<const std::string> args, std::vector<std::string>* positional);
  // True when Parse() saw --name.
  bool IsSet(const std::string& name) const { return set_.count(name) > 0; }
  // "usage: <usage_line>" followed by one line per flag.
  std::string Usage() const;

 private:
  enum class Kind { kString, kDouble, kInt64, kBool };
  struct Flag {
    Kind kind;
    void* value;
    std::string help;
    std::string default_text;
  };
  void Add(const std::string& name, Kind kind, void* value, const std::string& help,
           std::string default_text);
  absl::Status Assign(const std::string& name, Flag& flag, const std::string& text);

  std::string usage_line_;
  std::map<std::string, Flag> flags_;
  std::vector<std::string> order_;
  std::map<std::string, bool> set_;
};

// --server, --timeout, --stream_timeout, --token: registered on a FlagSet, turned into
// ClientOptions.
struct ConnectionFlags {
  std::string server = "localhost:50051";
  std::string timeout = "2s";          // absl duration ("500ms", "2s") or plain seconds
  std::string stream_timeout = "10m";  // whole-stream deadline of reward --file and export
  std::string token;                   // empty: $BANDIT_TOKEN when set, else none
  void Register(FlagSet& flags);
  absl::StatusOr<ClientOptions> ToOptions() const;
};

// Parses flags, then connects. On failure prints the error (and usage for usage errors) and
// returns the exit code in `exit_code`; returns null.
std::unique_ptr<BanditClient> ParseAndConnect(FlagSet& flags, ConnectionFlags& connection,
                                              absl::Span<const std::string> args,
                                              std::vector<std::string>* positional, int* exit_code);

// Prints "banditctl: <CODE>: <message>" to stderr and returns kExitError.
int PrintError(const absl::Status& status);
// Prints "banditctl: <message>" and the usage to stderr and returns kExitUsage.
int PrintUsageError(const std::string& message, const FlagSet& flags);

// Proto3 JSON with proto field names and every primitive field printed (also defaults).
std::string ToJson(const google::protobuf::Message& message, bool pretty);

// "1,2.5,-3" -> {1, 2.5, -3}. Empty text -> {}.
absl::StatusOr<std::vector<double>> ParseDoubleList(const std::string& text);
// "a:1,b:2" -> named features.
absl::Status ParseNamedFeatures(const std::string& text, bandit::v1::Features* features);
// A Features message from --context (dense) or --named; both set is INVALID_ARGUMENT.
absl::StatusOr<bandit::v1::Features> ParseFeatures(const std::string& dense,
                                                   const std::string& named);

// Reads a whole file ("-" is stdin).
absl::StatusOr<std::string> ReadFile(const std::string& path);

// Left-aligned first column, right-aligned others, columns separated by two spaces.
std::string FormatTable(const std::vector<std::vector<std::string>>& rows);

}  // namespace bandit::client::cli

#endif  // CLIENT_CMD_COMMON_H_
