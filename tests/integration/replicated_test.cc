// bandit-server replicas on one JetStream log (issue 12; server/replicated/replica.h): real
// bandit-server processes on loopback, each with its own RocksDB directory, on a real 3-node
// nats-server cluster (tests/integration/nats_cluster.h), driven through gRPC only.
//
//   1. Choose and Reward through random replicas (rewards mostly through another replica than
//      the decision's), a replica SIGKILLed and restarted, a NATS node SIGKILLed and restarted,
//      then windows run out: every acknowledged decision and reward is applied exactly once on
//      every replica (counters), and the replicas' posteriors, decision logs and regret
//      estimates are identical, byte for byte.
//   2. Two of three NATS nodes down: Choose and Reward answer UNAVAILABLE and nothing is applied
//      anywhere; after recovery the same calls (same event ids) succeed, once.
//   3. A new, empty replica started later reads the stream from its start and converges.
//   4. A replica whose learner lags the stream by max_learner_lag refuses Choose, Reward and
//      Activate (RESOURCE_EXHAUSTED), publishing nothing, until it caught up.
//
// Waiting: never on the wall clock. Drain (caught up with what the stream holds), counters,
// and the cluster's monitoring endpoints (NatsCluster). Skips when nats-server is missing.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <stdlib.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "tests/integration/nats_cluster.h"
#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace {

namespace v1 = ::bandit::v1;
using integration::GetArm;
using integration::GetRegret;
using integration::MakeContext;
using integration::NatsCluster;
using integration::ServerHarness;
using integration::ServerOptions;
using integration::ToAbsl;
using testutil::IsOk;
using testutil::StatusIs;

constexpr char kStream[] = "BANDIT_EVENTS";
constexpr char kModel[] = "rep";
constexpr int kArms = 4;
constexpr int kContextDim = 3;
constexpr double kDefaultReward = 0.25;
// Rewarded decisions get a window no run outlasts (crashes and elections happen inside it);
// only the decisions meant to expire are made after UpdateModel shortens it.
constexpr int kWindowSeconds = 3600;
constexpr int kExpiryWindowSeconds = 3;
// Attempts of a call answered UNAVAILABLE (an election, a restart): what a client retries.
constexpr int kAttempts = 30;

std::string ArmId(int a) { return absl::StrCat("arm-", a); }

v1::ModelSpec Spec(int window_seconds) {
  v1::ModelSpec spec;
  spec.set_name(kModel);
  spec.set_policy(v1::LINEAR_TS);
  spec.set_context_dim(kContextDim);
  spec.mutable_reward_window()->set_seconds(window_seconds);
  spec.set_default_reward(kDefaultReward);
  spec.set_seed(11);
  return spec;
}

class ReplicatedTest : public testing::Test {
 protected:
  void SetUp() override {
    if (integration::FindNatsServer().empty()) {
      GTEST_SKIP() << "nats-server is not installed (Debian: apt-get install nats-server, or set "
                      "BANDIT_NATS_SERVER): the replicated-log tests need a real cluster";
    }
    absl::StatusOr<std::unique_ptr<NatsCluster>> cluster = NatsCluster::Start({});
    ASSERT_THAT(cluster, IsOk());
    cluster_ = *std::move(cluster);
  }

  // Starts one more replica (empty data directory, unless `extra` names another with
  // --data_dir: the last one wins) on the cluster.
  // `behind`: the replica may start behind the stream, so Start returns once health answers at
  // all (NOT_SERVING until it caught up), not only SERVING.
  ServerHarness* AddReplica(const std::vector<std::string>& extra = {}, bool behind = false) {
    ServerOptions options;
    options.accept_not_serving = behind;
    options.extra_flags = {"--nats_urls=" + absl::StrJoin(cluster_->client_urls(), ","),
                           absl::StrCat("--replicated_stream=", kStream)};
    options.extra_flags.insert(options.extra_flags.end(), extra.begin(), extra.end());
    absl::StatusOr<std::unique_ptr<ServerHarness>> s = ServerHarness::Start(options);
    EXPECT_THAT(s, IsOk());
    if (!s.ok()) return nullptr;
    replicas_.push_back(*std::move(s));
    return replicas_.back().get();
  }

  // Drain until the replica has applied everything the stream held (bounded polls; each waits
  // on the server up to 1 s).
  absl::Status CatchUp(ServerHarness& s) {
    for (int poll = 0; poll < 600; ++poll) {
      v1::DrainRequest req;
      req.mutable_max_wait()->set_seconds(1);
      v1::DrainResponse resp;
      absl::Status st = ToAbsl(s.stub().Drain(MakeContext().get(), req, &resp));
      if (!st.ok()) return st;
      if (resp.caught_up()) return absl::OkStatus();
    }
    return absl::DeadlineExceededError("replica never caught up with the stream:\n" + s.LogTail());
  }
  void CatchUpAll() {
    for (auto& r : replicas_) {
      if (r->running()) {
        ASSERT_THAT(CatchUp(*r), IsOk());
      }
    }
  }

  absl::Status CreateModel(ServerHarness& s) {
    v1::CreateModelRequest req;
    *req.mutable_spec() = Spec(kWindowSeconds);
    v1::Model resp;
    return ToAbsl(s.stub().CreateModel(MakeContext().get(), req, &resp));
  }
  absl::Status ShortenWindow(ServerHarness& s) {
    v1::UpdateModelRequest req;
    *req.mutable_spec() = Spec(kExpiryWindowSeconds);
    v1::Model resp;
    return ToAbsl(s.stub().UpdateModel(MakeContext().get(), req, &resp));
  }

  v1::ChooseRequest ChooseRequest(const std::string& id) {
    v1::ChooseRequest req;
    req.set_model(kModel);
    req.set_event_id(id);
    for (int j = 0; j < kContextDim; ++j) req.mutable_context()->add_dense(normal_(rng_));
    for (int a = 0; a < kArms; ++a) req.add_candidates()->set_arm_id(ArmId(a));
    return req;
  }
  // Between two attempts of a call: waits on the server (a Drain waits up to 1 s there while
  // the replica cannot reach its stream), never on a client-side timer.
  void WaitOnServer(ServerHarness& s) {
    v1::DrainRequest req;
    req.mutable_max_wait()->set_seconds(1);
    v1::DrainResponse resp;
    (void)s.stub().Drain(MakeContext().get(), req, &resp);
  }
  // One Choose, retried with the same event id while UNAVAILABLE; ALREADY_EXISTS after such a
  // retry means the first attempt was stored after all (outcome unknown, then known).
  absl::Status Choose(ServerHarness& s, const v1::ChooseRequest& req) {
    absl::Status last;
    for (int attempt = 0; attempt < kAttempts; ++attempt) {
      if (attempt > 0) WaitOnServer(s);
      v1::ChooseResponse resp;
      last = ToAbsl(s.stub().Choose(MakeContext().get(), req, &resp));
      if (last.ok()) return last;
      if (attempt > 0 && absl::IsAlreadyExists(last)) return absl::OkStatus();
      if (!absl::IsUnavailable(last)) return last;
    }
    return last;
  }
  absl::Status Reward(ServerHarness& s, const std::string& id, double reward) {
    absl::Status last;
    for (int attempt = 0; attempt < kAttempts; ++attempt) {
      if (attempt > 0) WaitOnServer(s);
      v1::RewardRequest req;
      req.set_event_id(id);
      req.set_reward(reward);
      v1::RewardResponse resp;
      last = ToAbsl(s.stub().Reward(MakeContext().get(), req, &resp));
      // A retry of a stored reward is answered "duplicate": still this reward, applied once.
      if (last.ok() && (!resp.duplicate() || attempt > 0)) return last;
      if (last.ok()) return absl::InternalError("first attempt answered duplicate: " + id);
      if (!absl::IsUnavailable(last)) return last;
    }
    return last;
  }

  // A reward the log rejects (an event id no decision has, or a decision whose window ran
  // out), with the model named: every replica's applier judges its record and counts it in
  // the model's unknown / late totals. Retried while UNAVAILABLE (the stream deduplicates the
  // retry: counted once). Returns the last status (NOT_FOUND / FAILED_PRECONDITION expected).
  absl::Status RejectedReward(ServerHarness& s, const std::string& id) {
    absl::Status last;
    for (int attempt = 0; attempt < kAttempts; ++attempt) {
      if (attempt > 0) WaitOnServer(s);
      v1::RewardRequest req;
      req.set_model(kModel);
      req.set_event_id(id);
      req.set_reward(0.5);
      v1::RewardResponse resp;
      last = ToAbsl(s.stub().Reward(MakeContext().get(), req, &resp));
      if (!absl::IsUnavailable(last)) return last;
    }
    return last;
  }

  // `n` decisions through random running replicas; a fraction rewarded through another one.
  void Traffic(const std::string& prefix, int n, bool rewarded) {
    std::vector<ServerHarness*> up;
    for (auto& r : replicas_) {
      if (r->running()) up.push_back(r.get());
    }
    ASSERT_FALSE(up.empty());
    std::uniform_int_distribution<size_t> pick(0, up.size() - 1);
    std::uniform_real_distribution<double> unit(0.0, 1.0);
    for (int i = 0; i < n; ++i) {
      const std::string id = absl::StrCat(prefix, "-", i);
      const size_t at = pick(rng_);
      ASSERT_THAT(Choose(*up[at], ChooseRequest(id)), IsOk()) << id;
      ++decisions_;
      if (!rewarded || unit(rng_) >= 0.8) continue;
      // Mostly through another replica than the decision's: it must have applied the
      // decision by the reward's position in the stream, whatever its own progress.
      const size_t by = unit(rng_) < 0.75 ? (at + 1) % up.size() : at;
      const double r = unit(rng_);
      ASSERT_THAT(Reward(*up[by], id, r), IsOk()) << id;
      ++rewards_;
    }
  }

  struct ReplicaState {
    v1::GetRegretResponse regret;
    std::vector<std::string> arms;                   // GetArm responses, serialised
    std::map<std::string, std::string> decisions;    // event id -> DecisionRecord bytes
  };
  ReplicaState StateOf(ServerHarness& s) {
    ReplicaState st;
    absl::StatusOr<v1::GetRegretResponse> regret = GetRegret(s, kModel);
    EXPECT_THAT(regret, IsOk());
    if (regret.ok()) st.regret = *regret;
    for (int a = 0; a < kArms; ++a) {
      absl::StatusOr<v1::GetArmResponse> arm = GetArm(s, kModel, ArmId(a));
      EXPECT_THAT(arm, IsOk());
      st.arms.push_back(arm.ok() ? arm->SerializeAsString() : "");
    }
    v1::ExportDecisionsRequest req;
    req.set_model(kModel);
    auto ctx = MakeContext();
    auto reader = s.stub().ExportDecisions(ctx.get(), req);
    v1::DecisionRecord rec;
    while (reader->Read(&rec)) st.decisions[rec.event_id()] = rec.SerializeAsString();
    EXPECT_THAT(ToAbsl(reader->Finish()), IsOk());
    return st;
  }
  // Every replica: the counters say each acknowledged decision and reward was applied exactly
  // once, and the states are identical to the first replica's: counters (rejection totals too),
  // regret estimate (point, interval, recent rate, series), posteriors and decision logs.
  void ExpectConverged(int64_t defaulted) {
    std::vector<ReplicaState> states;
    for (auto& r : replicas_) states.push_back(StateOf(*r));
    for (size_t i = 0; i < states.size(); ++i) {
      const v1::GetRegretResponse& g = states[i].regret;
      SCOPED_TRACE(absl::StrCat("replica ", i, ": ", integration::RegretCounters(g)));
      EXPECT_EQ(g.decisions(), decisions_);
      EXPECT_EQ(g.rewards_received(), rewards_);
      EXPECT_EQ(g.defaulted(), defaulted);
      EXPECT_EQ(g.pending(), decisions_ - rewards_ - defaulted);
      EXPECT_EQ(static_cast<int64_t>(states[i].decisions.size()), rewards_ + defaulted);
      EXPECT_EQ(g.unknown_rewards(), unknown_);
      EXPECT_EQ(g.late_rewards(), late_);
      if (i == 0) continue;
      EXPECT_EQ(g.mean_reward(), states[0].regret.mean_reward());
      EXPECT_EQ(g.duplicate_rewards(), states[0].regret.duplicate_rewards());
      EXPECT_EQ(g.unknown_rewards(), states[0].regret.unknown_rewards());
      EXPECT_EQ(g.late_rewards(), states[0].regret.late_rewards());
      EXPECT_EQ(g.late_learned(), states[0].regret.late_learned());
      EXPECT_EQ(g.cumulative_regret(), states[0].regret.cumulative_regret());
      EXPECT_EQ(g.cumulative_regret_lo(), states[0].regret.cumulative_regret_lo());
      EXPECT_EQ(g.cumulative_regret_hi(), states[0].regret.cumulative_regret_hi());
      EXPECT_EQ(g.recent_regret_rate(), states[0].regret.recent_regret_rate());
      EXPECT_EQ(g.recent_regret_rate_lo(), states[0].regret.recent_regret_rate_lo());
      EXPECT_EQ(g.recent_window(), states[0].regret.recent_window());
      ASSERT_EQ(g.series_size(), states[0].regret.series_size());
      for (int b = 0; b < g.series_size(); ++b) {
        EXPECT_EQ(g.series(b).SerializeAsString(), states[0].regret.series(b).SerializeAsString())
            << "regret series point " << b;
      }
      for (int a = 0; a < kArms; ++a) {
        EXPECT_EQ(states[i].arms[a], states[0].arms[a]) << "posterior of " << ArmId(a);
      }
      EXPECT_TRUE(states[i].decisions == states[0].decisions) << "decision logs differ";
    }
    if (HasFailure()) {
      for (auto& r : replicas_) ADD_FAILURE() << "replica log:\n" << r->LogTail(3000);
    }
  }

  static integration::ServingStatus NextStatus(integration::HealthWatch& watch) {
    absl::StatusOr<integration::ServingStatus> s = watch.Next();
    EXPECT_THAT(s, IsOk());
    return s.ok() ? *s : integration::ServingStatus::kUnknown;
  }
  // One Choose, not retried: what a load balancer's call would get.
  absl::Status ChooseOnce(ServerHarness& s, const std::string& id) {
    v1::ChooseResponse resp;
    return ToAbsl(s.stub().Choose(MakeContext().get(), ChooseRequest(id), &resp));
  }
  // The replica's own report of its catch-up (Replica: "caught up with stream ...").
  static std::string CatchUpLine(const ServerHarness& s) {
    const std::string log = s.LogTail(100000);
    const size_t at = log.rfind("caught up with stream");
    return at == std::string::npos ? "" : log.substr(at, log.find('\n', at) - at);
  }

  // The stream's last sequence: the highest any running node reports (its leader's).
  uint64_t StreamLastSequence() {
    uint64_t last = 0;
    for (int n = 0; n < cluster_->size(); ++n) {
      if (!cluster_->running(n)) continue;
      absl::StatusOr<integration::JetStreamView> v = cluster_->Inspect(n, kStream);
      EXPECT_THAT(v, IsOk());
      if (v.ok()) last = std::max(last, v->stream_last_seq);
    }
    return last;
  }
  // Writes a ServerConfig text file (for --config; flags override it).
  static std::string WriteConfig(const std::filesystem::path& path, const std::string& text) {
    std::ofstream(path) << text;
    return "--config=" + path.string();
  }

  // A new directory under /tmp, removed with the fixture (after its replicas stopped).
  std::filesystem::path TempDir(const std::string& prefix) {
    std::string tmpl = "/tmp/" + prefix + "-XXXXXX";
    if (mkdtemp(tmpl.data()) == nullptr) return {};
    temp_dirs_.paths.emplace_back(tmpl);
    return temp_dirs_.paths.back();
  }
  // A checkpoint of `source` at `dir` (inside its --checkpoint_root).
  static absl::Status Checkpoint(ServerHarness& source, const std::filesystem::path& dir) {
    v1::CreateCheckpointRequest req;
    req.set_directory(dir.string());
    v1::CreateCheckpointResponse ck;
    return ToAbsl(source.stub().CreateCheckpoint(MakeContext().get(), req, &ck));
  }
  // A replica started on `copy`, a copy of `checkpoint` (a server must not open the checkpoint
  // itself: it is another server's), with `extra` flags.
  ServerHarness* AddSeededReplica(const std::filesystem::path& checkpoint,
                                  const std::filesystem::path& copy,
                                  std::vector<std::string> extra = {}) {
    std::filesystem::copy(checkpoint, copy, std::filesystem::copy_options::recursive);
    extra.push_back("--data_dir=" + copy.string());
    return AddReplica(extra);
  }

  struct TempDirs {
    std::vector<std::filesystem::path> paths;
    ~TempDirs() {
      for (const auto& p : paths) {
        std::error_code ec;
        std::filesystem::remove_all(p, ec);
      }
    }
  } temp_dirs_;  // declared before replicas_: destroyed after them
  std::unique_ptr<NatsCluster> cluster_;
  std::vector<std::unique_ptr<ServerHarness>> replicas_;
  std::mt19937_64 rng_{20261216};
  std::normal_distribution<double> normal_{0.0, 1.0};
  int64_t decisions_ = 0;
  int64_t rewards_ = 0;
  int64_t unknown_ = 0;  // rejected rewards (RejectedReward), per model on every replica
  int64_t late_ = 0;
};

TEST_F(ReplicatedTest, ReplicasApplyEveryEventOnceAndStayIdenticalAcrossCrashes) {
  for (int i = 0; i < 3; ++i) ASSERT_NE(AddReplica(), nullptr);
  ASSERT_THAT(CreateModel(*replicas_[0]), IsOk());
  CatchUpAll();  // every replica knows the model before serving it
  Traffic("a", 120, /*rewarded=*/true);

  // A replica crashes right after judging rejected rewards (its answer waited for its own
  // applier): their counts must survive, as every other effect of the records it applied.
  // (They were stored by the learner's next batch only, so the SIGKILL lost them.)
  for (int i = 0; i < 5; ++i) {
    ASSERT_THAT(RejectedReward(*replicas_[1], absl::StrCat("nobody-", i)),
                StatusIs(absl::StatusCode::kNotFound, testing::_));
    ++unknown_;
  }
  // ... the others go on; it comes back from its own cursor.
  ASSERT_THAT(replicas_[1]->Kill(), IsOk());
  Traffic("b", 60, true);
  ASSERT_THAT(replicas_[1]->Restart(), IsOk());
  Traffic("c", 60, true);

  // A NATS node crashes (maybe the stream leader: calls retry through the election).
  ASSERT_THAT(cluster_->Kill(0), IsOk());
  ASSERT_THAT(cluster_->WaitForStreamCurrent(kStream, 0), IsOk());  // a leader on the survivors
  Traffic("d", 60, true);
  ASSERT_THAT(cluster_->Restart(0), IsOk());
  Traffic("e", 30, true);

  // Decisions meant to expire, with a short window, never rewarded.
  ASSERT_THAT(ShortenWindow(*replicas_[2]), IsOk());
  CatchUpAll();
  const int64_t before = decisions_;
  Traffic("x", 30, /*rewarded=*/false);
  const int64_t expiring = decisions_ - before;
  // Wait for the log clock (ticks) to pass their deadlines on every replica.
  for (auto& r : replicas_) {
    absl::StatusOr<v1::GetRegretResponse> g = integration::WaitForRegret(
        *r, kModel, "short-window decisions defaulted",
        [&](const v1::GetRegretResponse& g) { return g.defaulted() == expiring; });
    ASSERT_THAT(g, IsOk()) << r->LogTail();
  }
  // Rewards for them now are late, judged at their position alike everywhere.
  for (int i = 0; i < 3; ++i) {
    ASSERT_THAT(RejectedReward(*replicas_[i], absl::StrCat("x-", i)),
                StatusIs(absl::StatusCode::kFailedPrecondition, testing::_));
    ++late_;
  }
  CatchUpAll();
  // The running processes compare as they are (GetRegret re-scores once the learner committed
  // anything for the model since its last estimate), and again after a clean restart of every
  // replica: restored from their stores, the estimates still agree.
  ExpectConverged(expiring);
  for (auto& r : replicas_) {
    ASSERT_THAT(r->Stop(), IsOk());
    ASSERT_THAT(r->Restart(), IsOk());
  }
  CatchUpAll();
  ExpectConverged(expiring);
}

TEST_F(ReplicatedTest, WithoutQuorumCallsAreUnavailableAndNothingIsApplied) {
  for (int i = 0; i < 2; ++i) ASSERT_NE(AddReplica(), nullptr);
  ASSERT_THAT(CreateModel(*replicas_[0]), IsOk());
  CatchUpAll();
  Traffic("ok", 20, /*rewarded=*/false);
  CatchUpAll();
  const v1::ChooseRequest lost = ChooseRequest("lost-0");
  absl::StatusOr<v1::GetRegretResponse> before = GetRegret(*replicas_[0], kModel);
  ASSERT_THAT(before, IsOk());

  ASSERT_THAT(cluster_->Kill(1), IsOk());
  ASSERT_THAT(cluster_->Kill(2), IsOk());
  ASSERT_THAT(cluster_->WaitForNoStreamLeader(0, kStream), IsOk());
  for (auto& r : replicas_) {
    v1::ChooseResponse resp;
    EXPECT_TRUE(absl::IsUnavailable(ToAbsl(r->stub().Choose(MakeContext().get(), lost, &resp))));
    v1::RewardRequest reward;
    reward.set_event_id("ok-0");
    reward.set_reward(1.0);
    v1::RewardResponse rresp;
    EXPECT_TRUE(absl::IsUnavailable(ToAbsl(r->stub().Reward(MakeContext().get(), reward, &rresp))));
  }

  ASSERT_THAT(cluster_->Restart(1, /*wait_for_meta_leader=*/false), IsOk());
  ASSERT_THAT(cluster_->Restart(2), IsOk());
  ASSERT_THAT(cluster_->WaitForMetaLeader(), IsOk());
  ASSERT_THAT(cluster_->WaitForStreamCurrent(kStream, 0), IsOk());
  CatchUpAll();
  // Nothing of the refused calls was applied anywhere.
  for (auto& r : replicas_) {
    absl::StatusOr<v1::GetRegretResponse> g = GetRegret(*r, kModel);
    ASSERT_THAT(g, IsOk());
    EXPECT_EQ(g->decisions(), before->decisions());
    EXPECT_EQ(g->rewards_received(), 0);
  }
  // The same calls again, through the other replica: applied once.
  ASSERT_THAT(Choose(*replicas_[1], lost), IsOk());
  ++decisions_;
  ASSERT_THAT(Reward(*replicas_[1], "ok-0", 1.0), IsOk());
  ++rewards_;
  CatchUpAll();
  ExpectConverged(/*defaulted=*/0);

  // Health follows the connection to the log: NOT_SERVING while no NATS node is reachable.
  integration::HealthWatch watch(replicas_[0]->channel());
  auto next = [&watch]() -> integration::ServingStatus {
    absl::StatusOr<integration::ServingStatus> s = watch.Next();
    EXPECT_THAT(s, IsOk());
    return s.ok() ? *s : integration::ServingStatus::kUnknown;
  };
  ASSERT_EQ(next(), integration::ServingStatus::kServing);
  for (int n = 0; n < 3; ++n) ASSERT_THAT(cluster_->Kill(n), IsOk());
  ASSERT_EQ(next(), integration::ServingStatus::kNotServing);
  ASSERT_THAT(cluster_->Restart(0, /*wait_for_meta_leader=*/false), IsOk());
  ASSERT_THAT(cluster_->Restart(1, /*wait_for_meta_leader=*/false), IsOk());
  ASSERT_THAT(cluster_->Restart(2), IsOk());
  ASSERT_EQ(next(), integration::ServingStatus::kServing);
}

TEST_F(ReplicatedTest, AnEmptyReplicaJoiningLaterConverges) {
  for (int i = 0; i < 2; ++i) ASSERT_NE(AddReplica(), nullptr);
  ASSERT_THAT(CreateModel(*replicas_[1]), IsOk());
  CatchUpAll();
  Traffic("early", 80, /*rewarded=*/true);
  ASSERT_NE(AddReplica(), nullptr);  // reads the stream from sequence 1
  // It answers UNAVAILABLE until caught up (AReplicaBehindABacklogServesOnlyOnceCaughtUp);
  // traffic waits for that.
  ASSERT_THAT(CatchUp(*replicas_.back()), IsOk());
  Traffic("late", 40, /*rewarded=*/true);
  CatchUpAll();
  ExpectConverged(/*defaulted=*/0);
}

// A replica started on a copy of another replica's checkpoint (deploy/README.md, "Replicated":
// how a new or long-dead replica catches up) resumes the stream after the checkpoint's
// replica_stream_cursor and converges: every event once, identical posteriors.
TEST_F(ReplicatedTest, AReplicaSeededFromAnotherReplicasCheckpointConverges) {
  const std::filesystem::path root = TempDir("replicated-checkpoints");
  ASSERT_FALSE(root.empty());
  ASSERT_NE(AddReplica({"--checkpoint_root=" + (root / "ck").string()}), nullptr);
  ASSERT_NE(AddReplica(), nullptr);
  ASSERT_THAT(CreateModel(*replicas_[0]), IsOk());
  CatchUpAll();
  Traffic("before", 60, /*rewarded=*/true);

  ASSERT_THAT(Checkpoint(*replicas_[0], root / "ck" / "1"), IsOk());
  Traffic("after", 40, /*rewarded=*/true);  // in the stream only, not in the checkpoint

  // The copy is the new replica's data directory.
  ASSERT_NE(AddSeededReplica(root / "ck" / "1", root / "seeded"), nullptr);
  ASSERT_THAT(CatchUp(*replicas_.back()), IsOk());  // as in AnEmptyReplicaJoiningLaterConverges
  Traffic("joined", 30, /*rewarded=*/true);
  CatchUpAll();
  ExpectConverged(/*defaulted=*/0);
}

// A replica started behind a backlog is NOT_SERVING until it has applied the stream's last
// sequence as of its start; then SERVING. Its start state is computed before its applier runs
// and reported in its log (the health it starts with may already be SERVING by the time a client
// asks: catching up ~2,000 records takes ~0.3 s here); the order is what the server reports.
// Its RPCs are refused meanwhile by the same check the out-of-range test below pins.
TEST_F(ReplicatedTest, AReplicaBehindABacklogServesOnlyOnceCaughtUp) {
  for (int i = 0; i < 2; ++i) ASSERT_NE(AddReplica(), nullptr);
  ASSERT_THAT(CreateModel(*replicas_[0]), IsOk());
  CatchUpAll();
  Traffic("backlog", 1000, /*rewarded=*/true);

  ServerHarness* late = AddReplica({}, /*behind=*/true);
  ASSERT_NE(late, nullptr);
  EXPECT_THAT(late->LogTail(100000),
              testing::HasSubstr("behind the stream at start: applied 0 of"));
  ASSERT_THAT(CatchUp(*late), IsOk());  // Drain: caught up with what the stream held
  // SERVING now, or as soon as the health watcher saw it (one change later).
  integration::HealthWatch watch(late->channel());
  integration::ServingStatus status = NextStatus(watch);
  if (status == integration::ServingStatus::kNotServing) status = NextStatus(watch);
  EXPECT_EQ(status, integration::ServingStatus::kServing);
  const std::string figures = CatchUpLine(*late);
  EXPECT_THAT(figures, testing::HasSubstr("(the stream's last at start: "));
  std::printf("joining replica: %s\n", figures.c_str());

  // A restarted replica is behind what the others served meanwhile: the same.
  ASSERT_THAT(replicas_[1]->Stop(), IsOk());
  Traffic("while-down", 300, true);
  ASSERT_THAT(replicas_[1]->Restart(), IsOk());  // waits for SERVING: caught up
  const std::string restarted = CatchUpLine(*replicas_[1]);
  EXPECT_THAT(restarted, testing::HasSubstr("(the stream's last at start: "));
  std::printf("restarted replica: %s\n", restarted.c_str());
  Traffic("after", 30, true);
  CatchUpAll();
  ExpectConverged(/*defaulted=*/0);
}

// Retention (replicated_log.stream_max_messages) removed the position of a stopped replica: it
// starts, refuses to serve (NOT_SERVING, UNAVAILABLE naming the oldest sequence held and the
// fix), and stays so; started on a copy of another replica's checkpoint it catches up from the
// checkpoint's cursor and converges: posteriors, counters, regret.
TEST_F(ReplicatedTest, AReplicaBehindRetentionServesOnlyOnceSeededFromACheckpoint) {
  const std::filesystem::path root = TempDir("replicated-retention");
  ASSERT_FALSE(root.empty());
  // Every replica must ask for the same stream (a different limit is FAILED_PRECONDITION).
  const std::string retention = "--stream_max_messages=300";
  ASSERT_NE(AddReplica({retention, "--checkpoint_root=" + (root / "ck").string()}), nullptr);
  ASSERT_NE(AddReplica({retention}, /*behind=*/true), nullptr);
  ASSERT_THAT(CreateModel(*replicas_[0]), IsOk());
  CatchUpAll();
  Traffic("before", 30, /*rewarded=*/true);
  CatchUpAll();

  // Stopped while more than the retention is appended: the stream loses its position.
  ASSERT_THAT(replicas_[1]->Stop(), IsOk());
  Traffic("while-down", 250, /*rewarded=*/true);  // ~450 records: the front moves past it
  ASSERT_THAT(replicas_[1]->Restart(), IsOk());
  ServerHarness& behind = *replicas_[1];
  integration::HealthWatch watch(behind.channel());
  EXPECT_EQ(NextStatus(watch), integration::ServingStatus::kNotServing);
  // Until its applier found the position gone it says "catching up"; then, for good, why not.
  absl::Status refused;
  for (int attempt = 0; attempt < kAttempts; ++attempt) {
    refused = ChooseOnce(behind, absl::StrCat("refused-", attempt));
    if (absl::StrContains(refused.message(), "out of range")) break;
    WaitOnServer(behind);
  }
  EXPECT_THAT(refused, StatusIs(absl::StatusCode::kUnavailable,
                                testing::AllOf(testing::HasSubstr("oldest held"),
                                               testing::HasSubstr("restore this replica from a "
                                                                  "checkpoint"))));
  EXPECT_THAT(behind.LogTail(100000), testing::HasSubstr("OUT_OF_RANGE"));
  // Every serving RPC, not only Choose.
  {
    v1::RewardRequest reward;
    reward.set_event_id("before-0");
    reward.set_reward(1.0);
    v1::RewardResponse resp;
    EXPECT_THAT(ToAbsl(behind.stub().Reward(MakeContext().get(), reward, &resp)),
                StatusIs(absl::StatusCode::kUnavailable, testing::HasSubstr("out of range")));
    EXPECT_THAT(ShortenWindow(behind),
                StatusIs(absl::StatusCode::kUnavailable, testing::HasSubstr("out of range")));
  }
  v1::DrainRequest drain;
  v1::DrainResponse drained;
  ASSERT_THAT(ToAbsl(behind.stub().Drain(MakeContext().get(), drain, &drained)), IsOk());
  EXPECT_FALSE(drained.caught_up());

  // The fix: a copy of the other replica's checkpoint as its data directory.
  ASSERT_THAT(behind.Stop(), IsOk());
  replicas_.erase(replicas_.begin() + 1);
  ASSERT_THAT(Checkpoint(*replicas_[0], root / "ck" / "1"), IsOk());
  Traffic("after-checkpoint", 20, /*rewarded=*/true);  // in the stream only
  ServerHarness* seeded = AddSeededReplica(root / "ck" / "1", root / "seeded", {retention});
  ASSERT_NE(seeded, nullptr);
  ASSERT_THAT(CatchUp(*seeded), IsOk());
  std::printf("seeded replica: %s\n", CatchUpLine(*seeded).c_str());  // the README's figures
  integration::HealthWatch seeded_watch(seeded->channel());
  EXPECT_EQ(NextStatus(seeded_watch), integration::ServingStatus::kServing);
  Traffic("seeded", 20, /*rewarded=*/true);
  CatchUpAll();
  ExpectConverged(/*defaulted=*/0);
}

// max_learner_lag on a replica (server/replicated/README.md, "Learner lag on a replica"). A
// replica held at its own position (replicated_log.hold_at_sequence: its applier applies
// nothing after it) serves, but once the stream records it knows of and has not applied (here:
// another replica's decisions, learnt from its own publish's acknowledgement) reach
// max_learner_lag, it refuses Choose, Reward and Activate with RESOURCE_EXHAUSTED naming the
// field, and publishes nothing (the stream's last sequence stays; the refused event ids are new
// to the stream later). The other replica is not affected. Restarted without the hold, it
// catches up, serves the same calls (applied once) and converges.
TEST_F(ReplicatedTest, AReplicaWhoseLearnerLagsRefusesPublishesUntilCaughtUp) {
  const std::filesystem::path dir = TempDir("replicated-lag");
  ASSERT_FALSE(dir.empty());
  // No periodic ticks (one per ~24 days): between the test's calls nothing else is published,
  // so what the held replica knows of the stream is exact. (Windows do not expire here.)
  const std::string ticks = "tick_interval_ms: 2000000000";
  const std::string b_config =
      WriteConfig(dir / "b.textproto", absl::StrCat("replicated_log { ", ticks, " }\n"));
  constexpr int kMaxLag = 4;
  const std::string lag = absl::StrCat("max_learner_lag: ", kMaxLag, "\n");
  const std::string a_config = WriteConfig(
      dir / "a.textproto", absl::StrCat(lag, "replicated_log { ", ticks, " }\n"));
  ASSERT_NE(AddReplica({b_config}), nullptr);
  ASSERT_NE(AddReplica({a_config}), nullptr);
  ServerHarness& b = *replicas_[0];
  ServerHarness& a = *replicas_[1];
  ASSERT_THAT(CreateModel(b), IsOk());
  CatchUpAll();
  Traffic("before", 10, /*rewarded=*/true);
  CatchUpAll();  // a's Drain last: its barrier is the stream's last record, and a applied it
  const uint64_t hold = StreamLastSequence();

  // Restarted held at its own position: serving at once, with nothing to apply or learn (the
  // local tail is learned at start).
  ASSERT_THAT(a.Stop(), IsOk());
  WriteConfig(dir / "a.textproto",
              absl::StrCat(lag, "replicated_log { ", ticks, " hold_at_sequence: ", hold, " }\n"));
  ASSERT_THAT(a.Restart(), IsOk());  // waits for SERVING
  ASSERT_THAT(a.LogTail(100000), testing::HasSubstr("holding at stream sequence"));

  // b goes on; a applies none of it and does not know of it yet.
  for (int i = 0; i < 5; ++i) {
    ASSERT_THAT(Choose(b, ChooseRequest(absl::StrCat("by-b-", i))), IsOk());
    ++decisions_;
  }
  // a's lag is 0 (1 if its restart's tick was stored: the duplicate window had passed), below
  // the bound: published. Its acknowledgement tells a the stream is 6 or more records ahead.
  ASSERT_THAT(ChooseOnce(a, "held-0"), IsOk());
  ++decisions_;
  const uint64_t last = StreamLastSequence();
  ASSERT_GE(last, hold + 6);
  // Every call that would add learner work, refused before publishing, naming the field and
  // the lag: everything after the hold is known to a, its learner has nothing left.
  const auto refused = StatusIs(
      absl::StatusCode::kResourceExhausted,
      testing::AllOf(testing::HasSubstr(absl::StrCat("max_learner_lag (", kMaxLag, ")")),
                     testing::HasSubstr(absl::StrCat(last - hold, " events behind")),
                     testing::HasSubstr("0 local events not learned")));
  EXPECT_THAT(ChooseOnce(a, "held-1"), refused);
  {
    v1::RewardRequest req;
    req.set_event_id("held-0");
    req.set_reward(1.0);
    v1::RewardResponse resp;
    EXPECT_THAT(ToAbsl(a.stub().Reward(MakeContext().get(), req, &resp)), refused);
    req.set_event_id("by-b-0");  // a decision a never applied: the same
    EXPECT_THAT(ToAbsl(a.stub().Reward(MakeContext().get(), req, &resp)), refused);
    v1::ActivateRequest act;
    act.set_event_id("held-0");
    v1::ActivateResponse aresp;
    EXPECT_THAT(ToAbsl(a.stub().Activate(MakeContext().get(), act, &aresp)), refused);
  }
  EXPECT_EQ(StreamLastSequence(), last) << "a refused call published something";
  // Reads still answer from a's state; b is not behind and serves.
  ASSERT_THAT(GetRegret(a, kModel), IsOk());
  ASSERT_THAT(Reward(b, "by-b-0", 0.5), IsOk());
  ++rewards_;

  // Without the hold, a catches up (UNAVAILABLE "catching up" until then, as any replica behind)
  // and serves again; the refused calls were never published: their ids are new to the stream
  // (a published decision would be ALREADY_EXISTS, a published reward "duplicate").
  ASSERT_THAT(a.Stop(), IsOk());
  WriteConfig(dir / "a.textproto", absl::StrCat(lag, "replicated_log { ", ticks, " }\n"));
  ASSERT_THAT(a.Restart(), IsOk());
  ASSERT_THAT(CatchUp(a), IsOk());
  ASSERT_THAT(ChooseOnce(a, "held-1"), IsOk());
  ++decisions_;
  ASSERT_THAT(Reward(a, "held-0", 1.0), IsOk());
  ++rewards_;
  CatchUpAll();
  ExpectConverged(/*defaulted=*/0);
}

}  // namespace
