#include "client/cmd_common.h"

#include <google/protobuf/util/json_util.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <iterator>
#include <sstream>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "absl/time/time.h"

namespace bandit::client::cli {

void FlagSet::Add(const std::string& name, Kind kind, void* value, const std::string& help,
                  std::string default_text) {
  if (flags_.count(name) == 0) order_.push_back(name);
  flags_[name] = Flag{kind, value, help, std::move(default_text)};
}

void FlagSet::String(const std::string& name, std::string* value, const std::string& help) {
  Add(name, Kind::kString, value, help, value->empty() ? "" : *value);
}
void FlagSet::Double(const std::string& name, double* value, const std::string& help) {
  Add(name, Kind::kDouble, value, help, absl::StrCat(*value));
}
void FlagSet::Int64(const std::string& name, int64_t* value, const std::string& help) {
  Add(name, Kind::kInt64, value, help, absl::StrCat(*value));
}
void FlagSet::Bool(const std::string& name, bool* value, const std::string& help) {
  Add(name, Kind::kBool, value, help, *value ? "true" : "false");
}

absl::Status FlagSet::Assign(const std::string& name, Flag& flag, const std::string& text) {
  bool ok = true;
  switch (flag.kind) {
    case Kind::kString:
      *static_cast<std::string*>(flag.value) = text;
      break;
    case Kind::kDouble:
      ok = absl::SimpleAtod(text, static_cast<double*>(flag.value));
      break;
    case Kind::kInt64:
      ok = absl::SimpleAtoi(text, static_cast<int64_t*>(flag.value));
      break;
    case Kind::kBool:
      ok = absl::SimpleAtob(text, static_cast<bool*>(flag.value));
      break;
  }
  if (!ok)
    return absl::InvalidArgumentError(absl::StrCat("bad value for --", name, ": '", text, "'"));
  set_[name] = true;
  return absl::OkStatus();
}

absl::Status FlagSet::Parse(absl::Span<const std::string> args,
                            std::vector<std::string>* positional) {
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& arg = args[i];
    if (arg == "--") {
      for (++i; i < args.size(); ++i) {
        if (positional == nullptr) {
          return absl::InvalidArgumentError(absl::StrCat("unexpected argument '", args[i], "'"));
        }
        positional->push_back(args[i]);
      }
      break;
    }
    if (!absl::StartsWith(arg, "--")) {
      if (positional == nullptr) {
        return absl::InvalidArgumentError(absl::StrCat("unexpected argument '", arg, "'"));
      }
      positional->push_back(arg);
      continue;
    }
    std::string body = arg.substr(2);
    std::string name = body;
    std::string value;
    bool has_value = false;
    if (size_t eq = body.find('='); eq != std::string::npos) {
      name = body.substr(0, eq);
      value = body.substr(eq + 1);
      has_value = true;
    }
    auto it = flags_.find(name);
    if (it == flags_.end() && !has_value && absl::StartsWith(name, "no")) {
      auto negated = flags_.find(name.substr(2));
      if (negated != flags_.end() && negated->second.kind == Kind::kBool) {
        *static_cast<bool*>(negated->second.value) = false;
        set_[negated->first] = true;
        continue;
      }
    }
    if (it == flags_.end())
      return absl::InvalidArgumentError(absl::StrCat("unknown flag --", name));
    if (!has_value) {
      if (it->second.kind == Kind::kBool) {
        value = "true";
      } else if (i + 1 < args.size()) {
        value = args[++i];
      } else {
        return absl::InvalidArgumentError(absl::StrCat("flag --", name, " needs a value"));
      }
    }
    if (absl::Status s = Assign(name, it->second, value); !s.ok()) return s;
  }
  return absl::OkStatus();
}

std::string FlagSet::Usage() const {
  std::string out = absl::StrCat("usage: ", usage_line_, "\n");
  size_t width = 0;
  for (const std::string& name : order_) width = std::max(width, name.size());
  for (const std::string& name : order_) {
    const Flag& flag = flags_.at(name);
    absl::StrAppend(&out, "  --", name, std::string(width - name.size() + 2, ' '), flag.help);
    if (!flag.default_text.empty()) absl::StrAppend(&out, " (default ", flag.default_text, ")");
    absl::StrAppend(&out, "\n");
  }
  return out;
}

void ConnectionFlags::Register(FlagSet& flags) {
  flags.String("server", &server, "server address host:port");
  flags.String("timeout", &timeout, "per-call deadline, e.g. 500ms, 2s, or seconds");
  flags.String("stream_timeout", &stream_timeout,
               "deadline of a whole stream (export, reward --file)");
  flags.String("token", &token, "bearer token (default $BANDIT_TOKEN)");
}

namespace {

// "500ms", "2s", "10m" (absl::ParseDuration) or a plain number of seconds; must be > 0.
absl::StatusOr<absl::Duration> ParseTimeout(const std::string& flag, const std::string& text) {
  absl::Duration value;
  double seconds = 0;
  if (absl::SimpleAtod(text, &seconds)) {
    value = absl::Seconds(seconds);
  } else if (!absl::ParseDuration(text, &value)) {
    return absl::InvalidArgumentError(absl::StrCat("bad --", flag, " '", text, "'"));
  }
  if (value <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError(absl::StrCat("--", flag, " must be > 0, got '", text, "'"));
  }
  return value;
}

}  // namespace

absl::StatusOr<ClientOptions> ConnectionFlags::ToOptions() const {
  ClientOptions options;
  options.target = server;
  absl::StatusOr<absl::Duration> deadline = ParseTimeout("timeout", timeout);
  if (!deadline.ok()) return deadline.status();
  options.deadline = *deadline;
  absl::StatusOr<absl::Duration> stream_deadline = ParseTimeout("stream_timeout", stream_timeout);
  if (!stream_deadline.ok()) return stream_deadline.status();
  options.stream_deadline = *stream_deadline;
  options.bearer_token = token;
  if (options.bearer_token.empty()) {
    if (const char* env = std::getenv("BANDIT_TOKEN"); env != nullptr) options.bearer_token = env;
  }
  return options;
}

int PrintError(const absl::Status& status) {
  std::cerr << "banditctl: " << absl::StatusCodeToString(status.code()) << ": " << status.message()
            << "\n";
  return kExitError;
}

int PrintUsageError(const std::string& message, const FlagSet& flags) {
  std::cerr << "banditctl: " << message << "\n" << flags.Usage();
  return kExitUsage;
}

std::unique_ptr<BanditClient> ParseAndConnect(FlagSet& flags, ConnectionFlags& connection,
                                              absl::Span<const std::string> args,
                                              std::vector<std::string>* positional,
                                              int* exit_code) {
  connection.Register(flags);
  bool help = false;
  flags.Bool("help", &help, "print this usage");
  if (absl::Status s = flags.Parse(args, positional); !s.ok()) {
    *exit_code = PrintUsageError(std::string(s.message()), flags);
    return nullptr;
  }
  if (help) {
    std::cout << flags.Usage();
    *exit_code = kExitOk;
    return nullptr;
  }
  absl::StatusOr<ClientOptions> options = connection.ToOptions();
  if (!options.ok()) {
    *exit_code = PrintUsageError(std::string(options.status().message()), flags);
    return nullptr;
  }
  absl::StatusOr<std::unique_ptr<BanditClient>> client = BanditClient::Connect(*options);
  if (!client.ok()) {
    *exit_code = PrintError(client.status());
    return nullptr;
  }
  *exit_code = kExitOk;
  return *std::move(client);
}

std::string ToJson(const google::protobuf::Message& message, bool pretty) {
  google::protobuf::util::JsonPrintOptions options;
  options.always_print_primitive_fields = true;
  options.preserve_proto_field_names = true;
  options.add_whitespace = pretty;
  std::string out;
  // Printing a valid message cannot fail (no Any fields in bandit.v1).
  (void)google::protobuf::util::MessageToJsonString(message, &out, options);
  if (pretty && !out.empty() && out.back() == '\n') out.pop_back();
  return out;
}

absl::StatusOr<std::vector<double>> ParseDoubleList(const std::string& text) {
  std::vector<double> values;
  if (absl::StripAsciiWhitespace(text).empty()) return values;
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    double v = 0;
    if (!absl::SimpleAtod(absl::StripAsciiWhitespace(part), &v)) {
      return absl::InvalidArgumentError(absl::StrCat("not a number: '", part, "'"));
    }
    values.push_back(v);
  }
  return values;
}

absl::Status ParseNamedFeatures(const std::string& text, bandit::v1::Features* features) {
  if (absl::StripAsciiWhitespace(text).empty()) return absl::OkStatus();
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    std::pair<absl::string_view, absl::string_view> kv =
        absl::StrSplit(part, absl::MaxSplits(':', 1));
    absl::string_view key = absl::StripAsciiWhitespace(kv.first);
    double v = 0;
    if (key.empty() || !absl::SimpleAtod(absl::StripAsciiWhitespace(kv.second), &v)) {
      return absl::InvalidArgumentError(
          absl::StrCat("named feature must be name:value, got '", part, "'"));
    }
    (*features->mutable_named())[std::string(key)] = v;
  }
  return absl::OkStatus();
}

absl::StatusOr<bandit::v1::Features> ParseFeatures(const std::string& dense,
                                                   const std::string& named) {
  bandit::v1::Features features;
  if (!dense.empty() && !named.empty()) {
    return absl::InvalidArgumentError("give dense or named features, not both");
  }
  absl::StatusOr<std::vector<double>> values = ParseDoubleList(dense);
  if (!values.ok()) return values.status();
  for (double v : *values) features.add_dense(v);
  if (absl::Status s = ParseNamedFeatures(named, &features); !s.ok()) return s;
  return features;
}

absl::StatusOr<std::string> ReadFile(const std::string& path) {
  if (path == "-") {
    return std::string(std::istreambuf_iterator<char>(std::cin), std::istreambuf_iterator<char>());
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::ostringstream buffer;
  buffer << in.rdbuf();
  if (in.bad()) return absl::DataLossError(absl::StrCat("cannot read ", path));
  return buffer.str();
}

std::string FormatTable(const std::vector<std::vector<std::string>>& rows) {
  std::vector<size_t> widths;
  for (const auto& row : rows) {
    if (widths.size() < row.size()) widths.resize(row.size(), 0);
    for (size_t c = 0; c < row.size(); ++c) widths[c] = std::max(widths[c], row[c].size());
  }
  std::string out;
  for (const auto& row : rows) {
    std::string line;
    for (size_t c = 0; c < row.size(); ++c) {
      const std::string pad(widths[c] - row[c].size(), ' ');
      if (c > 0) line += "  ";
      line += c == 0 ? row[c] + pad : pad + row[c];
    }
    absl::StrAppend(&out, absl::StripTrailingAsciiWhitespace(line), "\n");
  }
  return out;
}

}  // namespace bandit::client::cli
