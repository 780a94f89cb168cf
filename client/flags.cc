#include "client/flags.h"

#include <algorithm>
#include <iostream>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/output.h"

namespace bandit::client::cli {

void FlagSet::Add(const std::string& name, Kind kind, void* value, const std::string& help,
                  std::string default_text) {
  if (flags_.count(name) == 0) order_.push_back(name);
  flags_[name] = Flag{kind, value, help, std::move(default_text)};
}

void FlagSet::String(const std::string& name, std::string* value, const std::string& help) {
  Add(name, Kind::kString, value, help, *value);
}
void FlagSet::Double(const std::string& name, double* value, const std::string& help) {
  Add(name, Kind::kDouble, value, help, absl::StrCat(*value));
}
void FlagSet::Int(const std::string& name, int* value, const std::string& help) {
  Add(name, Kind::kInt, value, help, absl::StrCat(*value));
}
void FlagSet::Int64(const std::string& name, int64_t* value, const std::string& help) {
  Add(name, Kind::kInt64, value, help, absl::StrCat(*value));
}
void FlagSet::Uint64(const std::string& name, uint64_t* value, const std::string& help) {
  Add(name, Kind::kUint64, value, help, absl::StrCat(*value));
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
    case Kind::kInt:
      ok = absl::SimpleAtoi(text, static_cast<int*>(flag.value));
      break;
    case Kind::kInt64:
      ok = absl::SimpleAtoi(text, static_cast<int64_t*>(flag.value));
      break;
    case Kind::kUint64:
      ok = absl::SimpleAtoi(text, static_cast<uint64_t*>(flag.value));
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
  auto add_positional = [&](const std::string& arg) -> absl::Status {
    if (positional == nullptr) {
      return absl::InvalidArgumentError(absl::StrCat("unexpected argument '", arg, "'"));
    }
    positional->push_back(arg);
    return absl::OkStatus();
  };
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& arg = args[i];
    if (arg == "--") {
      for (++i; i < args.size(); ++i) {
        if (absl::Status s = add_positional(args[i]); !s.ok()) return s;
      }
      break;
    }
    if (!absl::StartsWith(arg, "--")) {
      if (absl::Status s = add_positional(arg); !s.ok()) return s;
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
  if (!help_.empty()) absl::StrAppend(&out, "\n", help_);
  return out;
}

absl::StatusOr<absl::Duration> ParseDurationFlag(const std::string& flag,
                                                 const std::string& text) {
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

std::vector<std::string> SplitList(const std::string& text) {
  return absl::StrSplit(text, ',', absl::SkipWhitespace());
}

bool ParseCommandLine(FlagSet& flags, absl::Span<const std::string> args,
                      std::vector<std::string>* positional, int* exit_code) {
  bool help = false;
  flags.Bool("help", &help, "print this usage");
  if (absl::Status s = flags.Parse(args, positional); !s.ok()) {
    *exit_code = PrintUsageError(std::string(s.message()), flags);
    return false;
  }
  if (help) {
    std::cout << flags.Usage();
    *exit_code = kExitOk;
    return false;
  }
  *exit_code = kExitOk;
  return true;
}

}  // namespace bandit::client::cli
