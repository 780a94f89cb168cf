// banditctl export: a model's decision log as JSON lines, one DecisionRecord per line.
#include <google/protobuf/util/time_util.h>

#include <fstream>
#include <iostream>

#include "absl/strings/str_cat.h"
#include "client/commands.h"
#include "client/connection.h"
#include "client/output.h"

namespace bandit::client {
namespace {

absl::Status ParseTime(const std::string& flag, const std::string& text,
                       google::protobuf::Timestamp* out) {
  if (!google::protobuf::util::TimeUtil::FromString(text, out)) {
    return absl::InvalidArgumentError(
        absl::StrCat("--", flag, " must be RFC 3339, e.g. 2024-05-01T00:00:00Z; got '", text, "'"));
  }
  return absl::OkStatus();
}

}  // namespace

int RunExportCommand(absl::Span<const std::string> args) {
  cli::FlagSet flags(
      "banditctl export --model=NAME [--start=RFC3339] [--end=RFC3339] [--out=FILE]");
  cli::ConnectionFlags connection;
  std::string model, start, end, out_path;
  flags.String("model", &model, "model name");
  flags.String("start", &start, "first finalisation time, inclusive (default: unbounded)");
  flags.String("end", &end, "last finalisation time, exclusive (default: unbounded)");
  flags.String("out", &out_path, "output file (default: stdout)");
  int exit_code = 0;
  auto client = cli::ParseAndConnect(flags, connection, args, nullptr, &exit_code);
  if (client == nullptr) return exit_code;
  if (model.empty()) return cli::PrintUsageError("missing --model", flags);

  bandit::v1::ExportDecisionsRequest request;
  request.set_model(model);
  if (!start.empty()) {
    if (absl::Status s = ParseTime("start", start, request.mutable_start_time()); !s.ok()) {
      return cli::PrintUsageError(std::string(s.message()), flags);
    }
  }
  if (!end.empty()) {
    if (absl::Status s = ParseTime("end", end, request.mutable_end_time()); !s.ok()) {
      return cli::PrintUsageError(std::string(s.message()), flags);
    }
  }

  std::ofstream file;
  if (!out_path.empty()) {
    file.open(out_path, std::ios::out | std::ios::trunc);
    if (!file)
      return cli::PrintError(absl::PermissionDeniedError(absl::StrCat("cannot write ", out_path)));
  }
  std::ostream& out = out_path.empty() ? std::cout : file;
  int64_t records = 0;
  absl::Status status =
      client->ExportDecisions(request, [&](const bandit::v1::DecisionRecord& record) {
        out << cli::ToJson(record, /*pretty=*/false) << '\n';
        if (!out) return absl::DataLossError("write to the output failed");
        ++records;
        return absl::OkStatus();
      });
  out.flush();
  if (!out) status.Update(absl::DataLossError("write to the output failed"));
  if (!status.ok()) return cli::PrintError(status);
  if (!out_path.empty())
    std::cerr << "banditctl: wrote " << records << " records to " << out_path << "\n";
  return cli::kExitOk;
}

}  // namespace bandit::client
