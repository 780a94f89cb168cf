// A server::BanditCore on a fresh temporary RocksDB directory with a ManualClock, for tests of
// the server logic without gRPC. Tests drive expiry by hand: clock().Advance, then ExpireDue()
// and Drain(). After Drain() the applied state is deterministic (the learner thread and Drain
// serialise on one mutex).
//
// The background expiry scan does run, every kExpiryIntervalMs: Learner::Stop cannot interrupt
// its sleep, so a long interval would make every shutdown wait that long (see
// learner_shutdown_test). It reads the same ManualClock, so it can only log expiries that are
// due, which ExpireDue() would log too; a reward verdict never depends on whether an EXPIRE of
// an overdue decision is logged yet (it is late either way). So: call ExpireDue() before
// asserting on finalised state, and assert "logged but not applied" states in event_log_test.
//
// Threading: the harness itself is for the test's main thread; core() is thread-safe.
#ifndef TESTS_TESTUTIL_CORE_HARNESS_H_
#define TESTS_TESTUTIL_CORE_HARNESS_H_

#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>
#include <utility>

#include <gtest/gtest.h>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/server/v1/server_config.pb.h"
#include "bandit/v1/bandit.pb.h"
#include "server/bandit_core.h"
#include "server/clock.h"
#include "server/config.h"

namespace testutil {

class CoreHarness {
 public:
  static constexpr int kExpiryIntervalMs = 20;

  CoreHarness() {
    char tmpl[] = "/tmp/server_test-XXXXXX";
    if (mkdtemp(tmpl) == nullptr) std::abort();
    root_ = tmpl;
    config_.set_data_dir(root_ + "/db");
    config_.set_expiry_interval_ms(kExpiryIntervalMs);
    server::ApplyConfigDefaults(&config_);
  }
  ~CoreHarness() {
    core_.reset();
    std::error_code ec;
    std::filesystem::remove_all(root_, ec);
  }
  CoreHarness(const CoreHarness&) = delete;
  CoreHarness& operator=(const CoreHarness&) = delete;

  // Config changes apply at the next Open / Restart.
  bandit::server::v1::ServerConfig& config() { return config_; }
  server::ManualClock& clock() { return clock_; }
  server::BanditCore& core() { return *core_; }
  server::BanditCore* operator->() { return core_.get(); }

  // Opens the core on the harness's directory. Use with ASSERT_THAT(h.Open(), IsOk()).
  absl::Status Open() {
    absl::StatusOr<std::unique_ptr<server::BanditCore>> core =
        server::BanditCore::Create(config_, clock_.AsClock());
    if (!core.ok()) return core.status();
    core_ = *std::move(core);
    return absl::OkStatus();
  }
  // Destroys the core (which drains the learner) and opens it again on the same directory.
  absl::Status Restart() {
    core_.reset();
    return Open();
  }

  // Destroys the core (Shutdown drains the learner); the directory stays for the next Open.
  void Close() { core_.reset(); }

  // Advances the clock, logs every expiry due and applies the log.
  absl::Status AdvanceAndExpire(int64_t us) {
    clock_.Advance(us);
    if (absl::Status s = core_->ExpireDue(); !s.ok()) return s;
    return core_->Drain();
  }

 private:
  std::string root_;
  bandit::server::v1::ServerConfig config_;
  server::ManualClock clock_;
  std::unique_ptr<server::BanditCore> core_;
};

// A spec with `context_dim` dense features, a bias, no arm features, and a reward window.
inline bandit::v1::ModelSpec BasicSpec(const std::string& name, int context_dim = 2,
                                       int64_t reward_window_s = 60) {
  bandit::v1::ModelSpec spec;
  spec.set_name(name);
  spec.set_context_dim(context_dim);
  spec.mutable_reward_window()->set_seconds(reward_window_s);
  return spec;
}

// A ChooseRequest over the given arms with a dense context.
inline bandit::v1::ChooseRequest MakeChoose(const std::string& model,
                                            std::initializer_list<double> context,
                                            std::initializer_list<const char*> arms,
                                            const std::string& event_id = "") {
  bandit::v1::ChooseRequest req;
  req.set_model(model);
  for (double v : context) req.mutable_context()->add_dense(v);
  for (const char* a : arms) req.add_candidates()->set_arm_id(a);
  req.set_event_id(event_id);
  return req;
}

}  // namespace testutil

#endif  // TESTS_TESTUTIL_CORE_HARNESS_H_
