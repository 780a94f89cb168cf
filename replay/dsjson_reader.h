// Reader of Vowpal Wabbit's decision-service JSON ("DSJSON"): one JSON object per line,
//   {"_label_cost": -1, "_label_probability": 0.8, "_label_Action": 2, "_labelIndex": 1,
//    "a": [2, 1, 3], "p": [0.8, 0.1, 0.1], "EventId": "e1", "Timestamp": "2019-...Z",
//    "c": {"User": {"age": 25, "tier": "gold"}, "_multi": [{"Item": {"id": "x"}}, ...]}}
// Mapping to a LoggedEvent:
//   reward      -_label_cost (VW minimises cost)
//   propensity  _label_probability (must be in (0, 1])
//   logged      _labelIndex (0-based) or _label_Action - 1 (both given: they must agree)
//   actions     "1".."K", the 1-based positions in c._multi (K = |_multi|, else |a|): DSJSON has no
//               action ids beyond positions, so logs whose action sets vary between rows should
//               be replayed with shared-context features only
//   context     the shared features of c, hashed into context_dim
//   arm features each _multi entry's features, hashed into arm_feature_dim (0: ignored)
// Feature names: a property of an object-valued namespace ns is "ns^name"; a top-level scalar
// property is "name". Numbers give their value, true gives 1, a string s gives the one-hot
// feature "ns^name=s", an array of numbers gives "ns^name[i]". Keys starting with '_' other than
// _multi are metadata and ignored. Names are folded into the dimension with the signed hashing
// trick (bandit/features.h).
// Parsed with nlohmann::json (Debian nlohmann-json3-dev), without exceptions.
//
// Threading: one thread at a time.
#ifndef REPLAY_DSJSON_READER_H_
#define REPLAY_DSJSON_READER_H_

#include <memory>
#include <string>
#include <string_view>
#include <utility>

#include "absl/status/statusor.h"
#include "replay/line_reader.h"
#include "replay/logged_event.h"

namespace bandit::replay {

struct DsjsonReaderOptions {
  ReadOptions read;
  int context_dim = 32;      // hash buckets for shared features, >= 1. Default 32.
  int arm_feature_dim = 32;  // hash buckets for per-action features, >= 0. Default 32.
};

class DsjsonReader : public internal::LineLogReader {
 public:
  static absl::StatusOr<std::unique_ptr<DsjsonReader>> Open(const std::string& path,
                                                           const DsjsonReaderOptions& options);

  int context_dim() const override { return options_.context_dim; }
  int arm_feature_dim() const override { return options_.arm_feature_dim; }

 private:
  DsjsonReader(std::string path, std::unique_ptr<internal::LineReader> lines,
               const DsjsonReaderOptions& options)
      : LineLogReader(std::move(path), std::move(lines), options.read), options_(options) {}
  absl::StatusOr<Row> ParseLine(std::string_view line, LoggedEvent* event) override;

  DsjsonReaderOptions options_;
};

}  // namespace bandit::replay

#endif  // REPLAY_DSJSON_READER_H_
