// CreateCheckpoint against the real server: a checkpoint taken while decisions and rewards flow
// is a data directory a second server starts on, holding exactly the first events of the log
// (every one acknowledged before the call, none started after it answered) with the posteriors
// of the checkpoint's learner cursor; the second server then keeps working, and fed the same
// tail as the first ends identical to it. Also: the directory rules (only strictly inside
// checkpoint_root, never through a link out of it, never over something) and the admin role.
//
// Reference model: a third server fed the same operations in the same order. One client thread
// sends them one at a time, so the log order is the operation order (an event's sequence number
// is its operation's index: nothing else is logged, windows are far longer than any run), and
// every decision has a single candidate chosen by the test, so which arm an event updates does
// not depend on learner timing. The same updates in the same order on the same build give the
// same doubles: the stored posteriors (S, b, counts; read from a checkpoint of each server with
// the store itself) are compared bit for bit. GetArm's theta, mean and sd are derived: a server
// serves them from its arm cache (rank-one updates of A^-1) or from a fresh factorisation after
// a read from the store, which round differently (a few ulps on these 4x4 systems with A >= I),
// so those are compared to 1e-9 relative, which still catches one event lost or applied twice
// (it moves theta by ~1e-3 relative).
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <condition_variable>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "bandit/random.h"
#include "storage/store.h"
#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace fs = std::filesystem;
namespace v1 = ::bandit::v1;
using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr int kArms = 4;
constexpr int kContextDim = 3;
constexpr int kDecisions = 400;
constexpr int kRewardLag = 3;  // decision i's reward (if any) is sent after decision i + 3
constexpr int kCheckpointAfterOps = 250;
constexpr const char* kModel = "ckpt";

class TempDir {
 public:
  TempDir() {
    char tmpl[] = "/tmp/checkpoint_it-XXXXXX";
    path_ = mkdtemp(tmpl) != nullptr ? tmpl : "";
  }
  ~TempDir() {
    std::error_code ec;
    if (!path_.empty()) fs::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }
  std::string File(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

struct Op {
  bool reward = false;  // else a decision
  int decision = 0;     // index of the decision (made, or rewarded)
};

struct Decision {
  std::string id;
  int arm = 0;
  std::vector<double> context;
  bool rewarded = false;
  double reward = 0.0;
};

struct Workload {
  std::vector<Decision> decisions;
  std::vector<Op> ops;
};

Workload MakeWorkload() {
  bandit::Rng rng(20261216);
  Workload w;
  for (int i = 0; i < kDecisions; ++i) {
    Decision d;
    d.id = "ck-" + std::to_string(i);
    d.arm = i % kArms;
    for (int j = 0; j < kContextDim; ++j) d.context.push_back(rng.Normal());
    d.rewarded = rng.Uniform() < 0.7;
    d.reward = rng.Uniform();
    w.decisions.push_back(d);
  }
  for (int i = 0; i < kDecisions + kRewardLag; ++i) {
    if (i < kDecisions) w.ops.push_back({false, i});
    if (const int r = i - kRewardLag; r >= 0 && w.decisions[r].rewarded) w.ops.push_back({true, r});
  }
  return w;
}

std::string ArmId(int a) { return "arm-" + std::to_string(a); }

std::unique_ptr<grpc::ClientContext> Context(const std::string& token = "") {
  auto ctx = MakeContext();
  if (!token.empty()) ctx->AddMetadata("authorization", "Bearer " + token);
  return ctx;
}

absl::Status CreateModel(ServerHarness& s, const std::string& token = "") {
  v1::CreateModelRequest req;
  v1::ModelSpec& spec = *req.mutable_spec();
  spec.set_name(kModel);
  spec.set_policy(v1::LINUCB);
  spec.set_context_dim(kContextDim);
  spec.mutable_reward_window()->set_seconds(3600);  // no run outlasts it: nothing expires
  spec.set_default_reward(0.25);
  spec.set_imputation(v1::IMPUTE_DEFAULT_REWARD);
  spec.set_seed(7);
  v1::Model resp;
  return ToAbsl(s.stub().CreateModel(Context(token).get(), req, &resp));
}

absl::Status Apply(ServerHarness& s, const Workload& w, const Op& op) {
  const Decision& d = w.decisions[op.decision];
  if (op.reward) {
    v1::RewardRequest req;
    req.set_event_id(d.id);
    req.set_reward(d.reward);
    v1::RewardResponse resp;
    absl::Status st = ToAbsl(s.stub().Reward(MakeContext().get(), req, &resp));
    if (st.ok() && resp.duplicate()) return absl::InternalError("duplicate reward for " + d.id);
    return st;
  }
  v1::ChooseRequest req;
  req.set_model(kModel);
  req.set_event_id(d.id);
  for (double v : d.context) req.mutable_context()->add_dense(v);
  req.add_candidates()->set_arm_id(ArmId(d.arm));
  v1::ChooseResponse resp;
  return ToAbsl(s.stub().Choose(MakeContext().get(), req, &resp));
}

void RunOps(ServerHarness& s, const Workload& w, size_t begin, size_t end) {
  for (size_t i = begin; i < end; ++i) ASSERT_THAT(Apply(s, w, w.ops[i]), IsOk()) << "op " << i;
}

// Waits until the server's learner has applied everything logged.
void DrainAll(ServerHarness& s) {
  for (int poll = 0; poll < 1000; ++poll) {
    v1::DrainRequest req;
    req.mutable_max_wait()->set_seconds(1);
    v1::DrainResponse resp;
    ASSERT_THAT(ToAbsl(s.stub().Drain(MakeContext().get(), req, &resp)), IsOk());
    if (resp.caught_up() && resp.applied() == resp.logged()) return;
  }
  FAIL() << "learner never caught up";
}

std::vector<v1::GetArmResponse> Arms(ServerHarness& s) {
  std::vector<v1::GetArmResponse> arms(kArms);
  for (int a = 0; a < kArms; ++a) {
    v1::GetArmRequest req;
    req.set_model(kModel);
    req.set_arm_id(ArmId(a));
    for (int j = 0; j < kContextDim; ++j) req.mutable_context()->add_dense(0.5 - j);
    EXPECT_THAT(ToAbsl(s.stub().GetArm(MakeContext().get(), req, &arms[a])), IsOk());
  }
  return arms;
}

constexpr double kDerivedRelTol = 1e-9;

void ExpectNear(double got, double want, const char* what) {
  EXPECT_LE(std::abs(got - want), kDerivedRelTol * std::max(1.0, std::abs(want)))
      << what << ": " << got << " vs " << want;
}

void ExpectSameArms(const std::vector<v1::GetArmResponse>& got,
                    const std::vector<v1::GetArmResponse>& want, const std::string& where) {
  ASSERT_EQ(got.size(), want.size());
  for (size_t a = 0; a < got.size(); ++a) {
    SCOPED_TRACE(where + ", " + want[a].arm_id());
    EXPECT_EQ(got[a].update_count(), want[a].update_count());
    EXPECT_EQ(got[a].weight_sum(), want[a].weight_sum());
    EXPECT_EQ(got[a].reward_sum(), want[a].reward_sum());
    ExpectNear(got[a].mean(), want[a].mean(), "mean");
    ExpectNear(got[a].sd(), want[a].sd(), "sd");
    ASSERT_EQ(got[a].theta_size(), want[a].theta_size());
    for (int j = 0; j < got[a].theta_size(); ++j) ExpectNear(got[a].theta(j), want[a].theta(j), "theta");
  }
}

// What a data directory (a checkpoint) holds: the learner cursor, the end of its event log, and
// the stored posterior of every arm. Opens it with the store (which writes to it).
struct Stored {
  uint64_t cursor = 0;
  uint64_t logged = 0;  // events in the log: applied ones are trimmed, so max(cursor, end)
  std::vector<bandit::Posterior> arms;
};

absl::StatusOr<Stored> ReadStored(const std::string& dir) {
  storage::StoreOptions so;
  so.path = dir;
  so.verify_checksums_in_background = false;
  absl::StatusOr<std::unique_ptr<storage::Store>> store = storage::Store::Open(so);
  if (!store.ok()) return store.status();
  Stored out;
  absl::StatusOr<uint64_t> c = (*store)->GetLearnerCursor();
  absl::StatusOr<uint64_t> end = (*store)->EndOfEvents();
  if (!c.ok()) return c.status();
  if (!end.ok()) return end.status();
  out.cursor = *c;
  out.logged = std::max(*c, *end);
  auto model = (*store)->GetModel(kModel);
  if (!model.ok()) return model.status();
  if (!model->has_value()) return absl::NotFoundError("no model in " + dir);
  for (int arm = 0; arm < kArms; ++arm) {
    auto p = (*store)->GetArm((*model)->model_id(), ArmId(arm));
    if (!p.ok()) return p.status();
    if (!p->has_value()) return absl::NotFoundError(ArmId(arm) + " never learned in " + dir);
    out.arms.push_back(**p);
  }
  return out;
}

// Bit for bit: the stored state (as_of_time aside: it is the latest decision time, which is
// each server's own clock; forgetting is off, so it enters nothing else).
void ExpectSameStored(const Stored& got, const Stored& want, const std::string& where) {
  ASSERT_EQ(got.arms.size(), want.arms.size());
  for (size_t a = 0; a < got.arms.size(); ++a) {
    SCOPED_TRACE(where + ", stored " + ArmId(static_cast<int>(a)));
    EXPECT_EQ(got.arms[a].update_count(), want.arms[a].update_count());
    EXPECT_EQ(got.arms[a].weight_sum(), want.arms[a].weight_sum());
    EXPECT_EQ(got.arms[a].reward_sum(), want.arms[a].reward_sum());
    EXPECT_TRUE(got.arms[a].stats_xx() == want.arms[a].stats_xx());
    EXPECT_TRUE(got.arms[a].stats_xr() == want.arms[a].stats_xr());
  }
}

absl::StatusOr<v1::CreateCheckpointResponse> Checkpoint(ServerHarness& s, const std::string& dir,
                                                         const std::string& token = "") {
  v1::CreateCheckpointRequest req;
  req.set_directory(dir);
  v1::CreateCheckpointResponse resp;
  absl::Status st = ToAbsl(s.stub().CreateCheckpoint(Context(token).get(), req, &resp));
  if (!st.ok()) return st;
  return resp;
}

absl::StatusOr<std::unique_ptr<ServerHarness>> StartOn(const std::string& data_dir,
                                                        std::vector<std::string> flags = {}) {
  ServerOptions options;
  options.extra_flags = std::move(flags);
  // The harness passes its own (empty) data directory first; the last --data_dir wins.
  if (!data_dir.empty()) options.extra_flags.push_back("--data_dir=" + data_dir);
  return ServerHarness::Start(options);
}

TEST(CheckpointTest, TakenUnderTrafficRestoresTheLogPrefixAndItsCursorAndKeepsWorking) {
  if (DefaultServerPath().empty()) GTEST_SKIP() << "no bandit-server in this build";
  TempDir tmp;
  ASSERT_FALSE(tmp.path().empty());
  const std::string root = tmp.File("checkpoints");
  auto a = StartOn("", {"--checkpoint_root=" + root});
  ASSERT_THAT(a, IsOk());
  ServerHarness& source = **a;
  ASSERT_THAT(CreateModel(source), IsOk());
  const Workload w = MakeWorkload();
  const size_t n_ops = w.ops.size();

  // One client thread sends the operations in order; the checkpoint is taken from this thread
  // once kCheckpointAfterOps are acknowledged, while the rest keep coming.
  std::mutex mu;
  std::condition_variable cv;
  size_t started = 0, acked = 0;
  std::thread traffic([&] {
    for (size_t i = 0; i < n_ops; ++i) {
      {
        std::lock_guard<std::mutex> lock(mu);
        started = i + 1;
      }
      const absl::Status st = Apply(source, w, w.ops[i]);
      EXPECT_THAT(st, IsOk()) << "op " << i;
      std::lock_guard<std::mutex> lock(mu);
      acked = i + 1;
      cv.notify_all();
    }
  });
  size_t acked_before = 0, started_after = 0;
  {
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [&] { return acked >= kCheckpointAfterOps; });
    acked_before = acked;
  }
  const std::string dir = root + "/under-traffic";
  absl::StatusOr<v1::CreateCheckpointResponse> ck = Checkpoint(source, dir);
  {
    std::lock_guard<std::mutex> lock(mu);
    started_after = started;
  }
  traffic.join();
  ASSERT_THAT(ck, IsOk());
  EXPECT_EQ(ck->directory(), dir);
  EXPECT_GT(ck->size_bytes(), 0);
  EXPECT_GT(ck->files(), 0);
  EXPECT_LE(ck->learner_cursor(), started_after);
  int64_t bytes = 0;
  for (const auto& f : fs::directory_iterator(dir)) {
    if (f.is_regular_file()) bytes += static_cast<int64_t>(f.file_size());
  }
  EXPECT_EQ(ck->size_bytes(), bytes);

  // What the checkpoint holds, read with the store itself from a copy: its cursor, the events
  // logged but not applied yet, the posteriors.
  const std::string store_copy = tmp.File("store-copy"), server_copy = tmp.File("server-copy");
  fs::copy(dir, store_copy, fs::copy_options::recursive);
  fs::copy(dir, server_copy, fs::copy_options::recursive);
  absl::StatusOr<Stored> at_checkpoint = ReadStored(store_copy);
  ASSERT_THAT(at_checkpoint, IsOk());
  const uint64_t cursor = at_checkpoint->cursor, logged = at_checkpoint->logged;
  EXPECT_EQ(cursor, ck->learner_cursor());
  // Every operation acknowledged before the call is in it; none started after it answered.
  EXPECT_GE(logged, acked_before);
  EXPECT_LE(logged, started_after);
  EXPECT_LE(cursor, logged);
  std::cout << "checkpoint: cursor " << cursor << ", events " << logged << " (acknowledged before "
            << acked_before << ", started by the answer " << started_after << "), "
            << ck->size_bytes() << " bytes in " << ck->files() << " files, learner held "
            << ck->duration().seconds() * 1e3 + ck->duration().nanos() / 1e6 << " ms\n";

  // The reference server, fed the first `cursor` operations: the checkpoint's posteriors, bit
  // for bit (read from a checkpoint of the idle reference).
  const std::string ref_root = tmp.File("reference-checkpoints");
  auto r = StartOn("", {"--checkpoint_root=" + ref_root});
  ASSERT_THAT(r, IsOk());
  ServerHarness& reference = **r;
  ASSERT_THAT(CreateModel(reference), IsOk());
  int ref_checkpoints = 0;
  auto stored_reference = [&]() -> absl::StatusOr<Stored> {
    const std::string d = ref_root + "/" + std::to_string(ref_checkpoints++);
    absl::StatusOr<v1::CreateCheckpointResponse> c = Checkpoint(reference, d);
    if (!c.ok()) return c.status();
    return ReadStored(d);
  };
  RunOps(reference, w, 0, cursor);
  DrainAll(reference);
  {
    absl::StatusOr<Stored> want = stored_reference();
    ASSERT_THAT(want, IsOk());
    EXPECT_EQ(want->cursor, cursor);
    ExpectSameStored(*at_checkpoint, *want, "at the checkpoint's cursor");
  }

  // A second server on the other copy applies the checkpoint's backlog at start: it then has
  // the first `logged` operations, like the reference fed as many.
  const std::string restored_root = tmp.File("restored-checkpoints");
  auto b = StartOn(server_copy, {"--checkpoint_root=" + restored_root});
  ASSERT_THAT(b, IsOk());
  ServerHarness& restored = **b;
  DrainAll(restored);
  RunOps(reference, w, cursor, logged);
  DrainAll(reference);
  ExpectSameArms(Arms(restored), Arms(reference), "at the checkpoint's end of log");

  // It keeps working: the tail the source received after the checkpoint (its decisions, and
  // rewards of decisions from before the checkpoint) is accepted, and all three end identical.
  RunOps(restored, w, logged, n_ops);
  RunOps(reference, w, logged, n_ops);
  DrainAll(restored);
  DrainAll(reference);
  DrainAll(source);
  const std::vector<v1::GetArmResponse> final_ref = Arms(reference);
  ExpectSameArms(Arms(restored), final_ref, "restored + tail");
  ExpectSameArms(Arms(source), final_ref, "source");
  {
    absl::StatusOr<Stored> want = stored_reference();
    ASSERT_THAT(want, IsOk());
    auto b_ck = Checkpoint(restored, restored_root + "/final");
    ASSERT_THAT(b_ck, IsOk());
    absl::StatusOr<Stored> got_b = ReadStored(restored_root + "/final");
    ASSERT_THAT(got_b, IsOk());
    ExpectSameStored(*got_b, *want, "restored + tail");
    EXPECT_EQ(got_b->cursor, n_ops);
  }
  auto regret_b = GetRegret(restored, kModel), regret_a = GetRegret(source, kModel);
  ASSERT_THAT(regret_b, IsOk());
  ASSERT_THAT(regret_a, IsOk());
  EXPECT_EQ(regret_b->decisions(), kDecisions);
  EXPECT_EQ(regret_b->decisions(), regret_a->decisions());
  EXPECT_EQ(regret_b->rewards_received(), regret_a->rewards_received());
  EXPECT_EQ(regret_b->pending(), regret_a->pending());
  EXPECT_EQ(regret_b->duplicate_rewards() + regret_b->unknown_rewards(), 0);

  // Drained and idle, a checkpoint of the source reflects the whole log, like the others.
  auto again = Checkpoint(source, root + "/after-traffic");
  ASSERT_THAT(again, IsOk());
  EXPECT_EQ(again->learner_cursor(), n_ops);
  absl::StatusOr<Stored> got_a = ReadStored(root + "/after-traffic");
  ASSERT_THAT(got_a, IsOk());
  absl::StatusOr<Stored> got_b = ReadStored(restored_root + "/final");
  ASSERT_THAT(got_b, IsOk());
  ExpectSameStored(*got_a, *got_b, "source vs restored");
}

TEST(CheckpointTest, WritesOnlyStrictlyInsideTheRootAndNeverOverAnything) {
  if (DefaultServerPath().empty()) GTEST_SKIP() << "no bandit-server in this build";
  TempDir tmp;
  ASSERT_FALSE(tmp.path().empty());
  const std::string root = tmp.File("root");
  const std::string outside = tmp.File("outside");
  ASSERT_TRUE(fs::create_directories(root + "/taken"));
  ASSERT_TRUE(fs::create_directories(outside));
  fs::create_directory_symlink(outside, root + "/link-out");
  auto s = StartOn("", {"--checkpoint_root=" + root});
  ASSERT_THAT(s, IsOk());
  ServerHarness& server = **s;
  ASSERT_THAT(CreateModel(server), IsOk());

  using absl::StatusCode;
  EXPECT_THAT(Checkpoint(server, ""), StatusIs(StatusCode::kInvalidArgument,
                                               HasSubstr("directory must not be empty")));
  EXPECT_THAT(Checkpoint(server, "relative/ck"),
              StatusIs(StatusCode::kInvalidArgument, HasSubstr("absolute")));
  EXPECT_THAT(Checkpoint(server, root + "/../outside/ck"),
              StatusIs(StatusCode::kInvalidArgument, HasSubstr("\"..\"")));
  EXPECT_THAT(Checkpoint(server, root + "/./ck"),
              StatusIs(StatusCode::kInvalidArgument, HasSubstr("\"..\"")));
  EXPECT_THAT(Checkpoint(server, std::string("/tmp/a\0b", 8)),
              StatusIs(StatusCode::kInvalidArgument, HasSubstr("NUL")));
  EXPECT_THAT(Checkpoint(server, outside + "/ck"),
              StatusIs(StatusCode::kPermissionDenied, HasSubstr("checkpoint_root")));
  EXPECT_THAT(Checkpoint(server, root),  // the root itself is not strictly inside it
              StatusIs(StatusCode::kPermissionDenied, HasSubstr("checkpoint_root")));
  EXPECT_THAT(Checkpoint(server, root + "-sibling/ck"),  // a prefix of the string is not a parent
              StatusIs(StatusCode::kPermissionDenied, HasSubstr("checkpoint_root")));
  EXPECT_THAT(Checkpoint(server, root + "/link-out/ck"),
              StatusIs(StatusCode::kPermissionDenied, HasSubstr("symbolic link")));
  EXPECT_THAT(Checkpoint(server, root + "/link-out/deeper/ck"),
              StatusIs(StatusCode::kPermissionDenied, HasSubstr("symbolic link")));
  EXPECT_THAT(Checkpoint(server, root + "/taken"),
              StatusIs(StatusCode::kAlreadyExists, HasSubstr("already exists")));
  EXPECT_THAT(Checkpoint(server, root + "/link-out"),
              StatusIs(StatusCode::kAlreadyExists, HasSubstr("already exists")));
  // Nothing was written outside the root, nor into what existed.
  EXPECT_TRUE(fs::is_empty(outside));
  EXPECT_TRUE(fs::is_empty(root + "/taken"));
  EXPECT_FALSE(fs::exists(tmp.File("root-sibling")));

  // Missing parents inside the root are created; duplicate slashes are normalised; a second
  // checkpoint to the same directory is refused and leaves the first intact.
  auto ok = Checkpoint(server, root + "//nightly/2026-12-16/");
  ASSERT_THAT(ok, IsOk());
  EXPECT_EQ(ok->directory(), root + "/nightly/2026-12-16");
  EXPECT_TRUE(fs::exists(root + "/nightly/2026-12-16/CURRENT"));
  EXPECT_THAT(Checkpoint(server, root + "/nightly/2026-12-16"),
              StatusIs(StatusCode::kAlreadyExists, testing::_));
  EXPECT_TRUE(fs::exists(root + "/nightly/2026-12-16/CURRENT"));
  // The server still serves.
  Workload w = MakeWorkload();
  EXPECT_THAT(Apply(server, w, w.ops[0]), IsOk());
}

TEST(CheckpointTest, OffWithoutARootAndABadRootStopsTheStart) {
  if (DefaultServerPath().empty()) GTEST_SKIP() << "no bandit-server in this build";
  TempDir tmp;
  auto s = StartOn("");
  ASSERT_THAT(s, IsOk());
  EXPECT_THAT(Checkpoint(**s, tmp.File("ck")),
              StatusIs(absl::StatusCode::kFailedPrecondition, HasSubstr("checkpoint_root")));
  EXPECT_FALSE(fs::exists(tmp.File("ck")));
  // A relative root is a config error at start, naming the field.
  auto bad = StartOn("", {"--checkpoint_root=relative/root"});
  ASSERT_FALSE(bad.ok());
  EXPECT_THAT(bad.status().message(), HasSubstr("config.checkpoint_root"));
}

TEST(CheckpointTest, NeedsTheAdminRole) {
  if (DefaultServerPath().empty()) GTEST_SKIP() << "no bandit-server in this build";
  TempDir tmp;
  const std::string serve = "serve-token-0123456789", admin = "admin-token-0123456789";
  std::ofstream(tmp.File("tokens")) << "serve " << serve << "\nadmin " << admin << "\n";
  const std::string root = tmp.File("root");
  auto s = StartOn("", {"--checkpoint_root=" + root, "--tokens_file=" + tmp.File("tokens")});
  ASSERT_THAT(s, IsOk());
  ServerHarness& server = **s;
  ASSERT_THAT(CreateModel(server, admin), IsOk());
  EXPECT_THAT(Checkpoint(server, root + "/by-serve", serve),
              StatusIs(absl::StatusCode::kPermissionDenied, HasSubstr("admin")));
  EXPECT_THAT(Checkpoint(server, root + "/anonymous"),
              StatusIs(absl::StatusCode::kUnauthenticated, testing::_));
  EXPECT_FALSE(fs::exists(root + "/by-serve"));
  EXPECT_FALSE(fs::exists(root + "/anonymous"));
  auto ok = Checkpoint(server, root + "/by-admin", admin);
  ASSERT_THAT(ok, IsOk());
  EXPECT_TRUE(fs::exists(root + "/by-admin/CURRENT"));
}

}  // namespace
}  // namespace integration
