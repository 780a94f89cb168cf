// One logged bandit decision as offline replay sees it, and the reader interface every log format
// implements (obd_reader.h, dsjson_reader.h, decision_log_reader.h).
//
// Threading: a LogReader is used by one thread at a time.
#ifndef REPLAY_LOGGED_EVENT_H_
#define REPLAY_LOGGED_EVENT_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace bandit::replay {

struct LoggedEvent {
  // Shared context (no bias term): the reader's context_dim() values.
  Eigen::VectorXd context;
  // Per-candidate features, arm_feature_dim() x K (column k for candidate k); null or 0 rows when
  // the format has none. Shared, because many formats repeat the same matrix on every row.
  std::shared_ptr<const Eigen::MatrixXd> arm_features;
  // Candidate action ids, K >= 1 entries. Shared for the same reason; a reader that reuses the
  // same vector on every row lets the replay engine reuse its id -> arm mapping.
  std::shared_ptr<const std::vector<std::string>> actions;
  int logged_index = 0;     // index into actions of the logged (shown) action
  double propensity = 1.0;  // logging probability of that action, in (0, 1]
  double reward = 0.0;
  double timestamp = 0.0;   // seconds since the Unix epoch (0 when the format has none)
  int position = 0;         // OBD display position (1..3); 0 when the format has none
  int64_t line = 0;         // 1-based line number in the file (the header is line 1 for CSV)
  std::string event_id;     // when the format has one

  int num_actions() const { return actions ? static_cast<int>(actions->size()) : 0; }
  const std::string& logged_action() const { return (*actions)[logged_index]; }
};

// Options every reader shares.
struct ReadOptions {
  // true: a malformed row is counted, its message kept (up to max_messages) and skipped.
  // false (default): the first malformed row ends reading with InvalidArgument "file:line: ...".
  bool skip_bad = false;
  // How many skipped-row messages ReadStats keeps. Default 20.
  int max_messages = 20;
};

struct ReadStats {
  int64_t rows = 0;      // events returned
  int64_t skipped = 0;   // malformed rows skipped (skip_bad)
  int64_t filtered = 0;  // well-formed rows left out by a filter (e.g. OBD position)
  std::vector<std::string> messages;  // first skipped-row messages, "file:line: what"
};

class LogReader {
 public:
  virtual ~LogReader() = default;

  // Fills *event with the next event and returns true; false at the end of the log. Reusing one
  // event across calls avoids allocation. Errors: InvalidArgument "file:line: what" for a
  // malformed row (unless skip_bad), Internal/NotFound for I/O failures.
  virtual absl::StatusOr<bool> Next(LoggedEvent* event) = 0;
  // Starts again from the first event (stats are reset). Replay makes two passes when the
  // doubly robust estimator needs a cross-fitted reward model.
  virtual absl::Status Rewind() = 0;

  virtual int context_dim() const = 0;
  virtual int arm_feature_dim() const = 0;
  // Fraction of the input consumed, in [0, 1] (for progress and ETA).
  virtual double progress() const = 0;
  virtual const ReadStats& stats() const = 0;
};

// Events held in memory (tests, synthetic logs).
class VectorLogReader : public LogReader {
 public:
  VectorLogReader(std::vector<LoggedEvent> events, int context_dim, int arm_feature_dim)
      : events_(std::move(events)), context_dim_(context_dim), arm_feature_dim_(arm_feature_dim) {}

  absl::StatusOr<bool> Next(LoggedEvent* event) override {
    if (next_ >= events_.size()) return false;
    *event = events_[next_++];
    ++stats_.rows;
    return true;
  }
  absl::Status Rewind() override {
    next_ = 0;
    stats_ = ReadStats();
    return absl::OkStatus();
  }
  int context_dim() const override { return context_dim_; }
  int arm_feature_dim() const override { return arm_feature_dim_; }
  double progress() const override {
    return events_.empty() ? 1.0 : static_cast<double>(next_) / events_.size();
  }
  const ReadStats& stats() const override { return stats_; }

 private:
  std::vector<LoggedEvent> events_;
  size_t next_ = 0;
  int context_dim_;
  int arm_feature_dim_;
  ReadStats stats_;
};

}  // namespace bandit::replay

#endif  // REPLAY_LOGGED_EVENT_H_
