// The server core end to end (server/bandit_core.h): every RPC's request, parsed from raw bytes
// with ParseFromArray, goes through the same call the gRPC handler makes (validation, decisions,
// rewards, the learner, reports), on one BanditCore per process over a real RocksDB directory in
// a scratch dir, with a ManualClock so reward windows expire when the input says.
//
// Input: records [u8 tag][u16 length][message bytes], tag % 14 selects the call:
//   0 CreateModel 1 GetModel 2 ListModels 3 UpdateModel 4 DeleteModel 5 Choose 6 Reward
//   7 Activate 8 GetRegret 9 GetArm 10 ExportDecisions 11 ImportModel 12 Drain (max_wait capped)
//   13 advance the clock by the u16 length in seconds, log the expiries due (no message).
// Each input starts from the same models: every model is deleted and two are created, "m"
// (LinUCB, context_dim 2, 60 s window) and "t" (linear TS, context_dim 2, arm_feature_dim 1,
// LEARN_LATE); then the clock moves on by an hour, so ids and windows of earlier inputs are
// apart from this one's. What an earlier input left behind (decision-log rows, used client event
// ids) can still change an answer, so a reproduction is exact only when run alone.
// Checked: no crash; no call answers INTERNAL, UNKNOWN, DATA_LOSS or UNAVAILABLE (the store is
// healthy, so those would be bugs); a Choose answer names a candidate with a propensity in (0, 1];
// after the input the learner drains without error (nothing an RPC accepted poisons it).
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "bandit/server/v1/server_config.pb.h"
#include "bandit/v1/bandit.pb.h"
#include "fuzz/fuzz_util.h"
#include "google/protobuf/stubs/logging.h"
#include "server/bandit_core.h"
#include "server/clock.h"
#include "server/config.h"

namespace {

namespace v1 = bandit::v1;

constexpr int64_t kStartUs = 1'700'000'000'000'000;
constexpr int64_t kHourUs = 3'600'000'000;
// A fresh directory and clock after this many inputs or this much clock time, so the store stays
// small and the clock far from overflow.
constexpr int kInputsPerCore = 20000;
constexpr int64_t kMaxClockUs = kStartUs + 1000 * 365 * 24 * kHourUs;

// Statuses a healthy store never produces for any request.
void CheckAnswer(const absl::Status& s, const char* call) {
  if (s.ok() || !(absl::IsInternal(s) || absl::IsUnknown(s) || absl::IsDataLoss(s) ||
                  absl::IsUnavailable(s))) {
    if (absl::IsInvalidArgument(s)) FUZZ_CHECK(!s.message().empty());
    return;
  }
  std::fprintf(stderr, "%s answered %s\n", call, s.ToString().c_str());
  std::abort();
}

class Fixture {
 public:
  server::BanditCore& core() { return *core_; }
  server::ManualClock& clock() { return clock_; }

  // Before each input: a usable core, the two baseline models and nothing else.
  void StartInput() {
    if (core_ == nullptr || ++inputs_ >= kInputsPerCore || clock_.Now() > kMaxClockUs) Reset();
    clock_.Advance(kHourUs);
    CheckAnswer(core_->ExpireDue(), "ExpireDue");
    absl::StatusOr<v1::ListModelsResponse> models = core_->admin().ListModels();
    CheckAnswer(models.status(), "ListModels");
    for (const v1::Model& m : models->models()) {
      v1::DeleteModelRequest del;
      del.set_name(m.spec().name());
      CheckAnswer(core_->admin().DeleteModel(del), "DeleteModel");
    }
    for (const v1::ModelSpec& spec : BaselineSpecs()) {
      v1::CreateModelRequest req;
      *req.mutable_spec() = spec;
      CheckAnswer(core_->admin().CreateModel(req).status(), "CreateModel (baseline)");
    }
  }

 private:
  static std::vector<v1::ModelSpec> BaselineSpecs() {
    v1::ModelSpec m;
    m.set_name("m");
    m.set_context_dim(2);
    m.mutable_reward_window()->set_seconds(60);
    v1::ModelSpec t;
    t.set_name("t");
    t.set_policy(v1::LINEAR_TS);
    t.set_context_dim(2);
    t.set_arm_feature_dim(1);
    t.mutable_reward_window()->set_seconds(60);
    t.set_late_rewards(v1::LEARN_LATE);
    return {m, t};
  }

  void Reset() {
    core_.reset();  // drains and stops the learner
    std::error_code ec;
    if (!dir_.empty()) std::filesystem::remove_all(dir_, ec);
    dir_ = fuzz::ScratchDir() + "/db" + std::to_string(resets_++);
    bandit::server::v1::ServerConfig config;
    config.set_data_dir(dir_);
    // The background scan reads the manual clock; short, because shutdown waits one interval.
    config.set_expiry_interval_ms(20);
    config.set_decision_log_retention_s(86400);
    server::ApplyConfigDefaults(&config);
    if (absl::Status s = server::ValidateConfig(config); !s.ok()) {
      std::fprintf(stderr, "config: %s\n", s.ToString().c_str());
      std::abort();
    }
    clock_.Set(kStartUs);
    absl::StatusOr<std::unique_ptr<server::BanditCore>> core =
        server::BanditCore::Create(config, clock_.AsClock());
    if (!core.ok()) {
      std::fprintf(stderr, "BanditCore::Create: %s\n", core.status().ToString().c_str());
      std::abort();
    }
    core_ = *std::move(core);
    inputs_ = 0;
  }

  server::ManualClock clock_;
  std::unique_ptr<server::BanditCore> core_;
  std::string dir_;
  int inputs_ = 0;
  int resets_ = 0;
};

Fixture& TheFixture() {
  // Leaked: destroying it at exit would race the scratch directory's removal.
  static Fixture* f = new Fixture;
  return *f;
}

template <typename M>
bool Parse(std::string_view bytes, M* m) {
  return m->ParseFromArray(bytes.data(), static_cast<int>(bytes.size()));
}

void CheckChoose(const v1::ChooseRequest& req, const v1::ChooseResponse& resp) {
  bool found = false;
  for (const v1::Candidate& c : req.candidates()) found = found || c.arm_id() == resp.arm_id();
  FUZZ_CHECK(found);
  FUZZ_CHECK(resp.propensity() > 0.0 && resp.propensity() <= 1.0);
  FUZZ_CHECK(!resp.event_id().empty());
  FUZZ_CHECK(resp.ranking_size() <= req.candidates_size());
}

void Call(server::BanditCore& core, server::ManualClock& clock, int tag, uint16_t len,
          std::string_view msg) {
  switch (tag) {
    case 0: {
      v1::CreateModelRequest req;
      if (Parse(msg, &req)) CheckAnswer(core.admin().CreateModel(req).status(), "CreateModel");
      break;
    }
    case 1: {
      v1::GetModelRequest req;
      if (Parse(msg, &req)) CheckAnswer(core.admin().GetModel(req).status(), "GetModel");
      break;
    }
    case 2:
      CheckAnswer(core.admin().ListModels().status(), "ListModels");
      break;
    case 3: {
      v1::UpdateModelRequest req;
      if (Parse(msg, &req)) CheckAnswer(core.admin().UpdateModel(req).status(), "UpdateModel");
      break;
    }
    case 4: {
      v1::DeleteModelRequest req;
      if (Parse(msg, &req)) CheckAnswer(core.admin().DeleteModel(req), "DeleteModel");
      break;
    }
    case 5: {
      v1::ChooseRequest req;
      if (!Parse(msg, &req)) break;
      v1::ChooseResponse resp;
      const absl::Status s = core.decisions().Choose(req, &resp);
      CheckAnswer(s, "Choose");
      if (s.ok()) CheckChoose(req, resp);
      break;
    }
    case 6: {
      v1::RewardRequest req;
      if (!Parse(msg, &req)) break;
      absl::StatusOr<server::RewardVerdict> v = core.rewards().Reward(req);
      CheckAnswer(v.status(), "Reward");
      if (v.ok()) CheckAnswer(server::VerdictStatus(*v), "Reward verdict");
      break;
    }
    case 7: {
      v1::ActivateRequest req;
      if (!Parse(msg, &req)) break;
      absl::StatusOr<server::RewardVerdict> v = core.rewards().Activate(req);
      CheckAnswer(v.status(), "Activate");
      if (v.ok()) CheckAnswer(server::VerdictStatus(*v), "Activate verdict");
      break;
    }
    case 8: {
      v1::GetRegretRequest req;
      if (Parse(msg, &req)) CheckAnswer(core.reports().GetRegret(req).status(), "GetRegret");
      break;
    }
    case 9: {
      v1::GetArmRequest req;
      if (Parse(msg, &req)) CheckAnswer(core.reports().GetArm(req).status(), "GetArm");
      break;
    }
    case 10: {
      v1::ExportDecisionsRequest req;
      if (!Parse(msg, &req)) break;
      int records = 0;
      CheckAnswer(core.reports().ExportDecisions(
                      req, [&](const v1::DecisionRecord&) { return ++records < 100; }),
                  "ExportDecisions");
      break;
    }
    case 11: {
      v1::ImportModelRequest req;
      if (Parse(msg, &req)) CheckAnswer(core.admin().ImportModel(req).status(), "ImportModel");
      break;
    }
    case 12: {
      v1::DrainRequest req;
      if (!Parse(msg, &req)) break;
      // The wait is on the wall clock (at most 1 s): keep it short, the input decides nothing.
      req.mutable_max_wait()->set_seconds(0);
      req.mutable_max_wait()->set_nanos(1'000'000);
      (void)core.WaitForLearner(req);
      break;
    }
    case 13:
      clock.Advance(int64_t{len} * 1'000'000);
      CheckAnswer(core.ExpireDue(), "ExpireDue");
      break;
  }
}

}  // namespace

// Invalid UTF-8 in a string field is a parse failure, which protobuf also logs: keep it quiet.
extern "C" int LLVMFuzzerInitialize(int*, char***) {
  google::protobuf::SetLogHandler(nullptr);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  Fixture& f = TheFixture();
  f.StartInput();
  fuzz::Bytes in(data, size);
  while (!in.empty()) {
    const int tag = in.U8() % 14;
    const uint16_t len = in.U16();
    const std::string_view msg = tag == 13 ? std::string_view() : in.Take(len);
    Call(f.core(), f.clock(), tag, len, msg);
  }
  CheckAnswer(f.core().Drain(), "Drain (learner)");
  return 0;
}
