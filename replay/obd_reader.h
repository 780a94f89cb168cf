// Reader of the Open Bandit Dataset CSV (Saito et al. 2021), e.g. obd/bts/men/men.csv.
//
// Columns are found by their header name (the first column, a row index, has an empty header and
// is ignored): timestamp, item_id, position, click, propensity_score, user_feature_* and
// user-item_affinity_*. Every row becomes one LoggedEvent:
//   actions     all items of item_context.csv (ids "0".."K-1"), every item a candidate every row
//   logged      the row's item_id; propensity = propensity_score (must be in (0, 1]);
//               reward = click (0 or 1); position kept (and optionally filtered on)
//   context     [ hashed user features (user_feature_dim) | user-item affinities (as many as the
//               header has; 34 for men) ]
//   arm features (when item_context.csv is found)
//               [ item_feature_0 | hashed item_feature_1..3 (item_category_dim) ], one column per
//               item
// Categorical features (user_feature_j = h, item_feature_j = h) are one-hot features named
// "user_feature_j=h" folded into a fixed dimension by the signed hashing trick
// (bandit/features.h) rather than by a vocabulary from a first pass: the dimension does not
// depend on the file, one pass suffices, and the same user gets the same vector in the random
// and the bts logs. With 3..9 values per column a few buckets collide; signs make collisions
// cancel in expectation.
//
// Speed: lines are split in place on string_views and numbers parsed with std::from_chars; after
// the first row nothing is allocated per row.
//
// Threading: one thread at a time.
#ifndef REPLAY_OBD_READER_H_
#define REPLAY_OBD_READER_H_

#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "replay/line_reader.h"
#include "replay/logged_event.h"

namespace bandit::replay {

struct ObdReaderOptions {
  ReadOptions read;
  // item_context.csv; empty (default) means "item_context.csv beside the log, if it exists".
  std::string item_context_path;
  // Number of items when there is no item context (items 0..num_items-1). Default 0: an item
  // context is required.
  int num_items = 0;
  // Keep only rows shown at this position (1..3); 0 (default) keeps every row.
  int position = 0;
  // Hash buckets for the user_feature_* one-hots. Default 24 (so that bias + 24 + 34 affinities
  // = 59 <= 64 for the men campaign). >= 0.
  int user_feature_dim = 24;
  // Include the user-item_affinity_* columns in the context. Default true.
  bool affinity = true;
  // Hash buckets for item_feature_1..3; the arm features are 1 + item_category_dim long.
  // Default 7. >= 0.
  int item_category_dim = 7;
};

class ObdReader : public internal::LineLogReader {
 public:
  // Reads the header (and item_context.csv); InvalidArgument "file:1: ..." when a required
  // column is missing, NotFound when a file cannot be opened.
  static absl::StatusOr<std::unique_ptr<ObdReader>> Open(const std::string& path,
                                                        const ObdReaderOptions& options);

  int context_dim() const override { return context_dim_; }
  int arm_feature_dim() const override { return arm_feature_dim_; }

  const std::vector<std::string>& actions() const { return *actions_; }

 private:
  ObdReader(std::string path, std::unique_ptr<internal::LineReader> lines,
            const ObdReaderOptions& options)
      : LineLogReader(std::move(path), std::move(lines), options.read), options_(options) {}
  absl::Status ReadHeader();
  absl::Status LoadItemContext(const std::string& path);
  // One data row; rows at another position than options_.position are filtered.
  absl::StatusOr<Row> ParseLine(std::string_view line, LoggedEvent* event) override;
  int header_lines() const override { return 1; }
  void AddCategorical(std::string_view column, std::string_view value,
                      Eigen::Ref<Eigen::VectorXd> out);

  ObdReaderOptions options_;
  size_t num_columns_ = 0;
  int col_timestamp_ = -1, col_item_ = -1, col_position_ = -1, col_click_ = -1,
      col_propensity_ = -1;
  std::vector<int> col_user_;          // user_feature_* columns
  std::vector<std::string> user_names_;
  std::vector<int> col_affinity_;      // user-item_affinity_* columns, in header order
  std::vector<std::string> affinity_names_;
  std::vector<int> item_to_index_;     // item_id -> candidate index, -1 when unknown
  std::shared_ptr<const std::vector<std::string>> actions_;
  std::shared_ptr<const Eigen::MatrixXd> arm_features_;
  int context_dim_ = 0;
  int arm_feature_dim_ = 0;
  std::vector<std::string_view> fields_;  // reused per row
  std::string name_buf_;                  // reused per row for hashed feature names
};

}  // namespace bandit::replay

#endif  // REPLAY_OBD_READER_H_
