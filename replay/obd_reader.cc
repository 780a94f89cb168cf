#include "replay/obd_reader.h"

#include <filesystem>
#include <map>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "bandit/features.h"

namespace bandit::replay {

using internal::Av;
using internal::ParseDouble;
using internal::ParseInt;
using internal::RowError;

absl::StatusOr<std::unique_ptr<ObdReader>> ObdReader::Open(const std::string& path,
                                                           const ObdReaderOptions& options) {
  if (options.user_feature_dim < 0 || options.item_category_dim < 0 || options.num_items < 0 ||
      options.position < 0) {
    return absl::InvalidArgumentError(
        "user_feature_dim, item_category_dim, num_items and position must be >= 0");
  }
  auto lines = internal::LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  std::unique_ptr<ObdReader> r(new ObdReader(path, std::move(*lines), options));

  std::string item_path = options.item_context_path;
  if (item_path.empty()) {
    const auto beside = std::filesystem::path(path).parent_path() / "item_context.csv";
    if (std::filesystem::exists(beside)) item_path = beside.string();
  }
  if (!item_path.empty()) {
    if (auto s = r->LoadItemContext(item_path); !s.ok()) return s;
  } else if (options.num_items > 0) {
    auto actions = std::make_shared<std::vector<std::string>>();
    for (int i = 0; i < options.num_items; ++i) {
      actions->push_back(absl::StrCat(i));
      r->item_to_index_.push_back(i);
    }
    r->actions_ = std::move(actions);
  } else {
    return absl::InvalidArgumentError(
        absl::StrCat("no item_context.csv beside ", path, ": give item_context_path or num_items"));
  }
  if (auto s = r->ReadHeader(); !s.ok()) return s;
  return r;
}

absl::Status ObdReader::ReadHeader() {
  auto header = lines().Next();
  if (!header.has_value()) return RowError(file_name(), 1, "empty file: no header");
  std::vector<std::string_view> names;
  internal::SplitFields(*header, ',', &names);
  num_columns_ = names.size();
  col_user_.clear();
  user_names_.clear();
  col_affinity_.clear();
  affinity_names_.clear();
  for (int i = 0; i < static_cast<int>(names.size()); ++i) {
    const std::string_view n = names[i];
    if (n == "timestamp")
      col_timestamp_ = i;
    else if (n == "item_id")
      col_item_ = i;
    else if (n == "position")
      col_position_ = i;
    else if (n == "click")
      col_click_ = i;
    else if (n == "propensity_score")
      col_propensity_ = i;
    else if (absl::StartsWith(Av(n), "user_feature_")) {
      col_user_.push_back(i);
      user_names_.emplace_back(n);
    } else if (absl::StartsWith(Av(n), "user-item_affinity_")) {
      col_affinity_.push_back(i);
      affinity_names_.emplace_back(n);
    }
  }
  for (auto [col, name] :
       {std::pair{col_item_, "item_id"}, std::pair{col_position_, "position"},
        std::pair{col_click_, "click"}, std::pair{col_propensity_, "propensity_score"},
        std::pair{col_timestamp_, "timestamp"}}) {
    if (col < 0) {
      return RowError(file_name(), 1, absl::StrCat("header has no column \"", name, "\""));
    }
  }
  if (!options_.affinity) col_affinity_.clear();
  context_dim_ = options_.user_feature_dim + static_cast<int>(col_affinity_.size());
  return absl::OkStatus();
}

absl::Status ObdReader::LoadItemContext(const std::string& path) {
  auto lines_or = internal::LineReader::Open(path);
  if (!lines_or.ok()) return lines_or.status();
  auto& lines = **lines_or;
  const std::string file = std::filesystem::path(path).filename().string();
  auto header = lines.Next();
  if (!header.has_value()) return RowError(file, 1, "empty file: no header");
  std::vector<std::string_view> names;
  internal::SplitFields(*header, ',', &names);
  std::vector<std::string> header_names(names.begin(), names.end());
  int col_id = -1, col_f0 = -1;
  std::vector<int> col_cat;
  for (int i = 0; i < static_cast<int>(names.size()); ++i) {
    if (names[i] == "item_id")
      col_id = i;
    else if (names[i] == "item_feature_0")
      col_f0 = i;
    else if (absl::StartsWith(Av(names[i]), "item_feature_"))
      col_cat.push_back(i);
  }
  if (col_id < 0) return RowError(file, 1, "header has no column \"item_id\"");
  // Rows by item id, so candidate k is item k whatever the file order.
  std::map<int64_t, std::vector<std::string>> rows;
  std::vector<std::string_view> f;
  while (auto line = lines.Next()) {
    if (line->empty()) continue;
    internal::SplitFields(*line, ',', &f);
    if (f.size() != names.size()) {
      return RowError(file, lines.line(),
                      absl::StrCat("expected ", names.size(), " fields, got ", f.size()));
    }
    int64_t id;
    if (!ParseInt(f[col_id], &id) || id < 0 || id > 1000000) {
      return RowError(file, lines.line(),
                      absl::StrCat("item_id \"", Av(f[col_id]), "\" is not an id"));
    }
    if (rows.count(id)) return RowError(file, lines.line(), absl::StrCat("duplicate item_id ", id));
    rows[id] = std::vector<std::string>(f.begin(), f.end());
  }
  if (rows.empty()) return RowError(file, 2, "no items");
  const int k = static_cast<int>(rows.size());
  arm_feature_dim_ = 1 + options_.item_category_dim;
  auto features = std::make_shared<Eigen::MatrixXd>(Eigen::MatrixXd::Zero(arm_feature_dim_, k));
  auto actions = std::make_shared<std::vector<std::string>>();
  item_to_index_.assign(rows.rbegin()->first + 1, -1);
  int index = 0;
  for (const auto& [id, row] : rows) {
    item_to_index_[id] = index;
    actions->push_back(absl::StrCat(id));
    if (col_f0 >= 0) {
      double v;
      if (!ParseDouble(row[col_f0], &v)) {
        return RowError(file, 0,
                        absl::StrCat("item ", id, ": item_feature_0 \"", Av(row[col_f0]),
                                     "\" is not a number"));
      }
      (*features)(0, index) = v;
    }
    if (options_.item_category_dim > 0) {
      for (int c : col_cat) {
        const std::string name = absl::StrCat(header_names[c], "=", Av(row[c]));
        AddHashedFeature(name, 1.0, features->col(index).tail(options_.item_category_dim));
      }
    }
    ++index;
  }
  actions_ = std::move(actions);
  arm_features_ = std::move(features);
  return absl::OkStatus();
}

void ObdReader::AddCategorical(std::string_view column, std::string_view value,
                               Eigen::Ref<Eigen::VectorXd> out) {
  // name_buf_ keeps its capacity, so building "column=value" does not allocate per row.
  name_buf_.assign(column);
  name_buf_.push_back('=');
  name_buf_.append(value);
  AddHashedFeature(name_buf_, 1.0, out);
}

absl::StatusOr<ObdReader::Row> ObdReader::ParseLine(std::string_view text, LoggedEvent* e) {
  internal::SplitFields(text, ',', &fields_);
  const int64_t ln = line();
  const std::string& file = file_name();
  if (fields_.size() != num_columns_) {
    return RowError(file, ln,
                    absl::StrCat("expected ", num_columns_, " fields, got ", fields_.size()));
  }
  int64_t item, position;
  double click, p;
  if (!ParseInt(fields_[col_item_], &item)) {
    return RowError(file, ln,
                    absl::StrCat("item_id \"", Av(fields_[col_item_]), "\" is not an integer"));
  }
  if (item < 0 || item >= static_cast<int64_t>(item_to_index_.size()) || item_to_index_[item] < 0) {
    return RowError(file, ln, absl::StrCat("unknown item_id ", item));
  }
  if (!ParseInt(fields_[col_position_], &position) || position < 1) {
    return RowError(
        file, ln,
        absl::StrCat("position \"", Av(fields_[col_position_]), "\" is not a position >= 1"));
  }
  if (!ParseDouble(fields_[col_click_], &click) || (click != 0.0 && click != 1.0)) {
    return RowError(file, ln,
                    absl::StrCat("click \"", Av(fields_[col_click_]), "\" is not 0 or 1"));
  }
  if (!ParseDouble(fields_[col_propensity_], &p)) {
    return RowError(
        file, ln,
        absl::StrCat("propensity_score \"", Av(fields_[col_propensity_]), "\" is not a number"));
  }
  if (!(p > 0.0 && p <= 1.0)) {
    return RowError(
        file, ln,
        absl::StrCat("propensity_score ", Av(fields_[col_propensity_]), " outside (0, 1]"));
  }
  double ts;
  if (!internal::ParseTimestamp(fields_[col_timestamp_], &ts)) {
    return RowError(file, ln,
                    absl::StrCat("timestamp \"", Av(fields_[col_timestamp_]), "\" is not a time"));
  }
  e->context.resize(context_dim_);
  e->context.setZero();
  const int ud = options_.user_feature_dim;
  if (ud > 0) {
    for (size_t j = 0; j < col_user_.size(); ++j) {
      AddCategorical(user_names_[j], fields_[col_user_[j]], e->context.head(ud));
    }
  }
  for (size_t j = 0; j < col_affinity_.size(); ++j) {
    double v;
    if (!ParseDouble(fields_[col_affinity_[j]], &v)) {
      return RowError(file, ln,
                      absl::StrCat(affinity_names_[j], " \"",
                                   Av(fields_[col_affinity_[j]]), "\" is not a number"));
    }
    e->context(ud + static_cast<int>(j)) = v;
  }
  e->actions = actions_;
  e->arm_features = arm_features_;
  e->logged_index = item_to_index_[item];
  e->propensity = p;
  e->reward = click;
  e->timestamp = ts;
  e->position = static_cast<int>(position);
  e->line = ln;
  e->event_id.clear();
  if (options_.position > 0 && e->position != options_.position) return Row::kFiltered;
  return Row::kEvent;
}

}  // namespace bandit::replay
