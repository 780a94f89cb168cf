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
// must match. Records with outcome DROPPED (deferred decisions never shown) are skipped: they
// were never learned from and have no reward.
//
// Threading: one thread at a time.
#ifndef REPLAY_DECISION_LOG_READER_H_
#define REPLAY_DECISION_LOG_READER_H_

#include <memory>
#include <string>
#include <string_view>
#include <utility>

#include "absl/status/statusor.h"
#include "replay/line_reader.h"
#include "replay/logged_event.h"

namespace bandit::replay {

struct DecisionLogReaderOptions {
  ReadOptions read;
  // Keep only records of this model; empty (default) keeps all.
  std::string model;
};

class DecisionLogReader : public internal::LineLogReader {
 public:
  // Reads ahead to the first well-formed row to learn the dimensions, then rewinds.
  static absl::StatusOr<std::unique_ptr<DecisionLogReader>> Open(
      const std::string& path, const DecisionLogReaderOptions& options);

  int context_dim() const override { return context_dim_; }
  int arm_feature_dim() const override { return arm_feature_dim_; }

 private:
  DecisionLogReader(std::string path, std::unique_ptr<internal::LineReader> lines,
                    const DecisionLogReaderOptions& options)
      : LineLogReader(std::move(path), std::move(lines), options.read), options_(options) {}
  // Records of another model than options_.model are filtered.
  absl::StatusOr<Row> ParseLine(std::string_view line, LoggedEvent* event) override;
  // Parses one record; *model receives its model name.
  absl::Status ParseRecord(std::string_view line, LoggedEvent* event, std::string* model);

  DecisionLogReaderOptions options_;
  int context_dim_ = -1;  // -1 until the first row fixes it
  int arm_feature_dim_ = -1;
  std::string model_;     // the current record's model, reused per row
  bool dropped_ = false;  // the current record's outcome is DROPPED
};

}  // namespace bandit::replay

#endif  // REPLAY_DECISION_LOG_READER_H_
