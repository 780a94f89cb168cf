// Reading the files banditctl's subcommands take (--spec_json=@FILE, --file).
//
// Threading: any thread; "-" reads std::cin.
#ifndef CLIENT_FILES_H_
#define CLIENT_FILES_H_

#include <string>

#include "absl/status/statusor.h"

namespace bandit::client::cli {

// Reads a whole file ("-" is stdin). NotFound when it cannot be opened, DataLoss on a read error.
absl::StatusOr<std::string> ReadFile(const std::string& path);

}  // namespace bandit::client::cli

#endif  // CLIENT_FILES_H_
