// banditctl checkpoint DIR: asks the server to write a checkpoint of its data directory into
// DIR (a path on the server's machine, inside its checkpoint_root) and prints what it wrote.
#include <iostream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/commands.h"
#include "client/connection.h"
#include "client/output.h"

namespace bandit::client {

int RunCheckpointCommand(absl::Span<const std::string> args) {
  cli::FlagSet flags(
      "banditctl checkpoint DIR [--json]\n"
      "  DIR: absolute path on the server, inside its checkpoint_root, that does not exist yet.\n"
      "  Start a server on a copy of DIR (--data_dir) to restore it or to seed a replica.");
  cli::ConnectionFlags connection;
  // The server flushes its memtables first: seconds on a large store, not the usual 2 s.
  connection.timeout = "120s";
  bool json = false;
  flags.Bool("json", &json, "print the CreateCheckpointResponse as one line of JSON");
  int exit_code = 0;
  std::vector<std::string> positional;
  auto client = cli::ParseAndConnect(flags, connection, args, &positional, &exit_code);
  if (client == nullptr) return exit_code;
  if (positional.size() != 1) return cli::PrintUsageError("need one DIR", flags);

  absl::StatusOr<bandit::v1::CreateCheckpointResponse> r = client->CreateCheckpoint(positional[0]);
  if (!r.ok()) return cli::PrintError(r.status());
  if (json) {
    std::cout << cli::ToJson(*r, /*pretty=*/false) << "\n";
    return cli::kExitOk;
  }
  const double ms = r->duration().seconds() * 1e3 + r->duration().nanos() / 1e6;
  std::cout << cli::FormatTable({
      {"directory", r->directory()},
      {"learner cursor", absl::StrCat(r->learner_cursor())},
      {"size", absl::StrFormat("%.1f MiB (%d bytes)", r->size_bytes() / 1048576.0,
                               r->size_bytes())},
      {"files", absl::StrCat(r->files())},
      {"learner held", absl::StrFormat("%.1f ms", ms)},
  });
  return cli::kExitOk;
}

}  // namespace bandit::client
