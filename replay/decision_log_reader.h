// Reader of the service's own decision log: JSON lines as `banditctl export` writes them, each
// the proto3 JSON form of bandit.v1.DecisionRecord (proto/bandit/v1/bandit.proto). Parsed as
// plain JSON with nlohmann::json (no protobuf dependency), accepting both the camelCase names
// proto3 JSON prints (eventId, candidateArms, ...) and the snake_case field names.
//
// proto3 JSON omits fields at their default, so a missing chosenIndex is 0, a missing reward 0,
// a missing context / armFeatures empty. Numbers may be JSON numbers or strings (int64 is printed
// as a string; doubles may be); "NaN" and "Infinity" are rejected. Required: candidateArms
// non-empty, propensity in (0, 1] (so it cannot be defaulted), chosenIndex in range and, when
// present, chosenArm == candidateArms[chosenIndex], armFeatures a multiple of the candidate count.
// The context length and the arm feature length are taken from the first row; every later row
// must match.
//
// Threading: one thread at a time.
#ifndef CLIENT_DECISION_LOG_READER_H_
#define CLIENT_DECISION_LOG_READER_H_

#include <memory>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "client/line_reader.h"
#include "client/logged_event.h"

namespace bandit::client {

struct DecisionLogReaderOptions {
  ReadOptions read;
  // Keep only records of this model; empty (default) keeps all.
  std::string model;
};

class DecisionLogReader : public LogReader {
 public:
  // Reads ahead to the first well-formed row to learn the dimensions, then rewinds.
  static absl::StatusOr<std::unique_ptr<DecisionLogReader>> Open(
      const std::string& path, const DecisionLogReaderOptions& options);

  absl::StatusOr<bool> Next(LoggedEvent* event) override;
  absl::Status Rewind() override;
  int context_dim() const override { return context_dim_; }
  int arm_feature_dim() const override { return arm_feature_dim_; }
  double progress() const override { return lines_->progress(); }
  const ReadStats& stats() const override { return stats_; }

 private:
  DecisionLogReader() = default;
  // Parses one line; *model receives the record's model name.
  absl::Status ParseLine(std::string_view line, LoggedEvent* event, std::string* model);

  DecisionLogReaderOptions options_;
  std::string path_;
  std::string file_name_;
  std::unique_ptr<internal::LineReader> lines_;
  int context_dim_ = -1;  // -1 until the first row fixes it
  int arm_feature_dim_ = -1;
  ReadStats stats_;
};

}  // namespace bandit::client

#endif  // CLIENT_DECISION_LOG_READER_H_
