// banditctl: command-line client. A dispatcher only: each subcommand lives in its own file and
// takes the arguments after its name, returning the exit code. `simulate` and `replay` need no
// server (client/offline_commands.h); the others talk to one (client/commands.h).
#include <cstdio>
#include <iostream>
#include <string>
#include <string_view>
#include <vector>

#include "absl/types/span.h"
#include "client/commands.h"
#include "client/offline_commands.h"

namespace {

struct Subcommand {
  const char* name;
  const char* summary;
  int (*run)(absl::Span<const std::string> args);
};

// The offline subcommands, listed before the server ones.
constexpr Subcommand kSubcommands[] = {
    {"simulate", "run policies on a synthetic environment and print a regret table",
     bandit::client::RunSimulateCommand},
    {"replay", "evaluate policies off-policy on a log (OBD, DSJSON, export); --train: warm start",
     bandit::client::RunReplayCommand},
};

// The server subcommands (models, choose, reward, regret, arm, export).
absl::Span<const bandit::client::RpcCommand> RpcSubcommands() {
  return bandit::client::RpcCommands();
}

void PrintUsage(std::ostream& out) {
  out << "usage: banditctl <command> [flags]   (banditctl <command> --help for its flags)\n\n";
  for (const Subcommand& c : kSubcommands) {
    out << "  " << c.name << std::string(12 - std::string_view(c.name).size(), ' ') << c.summary
        << "\n";
  }
  for (const auto& c : RpcSubcommands()) {
    out << "  " << c.name << std::string(12 - std::string_view(c.name).size(), ' ') << c.summary
        << "\n";
  }
  out << "\nserver commands take --server=host:port (default localhost:50051), --timeout=2s,\n"
         "--token (default $BANDIT_TOKEN) or --token_file, --tls_ca/--tls_cert/--tls_key for TLS;\n"
         "errors print 'banditctl: <CODE>: <message>', exit 1\n";
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    PrintUsage(std::cerr);
    return 2;
  }
  const std::string_view command = argv[1];
  if (command == "help" || command == "--help" || command == "-h") {
    PrintUsage(std::cout);
    return 0;
  }
  const std::vector<std::string> args(argv + 2, argv + argc);
  for (const Subcommand& c : kSubcommands) {
    if (command == c.name) return c.run(args);
  }
  for (const auto& c : RpcSubcommands()) {
    if (command == c.name) return c.run(args);
  }
  std::cerr << "banditctl: unknown command " << command << "\n";
  PrintUsage(std::cerr);
  return 2;
}
