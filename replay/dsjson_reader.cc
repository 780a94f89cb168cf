#include "replay/dsjson_reader.h"

#include <cmath>
#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "bandit/features.h"

namespace bandit::replay {
namespace {

using Json = nlohmann::json;

// Adds the features of one namespace object (or the top level, ns empty) to out.
void AddFeatures(const Json& obj, std::string_view ns, Eigen::Ref<Eigen::VectorXd> out,
                 std::string* name) {
  for (const auto& [key, v] : obj.items()) {
    if (!key.empty() && key[0] == '_') continue;
    if (v.is_object()) {
      AddFeatures(v, key, out, name);
      continue;
    }
    name->clear();
    if (!ns.empty()) absl::StrAppend(name, internal::Av(ns), "^");
    name->append(key);
    if (v.is_number()) {
      const double x = v.get<double>();
      if (std::isfinite(x) && x != 0.0) AddHashedFeature(*name, x, out);
    } else if (v.is_boolean()) {
      if (v.get<bool>()) AddHashedFeature(*name, 1.0, out);
    } else if (v.is_string()) {
      absl::StrAppend(name, "=", v.get_ref<const std::string&>());
      AddHashedFeature(*name, 1.0, out);
    } else if (v.is_array()) {
      const size_t base = name->size();
      for (size_t i = 0; i < v.size(); ++i) {
        if (!v[i].is_number()) continue;
        name->resize(base);
        absl::StrAppend(name, "[", i, "]");
        AddHashedFeature(*name, v[i].get<double>(), out);
      }
    }
  }
}

const Json* Field(const Json& obj, const char* key) {
  auto it = obj.find(key);
  return it == obj.end() ? nullptr : &*it;
}

}  // namespace

absl::StatusOr<std::unique_ptr<DsjsonReader>> DsjsonReader::Open(
    const std::string& path, const DsjsonReaderOptions& options) {
  if (options.context_dim < 1 || options.arm_feature_dim < 0) {
    return absl::InvalidArgumentError("context_dim must be >= 1 and arm_feature_dim >= 0");
  }
  auto lines = internal::LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  return std::unique_ptr<DsjsonReader>(new DsjsonReader(path, std::move(*lines), options));
}

absl::StatusOr<DsjsonReader::Row> DsjsonReader::ParseLine(std::string_view line, LoggedEvent* e) {
  const int64_t ln = this->line();
  auto err = [&](std::string_view what) { return internal::RowError(file_name(), ln, what); };
  const Json j = Json::parse(line.begin(), line.end(), nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return err("not valid JSON");
  if (!j.is_object()) return err("not a JSON object");

  const Json* cost = Field(j, "_label_cost");
  if (cost == nullptr || !cost->is_number()) return err("_label_cost missing or not a number");
  if (!std::isfinite(cost->get<double>())) return err("_label_cost is not finite");
  const Json* prob = Field(j, "_label_probability");
  if (prob == nullptr || !prob->is_number()) {
    return err("_label_probability missing or not a number");
  }
  const double p = prob->get<double>();
  if (!(p > 0.0 && p <= 1.0)) return err(absl::StrCat("_label_probability ", p, " outside (0, 1]"));
  const Json* c = Field(j, "c");
  if (c == nullptr || !c->is_object()) return err("c (the context) missing or not an object");
  const Json* multi = Field(*c, "_multi");
  if (multi != nullptr && !multi->is_array()) return err("c._multi is not an array");
  const Json* a = Field(j, "a");
  if (a != nullptr && !a->is_array()) return err("a is not an array");
  int k =
      multi != nullptr ? static_cast<int>(multi->size()) : (a ? static_cast<int>(a->size()) : 0);
  if (k < 1) return err("no actions (c._multi and a are empty or missing)");

  int64_t index = -1;
  if (const Json* li = Field(j, "_labelIndex"); li != nullptr) {
    if (!li->is_number_integer()) return err("_labelIndex is not an integer");
    index = li->get<int64_t>();
  }
  if (const Json* la = Field(j, "_label_Action"); la != nullptr) {
    if (!la->is_number_integer()) return err("_label_Action is not an integer");
    const int64_t action = la->get<int64_t>();
    // 1-based; checked before subtracting (INT64_MIN - 1 would overflow).
    if (action < 1) return err(absl::StrCat("unknown action: _label_Action ", action, " < 1"));
    const int64_t from_action = action - 1;
    if (index >= 0 && index != from_action) {
      return err(
          absl::StrCat("_labelIndex ", index, " disagrees with _label_Action ", from_action + 1));
    }
    index = from_action;
  }
  if (index < 0 && !Field(j, "_labelIndex") && !Field(j, "_label_Action")) {
    return err("neither _labelIndex nor _label_Action given");
  }
  if (index < 0 || index >= k) {
    return err(absl::StrCat("unknown action: logged index ", index, " outside [0, ", k, ")"));
  }
  if (a != nullptr) {
    for (const auto& id : *a) {
      if (!id.is_number_integer() || id.get<int64_t>() < 1 || id.get<int64_t>() > k) {
        return err(absl::StrCat("a holds ", id.dump(), ", not an action in 1..", k));
      }
    }
  }
  if (const Json* pv = Field(j, "p"); pv != nullptr) {
    if (!pv->is_array()) return err("p is not an array");
    for (const auto& x : *pv) {
      if (!x.is_number() || !(x.get<double>() >= 0.0 && x.get<double>() <= 1.0)) {
        return err(absl::StrCat("p holds ", x.dump(), ", not a probability"));
      }
    }
  }

  std::string name;
  e->context.resize(options_.context_dim);
  e->context.setZero();
  AddFeatures(*c, "", e->context, &name);
  // Finite values can still sum past the largest double in one hash bucket.
  if (!e->context.allFinite()) return err("c: a hashed feature overflows (not finite)");
  if (options_.arm_feature_dim > 0 && multi != nullptr) {
    auto f = std::make_shared<Eigen::MatrixXd>(Eigen::MatrixXd::Zero(options_.arm_feature_dim, k));
    for (int i = 0; i < k; ++i) {
      if (!(*multi)[i].is_object()) return err(absl::StrCat("c._multi[", i, "] is not an object"));
      AddFeatures((*multi)[i], "", f->col(i), &name);
      if (!f->col(i).allFinite()) {
        return err(absl::StrCat("c._multi[", i, "]: a hashed feature overflows (not finite)"));
      }
    }
    e->arm_features = std::move(f);
  } else {
    e->arm_features.reset();
  }
  if (!e->actions || static_cast<int>(e->actions->size()) != k) {
    auto ids = std::make_shared<std::vector<std::string>>();
    for (int i = 1; i <= k; ++i) ids->push_back(absl::StrCat(i));
    e->actions = std::move(ids);
  }
  e->logged_index = static_cast<int>(index);
  e->propensity = p;
  e->reward = -cost->get<double>();
  e->position = 0;
  e->line = ln;
  e->timestamp = 0.0;
  if (const Json* ts = Field(j, "Timestamp"); ts != nullptr) {
    if (!ts->is_string() ||
        !internal::ParseTimestamp(ts->get_ref<const std::string&>(), &e->timestamp)) {
      return err(absl::StrCat("Timestamp ", ts->dump(), " is not a time"));
    }
  }
  e->event_id.clear();
  if (const Json* id = Field(j, "EventId"); id != nullptr && id->is_string()) {
    e->event_id = id->get<std::string>();
  }
  return Row::kEvent;
}

}  // namespace bandit::replay
