// banditctl's one flag parser: every subcommand (models, choose, ..., simulate, replay) declares
// its flags on a FlagSet, parses them once and copies the values into the options of the library
// it calls. Flag names are the bandit.proto ModelSpec field names where a flag sets one
// (--ridge_lambda, --forgetting_half_life in seconds, --exploration_floor, --epsilon_decay).
//
// Not thread-safe; used only from banditctl's main thread.
#ifndef CLIENT_FLAGS_H_
#define CLIENT_FLAGS_H_

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "absl/types/span.h"

namespace bandit::client::cli {

// Flags of one subcommand. Accepted spellings: --name=value, --name value, and for booleans
// --name, --name=true|false, --noname. Unknown flags and malformed values are INVALID_ARGUMENT.
// The registered pointers must outlive Parse(); a flag's default is the pointee's value when it
// is registered.
class FlagSet {
 public:
  // `usage_line` follows "usage: "; `help`, when not empty, is printed after the flag list.
  explicit FlagSet(std::string usage_line, std::string help = "")
      : usage_line_(std::move(usage_line)), help_(std::move(help)) {}

  void String(const std::string& name, std::string* value, const std::string& help);
  void Double(const std::string& name, double* value, const std::string& help);
  void Int(const std::string& name, int* value, const std::string& help);
  void Int64(const std::string& name, int64_t* value, const std::string& help);
  void Uint64(const std::string& name, uint64_t* value, const std::string& help);
  void Bool(const std::string& name, bool* value, const std::string& help);

  // Parses `args`; anything not starting with "--" (and everything after "--") goes to
  // `positional` when it is non-null, else is an error.
  absl::Status Parse(absl::Span<const std::string> args, std::vector<std::string>* positional);
  // True when Parse() saw --name.
  bool IsSet(const std::string& name) const { return set_.count(name) > 0; }
  // "usage: <usage_line>", one line per flag, then the help text.
  std::string Usage() const;

 private:
  enum class Kind { kString, kDouble, kInt, kInt64, kUint64, kBool };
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
  std::string help_;
  std::map<std::string, Flag> flags_;
  std::vector<std::string> order_;
  std::map<std::string, bool> set_;
};

// A comma-separated flag value as its items, blank items dropped ("a, b,,c" -> {a, b, c}).
std::vector<std::string> SplitList(const std::string& text);

// A duration flag's value: "500ms", "2s", "10m" (absl::ParseDuration) or a plain number of
// seconds. InvalidArgument naming --flag when it is neither or not > 0.
absl::StatusOr<absl::Duration> ParseDurationFlag(const std::string& flag, const std::string& text);

// The common start of every subcommand: registers --help on `flags` and parses `args`.
// Returns true when the command should go on. Otherwise sets *exit_code: kExitOk after printing
// the usage to stdout for --help, kExitUsage after printing the error and the usage to stderr.
bool ParseCommandLine(FlagSet& flags, absl::Span<const std::string> args,
                      std::vector<std::string>* positional, int* exit_code);

}  // namespace bandit::client::cli

#endif  // CLIENT_FLAGS_H_
