// Damaged files in a real bandit-server's data directory, found at restart:
//   - a byte flipped inside a WAL record (not at its end): the server refuses to start, exit
//     code 1, with a DATA_LOSS message naming the WAL file;
//   - a byte flipped in an SST data block: the server starts (it does not wait for a read of
//     the whole directory) and its background checksum pass, started once the server has
//     restored its state, finds the block: health turns
//     NOT_SERVING (seen on a Health/Watch stream, no clock) and a Choose is DATA_LOSS naming the
//     .sst file, as is the server's log;
//   - the WAL cut inside its last record, what a crash in the middle of a write leaves: the
//     server starts and every decision is there.
// The traffic ends with a SIGKILL, so the WAL holds every commit (a clean stop flushes the
// memtables into SST files and leaves no WAL to damage).
#include <sys/wait.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace v1 = ::bandit::v1;
using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr int kDecisions = 20;

std::string EventId(int i) { return "corrupt-" + std::to_string(100 + i); }

std::vector<std::filesystem::path> FilesEndingIn(const std::string& dir, const std::string& ext) {
  std::vector<std::filesystem::path> out;
  for (const auto& entry : std::filesystem::directory_iterator(dir)) {
    if (entry.path().extension() == ext) out.push_back(entry.path());
  }
  return out;
}

std::string ReadAll(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

void XorByte(const std::filesystem::path& path, int64_t at) {
  std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
  ASSERT_TRUE(f.good()) << path;
  f.seekg(at);
  char c = 0;
  f.read(&c, 1);
  c = static_cast<char>(c ^ 0xFF);
  f.seekp(at);
  f.write(&c, 1);
  ASSERT_TRUE(f.good()) << path;
}

// The largest WAL file of the directory.
std::filesystem::path Wal(const std::string& dir) {
  std::filesystem::path wal;
  for (const auto& w : FilesEndingIn(dir, ".log")) {
    if (wal.empty() || std::filesystem::file_size(w) > std::filesystem::file_size(wal)) wal = w;
  }
  return wal;
}

class CorruptionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ServerOptions options;
    options.accept_not_serving = true;  // the damaged SST's server may never answer SERVING
    absl::StatusOr<std::unique_ptr<ServerHarness>> s = ServerHarness::Start(options);
    if (absl::IsFailedPrecondition(s.status())) GTEST_SKIP() << s.status();
    ASSERT_THAT(s.status(), IsOk());
    server_ = *std::move(s);
    ASSERT_NO_FATAL_FAILURE(Traffic());
    ASSERT_THAT(server_->Kill(), IsOk());  // a crash: the WAL holds everything
  }

  // A model, kDecisions decisions with known ids, half of them rewarded.
  void Traffic() {
    v1::CreateModelRequest create;
    create.mutable_spec()->set_name("m");
    create.mutable_spec()->set_context_dim(2);
    create.mutable_spec()->mutable_reward_window()->set_seconds(600);
    v1::Model model;
    ASSERT_THAT(ToAbsl(server_->stub().CreateModel(MakeContext().get(), create, &model)), IsOk());
    for (int i = 0; i < kDecisions; ++i) {
      v1::ChooseRequest req;
      req.set_model("m");
      req.set_event_id(EventId(i));
      req.mutable_context()->add_dense(0.1 * i);
      req.mutable_context()->add_dense(1.0);
      for (const char* arm : {"a", "b"}) req.add_candidates()->set_arm_id(arm);
      v1::ChooseResponse resp;
      ASSERT_THAT(ToAbsl(server_->stub().Choose(MakeContext().get(), req, &resp)), IsOk());
      if (i % 2 == 0) {
        v1::RewardRequest r;
        r.set_event_id(EventId(i));
        r.set_reward(1.0);
        v1::RewardResponse rr;
        ASSERT_THAT(ToAbsl(server_->stub().Reward(MakeContext().get(), r, &rr)), IsOk());
      }
    }
    // Everything applied, so the WAL's last record is a learner batch (whose events stay in
    // the log until it commits), not an acknowledged decision or reward. The regret counters
    // alone do not say so: they can count the last reward while the last decision (odd, never
    // rewarded) is still waiting for its own batch, whose record a cut then loses.
    ASSERT_THAT(WaitForRegret(*server_, "m", "every reward applied",
                              [](const v1::GetRegretResponse& r) {
                                return r.rewards_received() == kDecisions / 2;
                              })
                    .status(),
                IsOk());
    v1::DrainResponse drained;
    for (int i = 0; i < 20 && !drained.caught_up(); ++i) {
      v1::DrainRequest drain;
      ASSERT_THAT(ToAbsl(server_->stub().Drain(MakeContext().get(), drain, &drained)), IsOk());
    }
    ASSERT_TRUE(drained.caught_up()) << "applied " << drained.applied() << " of "
                                     << drained.logged();
  }

  // Restart must fail: the server exits during start-up with status 1, naming `file`.
  void ExpectRefusedNaming(const std::filesystem::path& file) {
    const absl::Status restart = server_->Restart();
    std::cout << "[corruption] restart: " << restart.message().substr(0, 600) << std::endl;
    // The harness reports the raw wait status; exit code 1 is what main() returns when the
    // core cannot open its store.
    EXPECT_THAT(restart, StatusIs(absl::StatusCode::kUnavailable,
                                  HasSubstr(absl::StrCat("exited during start-up (status ",
                                                         W_EXITCODE(1, 0), ")"))));
    EXPECT_THAT(restart, StatusIs(absl::StatusCode::kUnavailable, HasSubstr("DATA_LOSS")));
    EXPECT_THAT(restart, StatusIs(absl::StatusCode::kUnavailable, HasSubstr(file.filename().string())));
    EXPECT_FALSE(server_->running());
  }

  std::unique_ptr<ServerHarness> server_;
};

TEST_F(CorruptionTest, FlippedByteInsideAWalRecordStopsTheStartWithDataLossNamingTheWal) {
  const std::filesystem::path wal = Wal(server_->data_dir());
  ASSERT_FALSE(wal.empty()) << "no WAL in " << server_->data_dir();
  // A decision in the middle of the log: its event id is in the payload of its record.
  const size_t at = ReadAll(wal).find(EventId(kDecisions / 2));
  ASSERT_NE(at, std::string::npos) << EventId(kDecisions / 2) << " not in " << wal;
  ASSERT_NO_FATAL_FAILURE(XorByte(wal, static_cast<int64_t>(at)));
  ASSERT_NO_FATAL_FAILURE(ExpectRefusedNaming(wal));
}

TEST_F(CorruptionTest, FlippedByteInAnSstBlockTurnsTheServerNotServingWithDataLossNamingTheSst) {
  // A restart replays the WAL into SST files (RocksDB flushes what it recovers), and a clean
  // stop flushes the rest.
  ASSERT_THAT(server_->Restart(), IsOk());
  ASSERT_THAT(server_->Stop(), IsOk());
  const std::vector<std::filesystem::path> ssts = FilesEndingIn(server_->data_dir(), ".sst");
  ASSERT_FALSE(ssts.empty()) << "no SST in " << server_->data_dir();
  // The arms column family's SST (its properties block holds the key ...column.family.name
  // right before the value "arms"): the start reads no arm, so only the background pass (or a
  // Choose) can find the damage. Its first data block starts at offset 0.
  std::filesystem::path sst;
  for (const auto& s : ssts) {
    if (ReadAll(s).find("namearms") != std::string::npos) sst = s;
  }
  ASSERT_FALSE(sst.empty()) << "no SST of the arms column family in " << server_->data_dir();
  ASSERT_NO_FATAL_FAILURE(XorByte(sst, 10));

  ASSERT_THAT(server_->Restart(), IsOk());
  HealthWatch watch(server_->channel());
  absl::StatusOr<ServingStatus> health = watch.Next();  // the current status, then each change
  for (int i = 0; i < 3 && health.ok() && *health != ServingStatus::kNotServing; ++i) {
    health = watch.Next();
  }
  ASSERT_THAT(health.status(), IsOk());
  EXPECT_EQ(*health, ServingStatus::kNotServing);

  v1::ChooseRequest req;
  req.set_model("m");
  req.mutable_context()->add_dense(0.5);
  req.mutable_context()->add_dense(1.0);
  for (const char* arm : {"a", "b"}) req.add_candidates()->set_arm_id(arm);
  v1::ChooseResponse resp;
  const absl::Status choose = ToAbsl(server_->stub().Choose(MakeContext().get(), req, &resp));
  std::cout << "[corruption] choose: " << choose.message().substr(0, 600) << std::endl;
  EXPECT_THAT(choose, StatusIs(absl::StatusCode::kDataLoss, HasSubstr(sst.filename().string())));
  EXPECT_THAT(server_->LogTail(), HasSubstr(sst.filename().string()));
  EXPECT_THAT(server_->LogTail(), HasSubstr("NOT_SERVING"));
}

TEST_F(CorruptionTest, WalCutInsideItsLastRecordStartsWithEveryDecision) {
  const std::filesystem::path wal = Wal(server_->data_dir());
  ASSERT_FALSE(wal.empty()) << "no WAL in " << server_->data_dir();
  const uintmax_t size = std::filesystem::file_size(wal);
  // The last record is the shutdown's learner batch (far longer than 8 bytes): cut inside it.
  // Its events are still in the log, so the learner applies them again after the restart.
  std::filesystem::resize_file(wal, size - 8);
  ASSERT_THAT(server_->Restart(), IsOk());
  absl::StatusOr<v1::GetRegretResponse> regret = WaitForRegret(
      *server_, "m", "every decision is back and finalised as before",
      [](const v1::GetRegretResponse& r) {
        return r.decisions() == kDecisions && r.rewards_received() == kDecisions / 2;
      });
  EXPECT_THAT(regret.status(), IsOk());
}

}  // namespace
}  // namespace integration
