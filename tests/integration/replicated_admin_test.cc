// Model import and task groups on the JetStream log (issue 12; server/replicated/import_chunks.h,
// server/replicated/README.md "ImportModel in chunks" and "Task groups on the log"): real
// bandit-server replicas on a real 3-node nats-server cluster, through gRPC (and, to stop a
// replica between two chunks deterministically, the test publishing chunks itself).
//
//   1. A snapshot several times the chunk size, imported through one replica: every replica
//      holds exactly the snapshot's posteriors; decisions and rewards through random replicas
//      then leave them identical. Refusals that need state (NOT_FOUND, an immutable field) are
//      the applier's, the same through every replica; stateless ones INVALID_ARGUMENT before
//      anything is published.
//   2. A replica SIGKILLed between the chunks of an import (its buffered chunks are in its
//      store, with its cursor) applies the import like the others after its restart.
//   3. An import larger than one NATS message (nats-server's default max_payload, 1 MB) with
//      the default chunk size.
//   4. A task group created through one replica, decisions on its tasks and per-task rewards
//      through all of them, deleted through a third: every replica agrees on the group, the
//      tasks' posteriors and counters, and the refusals.
//
// Waiting: never on the wall clock (Drain: caught up with what the stream holds).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <stdlib.h>

#include <Eigen/Core>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "bandit/posterior.h"
#include "server/replicated/jetstream_client.h"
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

constexpr char kStream[] = "BANDIT_EVENTS";
constexpr char kImportSubject[] = "bandit.events.admin.import_model";
constexpr int kContextDim = 3;
constexpr int kDim = kContextDim + 1;  // with the bias feature
// The small chunk size the first tests force (config), so a 20 KB snapshot takes several chunks.
constexpr int kSmallChunkBytes = 4096;

std::string ArmId(int a) { return absl::StrCat("arm-", a); }

v1::ModelSpec Spec(const std::string& name, int context_dim = kContextDim) {
  v1::ModelSpec spec;
  spec.set_name(name);
  spec.set_policy(v1::LINEAR_TS);
  spec.set_context_dim(context_dim);
  spec.mutable_reward_window()->set_seconds(3600);
  spec.set_default_reward(0.25);
  spec.set_seed(7);
  return spec;
}

// A posterior of dimension `dim` trained on a few points that depend on `salt`.
bandit::Posterior Trained(int dim, double salt, double ridge_lambda = 1.0) {
  bandit::Posterior p(dim, bandit::PosteriorOptions{.ridge_lambda = ridge_lambda});
  for (int i = 0; i < 5; ++i) {
    Eigen::VectorXd x(dim);
    for (int j = 0; j < dim; ++j) x[j] = std::sin(salt + 0.7 * i + 1.3 * j);
    p.Update(x, 0.5 + 0.4 * std::cos(salt + 0.3 * i));
  }
  return p;
}

v1::ImportModelRequest ImportRequest(const v1::ModelSpec& spec, int arms, int dim, bool create,
                                     double ridge_lambda = 1.0) {
  v1::ImportModelRequest req;
  req.set_create(create);
  req.mutable_snapshot()->set_format_version(1);
  *req.mutable_snapshot()->mutable_spec() = spec;
  for (int a = 0; a < arms; ++a) {
    v1::ArmSnapshot* arm = req.mutable_snapshot()->add_arms();
    arm->set_arm_id(ArmId(a));
    arm->set_posterior(Trained(dim, 0.1 * a, ridge_lambda).Encode());
  }
  return req;
}

class ReplicatedAdminTest : public testing::Test {
 protected:
  void SetUp() override {
    if (integration::FindNatsServer().empty()) {
      GTEST_SKIP() << "nats-server is not installed (Debian: apt-get install nats-server, or set "
                      "BANDIT_NATS_SERVER): the replicated-log tests need a real cluster";
    }
    absl::StatusOr<std::unique_ptr<NatsCluster>> cluster = NatsCluster::Start({});
    ASSERT_THAT(cluster, IsOk());
    cluster_ = *std::move(cluster);
    char tmpl[] = "/tmp/replicated-admin-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    dir_ = tmpl;
  }
  void TearDown() override {
    if (HasFailure()) {
      for (auto& r : replicas_) ADD_FAILURE() << "replica log:\n" << r->LogTail(3000);
    }
    replicas_.clear();
    std::error_code ec;
    if (!dir_.empty()) std::filesystem::remove_all(dir_, ec);
  }

  // One more replica; `chunk_bytes` > 0 sets replicated_log.import_chunk_bytes (config file).
  // `catching_up_ok`: Start and Restart return once it answers health at all (a replica behind
  // the stream is NOT_SERVING until caught up; CatchUp waits for that).
  ServerHarness* AddReplica(int chunk_bytes, bool catching_up_ok = false) {
    ServerOptions options;
    options.accept_not_serving = catching_up_ok;
    options.extra_flags = {"--nats_urls=" + absl::StrJoin(cluster_->client_urls(), ","),
                           absl::StrCat("--replicated_stream=", kStream)};
    if (chunk_bytes > 0) {
      const std::string path = (dir_ / absl::StrCat("replica", replicas_.size(), ".textproto")).string();
      std::ofstream(path) << "replicated_log { import_chunk_bytes: " << chunk_bytes << " }\n";
      options.extra_flags.push_back("--config=" + path);
    }
    absl::StatusOr<std::unique_ptr<ServerHarness>> s = ServerHarness::Start(options);
    EXPECT_THAT(s, IsOk());
    if (!s.ok()) return nullptr;
    replicas_.push_back(*std::move(s));
    return replicas_.back().get();
  }
  void AddReplicas(int n, int chunk_bytes) {
    for (int i = 0; i < n; ++i) ASSERT_NE(AddReplica(chunk_bytes), nullptr);
  }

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

  absl::StatusOr<v1::ImportModelResponse> Import(ServerHarness& s,
                                                 const v1::ImportModelRequest& req) {
    v1::ImportModelResponse resp;
    auto ctx = MakeContext();
    ctx->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
    absl::Status st = ToAbsl(s.stub().ImportModel(ctx.get(), req, &resp));
    if (!st.ok()) return st;
    return resp;
  }
  absl::Status CreateModel(ServerHarness& s, const v1::ModelSpec& spec) {
    v1::CreateModelRequest req;
    *req.mutable_spec() = spec;
    v1::Model resp;
    return ToAbsl(s.stub().CreateModel(MakeContext().get(), req, &resp));
  }
  absl::StatusOr<v1::Model> GetModel(ServerHarness& s, const std::string& name) {
    v1::GetModelRequest req;
    req.set_name(name);
    v1::Model resp;
    absl::Status st = ToAbsl(s.stub().GetModel(MakeContext().get(), req, &resp));
    if (!st.ok()) return st;
    return resp;
  }
  absl::StatusOr<v1::ChooseResponse> Choose(ServerHarness& s, const std::string& model,
                                            const std::string& id) {
    v1::ChooseRequest req;
    req.set_model(model);
    req.set_event_id(id);
    for (int j = 0; j < kContextDim; ++j) req.mutable_context()->add_dense(normal_(rng_));
    for (int a = 0; a < kArms; ++a) req.add_candidates()->set_arm_id(ArmId(a));
    v1::ChooseResponse resp;
    absl::Status st = ToAbsl(s.stub().Choose(MakeContext().get(), req, &resp));
    if (!st.ok()) return st;
    return resp;
  }
  absl::StatusOr<v1::RewardResponse> Reward(ServerHarness& s, const std::string& id, double r,
                                            const std::string& model = "") {
    v1::RewardRequest req;
    req.set_event_id(id);
    req.set_reward(r);
    req.set_model(model);
    v1::RewardResponse resp;
    absl::Status st = ToAbsl(s.stub().Reward(MakeContext().get(), req, &resp));
    if (!st.ok()) return st;
    return resp;
  }
  ServerHarness& Random() {
    std::uniform_int_distribution<size_t> pick(0, replicas_.size() - 1);
    return *replicas_[pick(rng_)];
  }

  // GetArm of arms [0, kArms) of `model` on every replica: identical bytes; returns replica 0's.
  std::vector<v1::GetArmResponse> ExpectSameArms(const std::string& model) {
    std::vector<v1::GetArmResponse> first;
    for (size_t i = 0; i < replicas_.size(); ++i) {
      for (int a = 0; a < kArms; ++a) {
        absl::StatusOr<v1::GetArmResponse> arm = GetArm(*replicas_[i], model, ArmId(a));
        EXPECT_THAT(arm, IsOk());
        if (!arm.ok()) continue;
        if (i == 0) {
          first.push_back(*arm);
        } else if (static_cast<size_t>(a) < first.size()) {
          EXPECT_EQ(arm->SerializeAsString(), first[a].SerializeAsString())
              << "replica " << i << ", " << model << "/" << ArmId(a);
        }
      }
    }
    return first;
  }
  // GetRegret counters of `model` on every replica: equal to replica 0's (returned).
  v1::GetRegretResponse ExpectSameCounters(const std::string& model) {
    v1::GetRegretResponse first;
    for (size_t i = 0; i < replicas_.size(); ++i) {
      absl::StatusOr<v1::GetRegretResponse> g = GetRegret(*replicas_[i], model);
      EXPECT_THAT(g, IsOk());
      if (!g.ok()) continue;
      if (i == 0) {
        first = *g;
        continue;
      }
      SCOPED_TRACE(absl::StrCat("replica ", i, ": ", integration::RegretCounters(*g)));
      EXPECT_EQ(g->decisions(), first.decisions());
      EXPECT_EQ(g->rewards_received(), first.rewards_received());
      EXPECT_EQ(g->defaulted(), first.defaulted());
      EXPECT_EQ(g->pending(), first.pending());
      EXPECT_EQ(g->mean_reward(), first.mean_reward());
    }
    return first;
  }
  // Every replica holds exactly the snapshot's posteriors for the arms it lists.
  void ExpectArmsAre(const std::string& model, const v1::ImportModelRequest& req) {
    for (size_t i = 0; i < replicas_.size(); ++i) {
      for (const v1::ArmSnapshot& snap : req.snapshot().arms()) {
        absl::StatusOr<bandit::Posterior> p = bandit::Posterior::Decode(snap.posterior());
        ASSERT_THAT(p, IsOk());
        absl::StatusOr<v1::GetArmResponse> arm = GetArm(*replicas_[i], model, snap.arm_id());
        ASSERT_THAT(arm, IsOk());
        SCOPED_TRACE(absl::StrCat("replica ", i, ", ", snap.arm_id()));
        EXPECT_FALSE(arm->at_prior());
        EXPECT_EQ(arm->update_count(), p->update_count());
        EXPECT_EQ(arm->weight_sum(), p->weight_sum());
        EXPECT_EQ(arm->reward_sum(), p->reward_sum());
        EXPECT_EQ(std::vector<double>(arm->theta().begin(), arm->theta().end()),
                  std::vector<double>(p->theta().data(), p->theta().data() + p->dim()));
      }
    }
  }

  static constexpr int kArms = 4;
  std::unique_ptr<NatsCluster> cluster_;
  std::filesystem::path dir_;
  std::vector<std::unique_ptr<ServerHarness>> replicas_;
  std::mt19937_64 rng_{20261217};
  std::normal_distribution<double> normal_{0.0, 1.0};
};

TEST_F(ReplicatedAdminTest, AChunkedImportIsAppliedByEveryReplicaAndTheyStayIdentical) {
  AddReplicas(3, kSmallChunkBytes);
  // 160 arms at d = 4: ~31 KB serialised, 8 chunks of 4 KB.
  const v1::ImportModelRequest req = ImportRequest(Spec("imp"), 160, kDim, /*create=*/true);
  ASSERT_GT(req.ByteSizeLong(), 3u * kSmallChunkBytes);
  absl::StatusOr<v1::ImportModelResponse> resp = Import(*replicas_[0], req);
  ASSERT_THAT(resp, IsOk());
  EXPECT_EQ(resp->arms_imported(), 160);
  EXPECT_EQ(resp->model().version(), 1);
  CatchUpAll();
  ExpectArmsAre("imp", req);
  for (auto& r : replicas_) {
    absl::StatusOr<v1::Model> m = GetModel(*r, "imp");
    ASSERT_THAT(m, IsOk());
    EXPECT_EQ(m->arm_count(), 160);
    // The times come from the log clock at the import's last chunk: the same everywhere.
    EXPECT_EQ(m->create_time().SerializeAsString(), resp->model().create_time().SerializeAsString());
  }

  // Decisions and rewards through random replicas, on the imported posteriors.
  for (int i = 0; i < 40; ++i) {
    const std::string id = absl::StrCat("i-", i);
    ASSERT_THAT(Choose(Random(), "imp", id), IsOk()) << id;
    if (i % 2 == 0) {
      ASSERT_THAT(Reward(Random(), id, 0.1 * (i % 10)), IsOk()) << id;
    }
  }
  CatchUpAll();
  ExpectSameArms("imp");
  const v1::GetRegretResponse counters = ExpectSameCounters("imp");
  EXPECT_EQ(counters.decisions(), 40);
  EXPECT_EQ(counters.rewards_received(), 20);

  // A refusal that needs state is the applier's, at the import's position: the same answer
  // through every replica, and nothing changes anywhere.
  v1::ImportModelRequest missing = ImportRequest(Spec("nowhere"), 3, kDim, /*create=*/false);
  std::string first_message;
  for (auto& r : replicas_) {
    absl::StatusOr<v1::ImportModelResponse> refused = Import(*r, missing);
    ASSERT_TRUE(absl::IsNotFound(refused.status())) << refused.status();
    EXPECT_THAT(std::string(refused.status().message()), testing::HasSubstr("spec.name"));
    if (first_message.empty()) first_message = std::string(refused.status().message());
    EXPECT_EQ(refused.status().message(), first_message);
  }
  // An immutable field that differs (ridge_lambda; the arms trained with it, so the request is
  // valid on its own): INVALID_ARGUMENT from the applier; version and posteriors unchanged.
  v1::ModelSpec other = Spec("imp");
  other.set_ridge_lambda(2.0);
  absl::StatusOr<v1::ImportModelResponse> immutable =
      Import(*replicas_[1], ImportRequest(other, 8, kDim, /*create=*/true, 2.0));
  ASSERT_TRUE(absl::IsInvalidArgument(immutable.status())) << immutable.status();
  EXPECT_THAT(std::string(immutable.status().message()), testing::HasSubstr("ridge_lambda"));
  // Stateless checks answer before anything is published, naming the field.
  v1::ImportModelRequest bad = req;
  bad.mutable_snapshot()->set_format_version(2);
  absl::StatusOr<v1::ImportModelResponse> refused = Import(*replicas_[2], bad);
  ASSERT_TRUE(absl::IsInvalidArgument(refused.status())) << refused.status();
  EXPECT_THAT(std::string(refused.status().message()), testing::HasSubstr("snapshot.format_version"));
  bad = req;
  bad.mutable_snapshot()->mutable_arms(5)->set_posterior("junk");
  refused = Import(*replicas_[2], bad);
  ASSERT_TRUE(absl::IsInvalidArgument(refused.status())) << refused.status();
  EXPECT_THAT(std::string(refused.status().message()), testing::HasSubstr("snapshot.arms[5]"));
  CatchUpAll();
  for (auto& r : replicas_) {
    absl::StatusOr<v1::Model> m = GetModel(*r, "imp");
    ASSERT_THAT(m, IsOk());
    EXPECT_EQ(m->version(), 1);
    EXPECT_TRUE(absl::IsNotFound(GetModel(*r, "nowhere").status()));
  }
  ExpectSameArms("imp");

  // A second import of the same name replaces the arms it lists, everywhere (version 2).
  const v1::ImportModelRequest again = ImportRequest(Spec("imp"), 20, kDim, /*create=*/false);
  ASSERT_THAT(Import(*replicas_[2], again), IsOk());
  CatchUpAll();
  ExpectArmsAre("imp", again);
  for (auto& r : replicas_) {
    absl::StatusOr<v1::Model> m = GetModel(*r, "imp");
    ASSERT_THAT(m, IsOk());
    EXPECT_EQ(m->version(), 2);
    EXPECT_EQ(m->arm_count(), 160);
  }
  ExpectSameArms("imp");
}

// The test publishes the chunks itself (the format server/replicated/import_chunks.h documents)
// so that a replica can be SIGKILLed while an import is open: the chunks it buffered are in its
// store with its cursor, and after its restart it applies the import like the replicas that
// never stopped.
TEST_F(ReplicatedAdminTest, AReplicaKilledBetweenChunksAppliesTheImportLikeTheOthers) {
  AddReplicas(3, kSmallChunkBytes);
  ASSERT_THAT(CreateModel(*replicas_[0], Spec("warm")), IsOk());
  CatchUpAll();
  const v1::ImportModelRequest req = ImportRequest(Spec("warm"), 100, kDim, /*create=*/false);
  const std::string data = req.SerializeAsString();
  const size_t chunk = 3000;
  const uint32_t n = static_cast<uint32_t>((data.size() + chunk - 1) / chunk);
  ASSERT_GE(n, 4u);
  const std::string import_id = "00112233445566778899aabbccddeeff";

  server::replicated::JetStreamOptions jo;
  jo.urls = cluster_->client_urls();
  absl::StatusOr<std::unique_ptr<server::replicated::JetStreamClient>> js =
      server::replicated::JetStreamClient::Connect(jo);
  ASSERT_THAT(js, IsOk());
  auto publish = [&](uint32_t i) {
    return (*js)
        ->Publish(kStream, kImportSubject, absl::StrCat("import:", import_id, ":", i, "/", n),
                  data.substr(i * chunk, chunk), absl::Seconds(5))
        .status();
  };
  // Half the chunks, with decisions between them; every replica applies (buffers) them.
  for (uint32_t i = 0; i < n / 2; ++i) {
    ASSERT_THAT(publish(i), IsOk());
    ASSERT_THAT(Choose(Random(), "warm", absl::StrCat("k-", i)), IsOk());
  }
  ASSERT_THAT(publish(0), IsOk());  // a retry of chunk 0: deduplicated by the stream
  CatchUpAll();
  ASSERT_THAT(replicas_[1]->Kill(), IsOk());
  for (uint32_t i = n / 2; i + 1 < n; ++i) ASSERT_THAT(publish(i), IsOk());
  ASSERT_THAT(replicas_[1]->Restart(), IsOk());
  ASSERT_THAT(publish(n - 1), IsOk());
  CatchUpAll();
  // Replica 2 restarts after the import was applied: nothing of it is applied twice.
  ASSERT_THAT(replicas_[2]->Kill(), IsOk());
  ASSERT_THAT(replicas_[2]->Restart(), IsOk());
  CatchUpAll();
  ExpectArmsAre("warm", req);
  for (auto& r : replicas_) {
    absl::StatusOr<v1::Model> m = GetModel(*r, "warm");
    ASSERT_THAT(m, IsOk());
    EXPECT_EQ(m->version(), 2);
    EXPECT_EQ(m->arm_count(), 100);
  }
  for (int i = 0; i < 20; ++i) {
    const std::string id = absl::StrCat("after-", i);
    ASSERT_THAT(Choose(Random(), "warm", id), IsOk());
    ASSERT_THAT(Reward(Random(), id, 0.5), IsOk());
  }
  CatchUpAll();
  ExpectSameArms("warm");
  const v1::GetRegretResponse counters = ExpectSameCounters("warm");
  EXPECT_EQ(counters.decisions(), n / 2 + 20);
  EXPECT_EQ(counters.rewards_received(), 20);
}

// With the default chunk size (512 KiB) an import larger than nats-server's default max_payload
// (1 MB: one message could not carry it) goes through in chunks.
TEST_F(ReplicatedAdminTest, AnImportLargerThanOneNatsMessageIsAppliedEverywhere) {
  AddReplicas(3, /*chunk_bytes=*/0);
  // d = 16: 1,285 bytes per posterior; 1,000 arms ~1.3 MB.
  const v1::ImportModelRequest req = ImportRequest(Spec("big", 15), 1000, 16, /*create=*/true);
  ASSERT_GT(req.ByteSizeLong(), 1u << 20);
  absl::StatusOr<v1::ImportModelResponse> resp = Import(*replicas_[1], req);
  ASSERT_THAT(resp, IsOk());
  EXPECT_EQ(resp->arms_imported(), 1000);
  CatchUpAll();
  ExpectArmsAre("big", req);
  for (auto& r : replicas_) {
    absl::StatusOr<v1::Model> m = GetModel(*r, "big");
    ASSERT_THAT(m, IsOk());
    EXPECT_EQ(m->arm_count(), 1000);
  }
}

// Issue 12's crash: with 512 KiB chunks a replica died (SIGSEGV in libnats' delivery thread,
// natsConn_processMsg) when its reader dropped a consumer while a large message was still
// arriving for it; a replica catching up (batches of 256, a 2 ms wait) fetches with large
// messages in flight all the time. Here one replica is down while two imports of ~3 MB (6
// chunks of 512 KiB each) go through another, then catches up over them while a third import
// goes through the third replica. Every replica must stay up (Drain answers) and hold the
// snapshot. With the reader freeing dropped subscriptions at once, a replica died in 2 of 10
// runs (SIGSEGV; 0 of 10 since); tests/integration/jetstream_client_test.cc has the
// deterministic reproduction.
TEST_F(ReplicatedAdminTest, LargeChunksWhileAReplicaCatchesUpCrashNoReplica) {
  AddReplicas(2, /*chunk_bytes=*/0);  // the default, 512 KiB
  ASSERT_NE(AddReplica(0, /*catching_up_ok=*/true), nullptr);
  // d = 16: 1,285 bytes per posterior; 2,400 arms ~3.1 MB.
  const v1::ImportModelRequest create = ImportRequest(Spec("huge", 15), 2400, 16, /*create=*/true);
  ASSERT_GT(create.ByteSizeLong(), 5u * (512 << 10));
  v1::ImportModelRequest update = create;
  update.set_create(false);
  ASSERT_THAT(CreateModel(*replicas_[0], Spec("small")), IsOk());
  ASSERT_THAT(replicas_[2]->Kill(), IsOk());
  ASSERT_THAT(Import(*replicas_[0], create), IsOk());
  for (int i = 0; i < 20; ++i) {
    ASSERT_THAT(Choose(*replicas_[1], "small", absl::StrCat("c-", i)), IsOk());
  }
  ASSERT_THAT(Import(*replicas_[1], update), IsOk());
  ASSERT_THAT(replicas_[2]->Restart(), IsOk());
  // Replica 2 is behind by ~12 chunks (it serves only once caught up): this import's chunks
  // arrive while it fetches the backlog.
  ASSERT_THAT(Import(*replicas_[0], update), IsOk());
  CatchUpAll();
  for (size_t i = 0; i < replicas_.size(); ++i) {
    EXPECT_TRUE(replicas_[i]->running()) << "replica " << i << " died:\n"
                                         << replicas_[i]->LogTail(3000);
    absl::StatusOr<v1::Model> m = GetModel(*replicas_[i], "huge");
    ASSERT_THAT(m, IsOk());
    EXPECT_EQ(m->version(), 3);
    EXPECT_EQ(m->arm_count(), 2400);
  }
  ExpectArmsAre("huge", create);
  EXPECT_EQ(ExpectSameCounters("small").decisions(), 20);
}

TEST_F(ReplicatedAdminTest, ATaskGroupOnTheLogDecidesAndIsDeletedAlikeOnEveryReplica) {
  AddReplicas(3, kSmallChunkBytes);
  ASSERT_THAT(CreateModel(*replicas_[0], Spec("t1")), IsOk());
  ASSERT_THAT(CreateModel(*replicas_[0], Spec("t2")), IsOk());
  ASSERT_THAT(CreateModel(*replicas_[0], Spec("wide", kContextDim + 1)), IsOk());
  CatchUpAll();

  v1::CreateGroupRequest create;
  create.mutable_group()->set_name("g");
  create.mutable_group()->add_tasks("t1");
  create.mutable_group()->add_tasks("t2");
  create.mutable_group()->set_default_exploration(v1::POLICY_SHARING);
  v1::TaskGroup group;
  ASSERT_THAT(ToAbsl(replicas_[1]->stub().CreateGroup(MakeContext().get(), create, &group)), IsOk());
  EXPECT_TRUE(group.has_create_time());
  // Refusals that need state come from the applier, alike through any replica.
  v1::TaskGroup refused;
  EXPECT_TRUE(absl::IsAlreadyExists(
      ToAbsl(replicas_[2]->stub().CreateGroup(MakeContext().get(), create, &refused))));
  v1::CreateGroupRequest mismatch;
  mismatch.mutable_group()->set_name("h");
  mismatch.mutable_group()->add_tasks("wide");
  mismatch.mutable_group()->add_tasks("t1");
  absl::Status st = ToAbsl(replicas_[0]->stub().CreateGroup(MakeContext().get(), mismatch, &refused));
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;  // t1 is in g already
  mismatch.mutable_group()->clear_tasks();
  mismatch.mutable_group()->add_tasks("t1x");
  st = ToAbsl(replicas_[0]->stub().CreateGroup(MakeContext().get(), mismatch, &refused));
  EXPECT_TRUE(absl::IsNotFound(st)) << st;
  // Stateless: before publishing.
  mismatch.mutable_group()->set_name("Bad Name");
  st = ToAbsl(replicas_[0]->stub().CreateGroup(MakeContext().get(), mismatch, &refused));
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
  EXPECT_THAT(std::string(st.message()), testing::HasSubstr("group.name"));
  CatchUpAll();
  for (auto& r : replicas_) {
    v1::ListGroupsResponse groups;
    ASSERT_THAT(ToAbsl(r->stub().ListGroups(MakeContext().get(), v1::ListGroupsRequest(), &groups)),
                IsOk());
    ASSERT_EQ(groups.groups_size(), 1);
    EXPECT_EQ(groups.groups(0).SerializeAsString(), group.SerializeAsString());
  }

  // Group decisions on either task through random replicas; each task's reward through another.
  const int kDecisions = 30;
  int rewards_t1 = 0, rewards_t2 = 0;
  for (int i = 0; i < kDecisions; ++i) {
    const std::string id = absl::StrCat("g-", i);
    absl::StatusOr<v1::ChooseResponse> c = Choose(Random(), i % 2 == 0 ? "t1" : "t2", id);
    ASSERT_THAT(c, IsOk()) << id;
    EXPECT_EQ(c->group(), "g");
    if (i % 3 != 2) {
      ASSERT_THAT(Reward(Random(), id, 0.3 + 0.02 * i, "t1"), IsOk()) << id;
      ++rewards_t1;
    }
    if (i % 2 == 0) {
      ASSERT_THAT(Reward(Random(), id, 0.6, "t2"), IsOk()) << id;
      ++rewards_t2;
    }
  }
  // A group decision's reward must name the task: the applier's verdict, INVALID_ARGUMENT.
  absl::StatusOr<v1::RewardResponse> unnamed = Reward(Random(), "g-0", 1.0);
  EXPECT_TRUE(absl::IsInvalidArgument(unnamed.status())) << unnamed.status();
  // A task's reward outside its range is refused before publishing, so the corrected retry
  // (same event id and task) is not deduplicated against it.
  absl::StatusOr<v1::RewardResponse> out_of_range = Reward(*replicas_[1], "g-2", 5.0, "t1");
  EXPECT_TRUE(absl::IsInvalidArgument(out_of_range.status())) << out_of_range.status();
  absl::StatusOr<v1::RewardResponse> corrected = Reward(*replicas_[1], "g-2", 0.5, "t1");
  ASSERT_THAT(corrected, IsOk());
  EXPECT_FALSE(corrected->duplicate());
  ++rewards_t1;
  // A second reward for the same task's row: duplicate, through any replica.
  absl::StatusOr<v1::RewardResponse> dup = Reward(*replicas_[2], "g-0", 0.9, "t1");
  ASSERT_THAT(dup, IsOk());
  EXPECT_TRUE(dup->duplicate());
  CatchUpAll();
  for (const char* task : {"t1", "t2"}) {
    SCOPED_TRACE(task);
    ExpectSameArms(task);
    const v1::GetRegretResponse c = ExpectSameCounters(task);
    EXPECT_EQ(c.decisions(), kDecisions);  // every task has a row of every group decision
    EXPECT_EQ(c.rewards_received(), std::string(task) == "t1" ? rewards_t1 : rewards_t2);
  }
  // The diversity report's window is filled by every replica's applier alike.
  for (auto& r : replicas_) {
    v1::GetGroupRequest get;
    get.set_name("g");
    v1::GetGroupResponse resp;
    ASSERT_THAT(ToAbsl(r->stub().GetGroup(MakeContext().get(), get, &resp)), IsOk());
    EXPECT_EQ(resp.diversity().decisions(), kDecisions);
  }

  // A task cannot be deleted while in its group (the applier's refusal); the group is deleted
  // through a third replica; then the task can be.
  v1::DeleteModelRequest del_model;
  del_model.set_name("t2");
  v1::DeleteModelResponse del_model_resp;
  st = ToAbsl(replicas_[0]->stub().DeleteModel(MakeContext().get(), del_model, &del_model_resp));
  EXPECT_TRUE(absl::IsFailedPrecondition(st)) << st;
  v1::DeleteGroupRequest del;
  del.set_name("g");
  v1::DeleteGroupResponse del_resp;
  ASSERT_THAT(ToAbsl(replicas_[2]->stub().DeleteGroup(MakeContext().get(), del, &del_resp)), IsOk());
  EXPECT_TRUE(absl::IsNotFound(
      ToAbsl(replicas_[0]->stub().DeleteGroup(MakeContext().get(), del, &del_resp))));
  // Pending rows of group decisions still take their per-task rewards after the group is gone.
  ASSERT_THAT(Reward(*replicas_[0], "g-1", 0.4, "t2"), IsOk());
  ++rewards_t2;
  // The tasks decide as plain models again.
  absl::StatusOr<v1::ChooseResponse> plain = Choose(*replicas_[1], "t1", "plain-0");
  ASSERT_THAT(plain, IsOk());
  EXPECT_EQ(plain->group(), "");
  ASSERT_THAT(Reward(*replicas_[2], "plain-0", 1.0), IsOk());
  ++rewards_t1;
  CatchUpAll();
  for (auto& r : replicas_) {
    v1::ListGroupsResponse groups;
    ASSERT_THAT(ToAbsl(r->stub().ListGroups(MakeContext().get(), v1::ListGroupsRequest(), &groups)),
                IsOk());
    EXPECT_EQ(groups.groups_size(), 0);
  }
  for (const char* task : {"t1", "t2"}) {
    SCOPED_TRACE(task);
    ExpectSameArms(task);
    const v1::GetRegretResponse c = ExpectSameCounters(task);
    EXPECT_EQ(c.rewards_received(), std::string(task) == "t1" ? rewards_t1 : rewards_t2);
  }
  ASSERT_THAT(ToAbsl(replicas_[1]->stub().DeleteModel(MakeContext().get(), del_model, &del_model_resp)),
              IsOk());
  CatchUpAll();
  for (auto& r : replicas_) EXPECT_TRUE(absl::IsNotFound(GetModel(*r, "t2").status()));
}

}  // namespace
