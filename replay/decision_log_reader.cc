#include "replay/decision_log_reader.h"

#include <cmath>
#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"

namespace bandit::replay {
namespace {

using Json = nlohmann::json;

const Json* Field(const Json& obj, const char* camel, const char* snake) {
  auto it = obj.find(camel);
  if (it != obj.end()) return &*it;
  it = obj.find(snake);
  return it == obj.end() ? nullptr : &*it;
}

// A proto3 JSON double: a number or a numeric string, finite.
bool AsDouble(const Json& v, double* out) {
  if (v.is_number()) {
    *out = v.get<double>();
  } else if (v.is_string()) {
    if (!internal::ParseDouble(v.get_ref<const std::string&>(), out)) return false;
  } else {
    return false;
  }
  return std::isfinite(*out);
}

bool AsInt(const Json& v, int64_t* out) {
  if (v.is_number_integer()) {
    *out = v.get<int64_t>();
    return true;
  }
  return v.is_string() && internal::ParseInt(v.get_ref<const std::string&>(), out);
}

}  // namespace

absl::StatusOr<std::unique_ptr<DecisionLogReader>> DecisionLogReader::Open(
    const std::string& path, const DecisionLogReaderOptions& options) {
  auto lines = internal::LineReader::Open(path);
  if (!lines.ok()) return lines.status();
  std::unique_ptr<DecisionLogReader> r(new DecisionLogReader(path, std::move(*lines), options));
  // Learn the dimensions from the first row Next accepts (an empty log has dimension 0).
  LoggedEvent first;
  auto got = r->Next(&first);
  if (!got.ok()) return got.status();
  if (r->context_dim_ < 0) r->context_dim_ = 0;
  if (r->arm_feature_dim_ < 0) r->arm_feature_dim_ = 0;
  if (auto s = r->Rewind(); !s.ok()) return s;
  return r;
}

absl::StatusOr<DecisionLogReader::Row> DecisionLogReader::ParseLine(std::string_view line,
                                                                    LoggedEvent* event) {
  if (absl::Status s = ParseRecord(line, event, &model_); !s.ok()) return s;
  if (!options_.model.empty() && model_ != options_.model) return Row::kFiltered;
  // A dropped decision (deferred, never shown) has no reward to evaluate: not a logged round.
  if (dropped_) return Row::kFiltered;
  return Row::kEvent;
}

absl::Status DecisionLogReader::ParseRecord(std::string_view line, LoggedEvent* e,
                                            std::string* model) {
  const int64_t ln = this->line();
  auto err = [&](std::string_view what) { return internal::RowError(file_name(), ln, what); };
  const Json j = Json::parse(line.begin(), line.end(), nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return err("not valid JSON");
  if (!j.is_object()) return err("not a JSON object");

  model->clear();
  dropped_ = false;
  if (const Json* o = Field(j, "outcome", "outcome"); o != nullptr) {
    dropped_ = (o->is_string() && o->get_ref<const std::string&>() == "DROPPED") ||
               (o->is_number_integer() && o->get<int64_t>() == 3);
  }
  if (const Json* m = Field(j, "model", "model"); m != nullptr) {
    if (!m->is_string()) return err("model is not a string");
    *model = m->get<std::string>();
  }
  const Json* arms = Field(j, "candidateArms", "candidate_arms");
  if (arms == nullptr || !arms->is_array() || arms->empty()) {
    return err("candidateArms missing or empty");
  }
  auto ids = std::make_shared<std::vector<std::string>>();
  ids->reserve(arms->size());
  for (const auto& a : *arms) {
    if (!a.is_string())
      return err(absl::StrCat("candidateArms holds ", a.dump(), ", not a string"));
    ids->push_back(a.get<std::string>());
  }
  const int k = static_cast<int>(ids->size());

  int64_t chosen = 0;
  if (const Json* c = Field(j, "chosenIndex", "chosen_index");
      c != nullptr && !AsInt(*c, &chosen)) {
    return err(absl::StrCat("chosenIndex ", c->dump(), " is not an integer"));
  }
  if (chosen < 0 || chosen >= k) {
    return err(absl::StrCat("unknown action: chosenIndex ", chosen, " outside [0, ", k, ")"));
  }
  if (const Json* ca = Field(j, "chosenArm", "chosen_arm"); ca != nullptr) {
    if (!ca->is_string() || ca->get_ref<const std::string&>() != (*ids)[chosen]) {
      return err(absl::StrCat("chosenArm ", ca->dump(), " is not candidateArms[", chosen, "] \"",
                              (*ids)[chosen], "\""));
    }
  }
  double p = 0.0;
  const Json* pj = Field(j, "propensity", "propensity");
  if (pj == nullptr) return err("propensity missing");
  if (!AsDouble(*pj, &p)) return err(absl::StrCat("propensity ", pj->dump(), " is not a number"));
  if (!(p > 0.0 && p <= 1.0)) return err(absl::StrCat("propensity ", p, " outside (0, 1]"));
  double reward = 0.0;
  if (const Json* r = Field(j, "reward", "reward"); r != nullptr && !AsDouble(*r, &reward)) {
    return err(absl::StrCat("reward ", r->dump(), " is not a number"));
  }

  const Json* ctx = Field(j, "context", "context");
  const int cd = ctx == nullptr ? 0 : static_cast<int>(ctx->is_array() ? ctx->size() : 0);
  if (ctx != nullptr && !ctx->is_array()) return err("context is not an array");
  if (context_dim_ >= 0 && cd != context_dim_) {
    return err(absl::StrCat("context has ", cd, " values, expected ", context_dim_));
  }
  e->context.resize(cd);
  for (int i = 0; i < cd; ++i) {
    if (!AsDouble((*ctx)[i], &e->context(i))) {
      return err(absl::StrCat("context[", i, "] ", (*ctx)[i].dump(), " is not a number"));
    }
  }
  const Json* af = Field(j, "armFeatures", "arm_features");
  if (af != nullptr && !af->is_array()) return err("armFeatures is not an array");
  const int n_af = af == nullptr ? 0 : static_cast<int>(af->size());
  if (n_af % k != 0) {
    return err(absl::StrCat("armFeatures has ", n_af, " values, not a multiple of the ", k,
                            " candidates"));
  }
  const int ad = n_af / k;
  if (arm_feature_dim_ >= 0 && ad != arm_feature_dim_) {
    return err(
        absl::StrCat("armFeatures has ", ad, " values per candidate, expected ", arm_feature_dim_));
  }
  if (ad > 0) {
    auto f = std::make_shared<Eigen::MatrixXd>(ad, k);
    for (int i = 0; i < n_af; ++i) {
      // Candidate-major: candidate i / ad, feature i % ad.
      if (!AsDouble((*af)[i], &(*f)(i % ad, i / ad))) {
        return err(absl::StrCat("armFeatures[", i, "] ", (*af)[i].dump(), " is not a number"));
      }
    }
    e->arm_features = std::move(f);
  } else {
    e->arm_features.reset();
  }
  e->timestamp = 0.0;
  if (const Json* t = Field(j, "decisionTime", "decision_time"); t != nullptr) {
    if (!t->is_string() ||
        !internal::ParseTimestamp(t->get_ref<const std::string&>(), &e->timestamp)) {
      return err(absl::StrCat("decisionTime ", t->dump(), " is not an RFC 3339 time"));
    }
  }
  e->event_id.clear();
  if (const Json* id = Field(j, "eventId", "event_id"); id != nullptr) {
    if (!id->is_string()) return err("eventId is not a string");
    e->event_id = id->get<std::string>();
  }
  if (context_dim_ < 0) context_dim_ = cd;
  if (arm_feature_dim_ < 0) arm_feature_dim_ = ad;
  e->actions = std::move(ids);
  e->logged_index = static_cast<int>(chosen);
  e->propensity = p;
  e->reward = reward;
  e->position = 0;
  e->line = ln;
  return absl::OkStatus();
}

}  // namespace bandit::replay
