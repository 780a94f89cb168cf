// server::ModelAdmin through a real BanditCore: create, get, list, update, delete and import,
// each error naming its field and changing nothing, and an import racing readers that fill the
// hot-arm cache: once ImportModel returns, every arm reads the imported posterior.
#include "server/model_admin.h"

#include <atomic>
#include <cmath>
#include <cstdint>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <Eigen/Core>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "absl/strings/str_cat.h"
#include "bandit/posterior.h"
#include "bandit/v1/bandit.pb.h"
#include "server/bandit_core.h"
#include "storage/store.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::HasSubstr;
using ::testutil::BasicSpec;
using ::testutil::IsOk;
using ::testutil::MakeChoose;
using ::testutil::StatusIs;

constexpr int kContextDim = 2;
constexpr int kDim = 1 + kContextDim;

bandit::v1::CreateModelRequest CreateRequest(const bandit::v1::ModelSpec& spec) {
  bandit::v1::CreateModelRequest req;
  *req.mutable_spec() = spec;
  return req;
}
bandit::v1::GetModelRequest GetRequest(const std::string& name) {
  bandit::v1::GetModelRequest req;
  req.set_name(name);
  return req;
}
bandit::v1::UpdateModelRequest UpdateRequest(const bandit::v1::ModelSpec& spec) {
  bandit::v1::UpdateModelRequest req;
  *req.mutable_spec() = spec;
  return req;
}
bandit::v1::DeleteModelRequest DeleteRequest(const std::string& name) {
  bandit::v1::DeleteModelRequest req;
  req.set_name(name);
  return req;
}

// A posterior of the model's dimension trained on a few observations whose rewards depend on
// `salt`, so different salts give different thetas.
bandit::Posterior Trained(double salt) {
  bandit::Posterior p(kDim, bandit::PosteriorOptions{});
  for (int i = 0; i < 4; ++i) {
    Eigen::VectorXd x(kDim);
    x << 1.0, 0.25 * i, -0.5 + 0.1 * i;
    p.Update(x, 0.5 + 0.4 * std::sin(salt + 0.3 * i));
  }
  return p;
}

bandit::v1::ImportModelRequest ImportRequest(const bandit::v1::ModelSpec& spec,
                                             const std::vector<std::string>& arms, double salt,
                                             bool create = false) {
  bandit::v1::ImportModelRequest req;
  req.set_create(create);
  req.mutable_snapshot()->set_format_version(1);
  *req.mutable_snapshot()->mutable_spec() = spec;
  for (size_t i = 0; i < arms.size(); ++i) {
    bandit::v1::ArmSnapshot* a = req.mutable_snapshot()->add_arms();
    a->set_arm_id(arms[i]);
    a->set_posterior(Trained(salt + static_cast<double>(i)).Encode());
  }
  return req;
}

// The theta a snapshot arm decodes to (what the server must serve after the import).
std::vector<double> ThetaOf(const bandit::v1::ArmSnapshot& arm) {
  absl::StatusOr<bandit::Posterior> p = bandit::Posterior::Decode(arm.posterior());
  EXPECT_THAT(p, IsOk());
  if (!p.ok()) return {};
  return std::vector<double>(p->theta().data(), p->theta().data() + p->dim());
}

class ModelAdminTest : public ::testing::Test {
 protected:
  void SetUp() override { ASSERT_THAT(h_.Open(), IsOk()); }

  ModelAdmin& admin() { return h_->admin(); }

  absl::StatusOr<bandit::v1::GetArmResponse> Arm(const std::string& model, const std::string& arm) {
    bandit::v1::GetArmRequest req;
    req.set_model(model);
    req.set_arm_id(arm);
    return h_->reports().GetArm(req);
  }

  std::vector<double> Theta(const std::string& model, const std::string& arm) {
    absl::StatusOr<bandit::v1::GetArmResponse> r = Arm(model, arm);
    EXPECT_THAT(r, IsOk());
    return r.ok() ? std::vector<double>(r->theta().begin(), r->theta().end()) : std::vector<double>{};
  }

  // Chooses among `arms` and rewards the decision with 1.
  void LearnOnce(const std::string& model, std::initializer_list<const char*> arms) {
    bandit::v1::ChooseResponse resp;
    ASSERT_THAT(h_->decisions().Choose(MakeChoose(model, {0.5, 0.5}, arms), &resp), IsOk());
    bandit::v1::RewardRequest reward;
    reward.set_event_id(resp.event_id());
    reward.set_reward(1.0);
    ASSERT_THAT(h_->rewards().Reward(reward), IsOk());
    ASSERT_THAT(h_->Drain(), IsOk());
  }

  testutil::CoreHarness h_;
};

TEST_F(ModelAdminTest, CreateStoresTheSpecWithDefaultsAndGetAddsTheArmCount) {
  absl::StatusOr<bandit::v1::Model> created = admin().CreateModel(CreateRequest(BasicSpec("m")));
  ASSERT_THAT(created, IsOk());
  EXPECT_EQ(created->version(), 1);
  EXPECT_EQ(created->spec().policy(), bandit::v1::LINUCB);
  EXPECT_TRUE(created->spec().has_bias());
  EXPECT_TRUE(created->spec().bias());
  EXPECT_EQ(created->spec().alpha(), 1.0);
  EXPECT_EQ(created->spec().max_candidates(), 1000);
  EXPECT_EQ(created->create_time().seconds(), h_.clock().Now() / 1'000'000);
  EXPECT_EQ(created->update_time().seconds(), created->create_time().seconds());

  LearnOnce("m", {"a"});
  absl::StatusOr<bandit::v1::Model> got = admin().GetModel(GetRequest("m"));
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(got->arm_count(), 1);
  EXPECT_EQ(got->spec().SerializeAsString(), created->spec().SerializeAsString());

  ASSERT_THAT(admin().CreateModel(CreateRequest(BasicSpec("a-first"))), IsOk());
  absl::StatusOr<bandit::v1::ListModelsResponse> list = admin().ListModels();
  ASSERT_THAT(list, IsOk());
  ASSERT_EQ(list->models_size(), 2);
  EXPECT_EQ(list->models(0).spec().name(), "a-first");
  EXPECT_EQ(list->models(1).spec().name(), "m");
  EXPECT_EQ(list->models(1).arm_count(), 1);
}

TEST_F(ModelAdminTest, CreateErrorsNameTheFieldAndStoreNothing) {
  ASSERT_THAT(admin().CreateModel(CreateRequest(BasicSpec("m"))), IsOk());
  EXPECT_THAT(admin().CreateModel(CreateRequest(BasicSpec("m"))),
              StatusIs(absl::StatusCode::kAlreadyExists, HasSubstr("spec.name: model \"m\"")));
  EXPECT_THAT(admin().CreateModel(CreateRequest(BasicSpec("Bad Name"))),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("spec.name")));
  bandit::v1::ModelSpec spec = BasicSpec("n");
  spec.set_alpha(-1);
  EXPECT_THAT(admin().CreateModel(CreateRequest(spec)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("spec.alpha")));
  spec = BasicSpec("n");
  spec.set_ridge_lambda(0);  // an explicit 0 is validated, not defaulted
  EXPECT_THAT(admin().CreateModel(CreateRequest(spec)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("spec.ridge_lambda")));
  // A prior precision this small (or large) would overflow A^-1 x (or lambda + S) on an update.
  for (double lambda : {1e-300, 1e300}) {
    spec = BasicSpec("n");
    spec.set_ridge_lambda(lambda);
    EXPECT_THAT(admin().CreateModel(CreateRequest(spec)),
                StatusIs(absl::StatusCode::kInvalidArgument,
                         HasSubstr("spec.ridge_lambda must be in [1e-100, 1e100]")));
  }
  spec = BasicSpec("n");
  spec.set_default_reward(2.0);
  EXPECT_THAT(admin().CreateModel(CreateRequest(spec)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("spec.default_reward")));
  EXPECT_THAT(admin().GetModel(GetRequest("n")), StatusIs(absl::StatusCode::kNotFound, HasSubstr("name")));
  absl::StatusOr<bandit::v1::ListModelsResponse> list = admin().ListModels();
  ASSERT_THAT(list, IsOk());
  EXPECT_EQ(list->models_size(), 1);
}

TEST_F(ModelAdminTest, GetAndDeleteNameTheField) {
  EXPECT_THAT(admin().GetModel(GetRequest("")), StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("name")));
  EXPECT_THAT(admin().GetModel(GetRequest("nope")),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("name: model \"nope\" not found")));
  EXPECT_THAT(admin().DeleteModel(DeleteRequest("UPPER")),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("name")));
  EXPECT_THAT(admin().DeleteModel(DeleteRequest("nope")),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("nope")));
}

TEST_F(ModelAdminTest, UpdateReplacesMutableFieldsAndRefusesImmutableOnes) {
  ASSERT_THAT(admin().CreateModel(CreateRequest(BasicSpec("m"))), IsOk());
  h_.clock().Advance(5'000'000);
  bandit::v1::ModelSpec spec = BasicSpec("m");
  spec.set_policy(bandit::v1::EPSILON_GREEDY);
  spec.set_epsilon(0.2);
  absl::StatusOr<bandit::v1::Model> updated = admin().UpdateModel(UpdateRequest(spec));
  ASSERT_THAT(updated, IsOk());
  EXPECT_EQ(updated->version(), 2);
  EXPECT_EQ(updated->spec().policy(), bandit::v1::EPSILON_GREEDY);
  EXPECT_EQ(updated->spec().epsilon(), 0.2);
  EXPECT_EQ(updated->update_time().seconds() - updated->create_time().seconds(), 5);
  // Decisions record the version they were made with.
  bandit::v1::ChooseResponse resp;
  ASSERT_THAT(h_->decisions().Choose(MakeChoose("m", {0, 0}, {"a"}), &resp), IsOk());
  EXPECT_EQ(resp.model_version(), 2);

  bandit::v1::ModelSpec immutable = spec;
  immutable.set_context_dim(kContextDim + 1);
  EXPECT_THAT(admin().UpdateModel(UpdateRequest(immutable)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("spec.context_dim cannot change")));
  immutable = spec;
  immutable.set_ridge_lambda(3.0);
  EXPECT_THAT(admin().UpdateModel(UpdateRequest(immutable)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("spec.ridge_lambda cannot change")));
  bandit::v1::ModelSpec invalid = spec;
  invalid.set_epsilon(1.5);
  EXPECT_THAT(admin().UpdateModel(UpdateRequest(invalid)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("epsilon")));
  EXPECT_THAT(admin().UpdateModel(UpdateRequest(BasicSpec("nope"))),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("spec.name: model \"nope\"")));
  EXPECT_THAT(admin().UpdateModel(UpdateRequest(BasicSpec("No!"))),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("spec.name")));

  absl::StatusOr<bandit::v1::Model> got = admin().GetModel(GetRequest("m"));
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(got->version(), 2);
  EXPECT_EQ(got->spec().epsilon(), 0.2);
  // The update survives a restart.
  ASSERT_THAT(h_.Restart(), IsOk());
  got = h_->admin().GetModel(GetRequest("m"));
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(got->version(), 2);
  EXPECT_EQ(got->spec().policy(), bandit::v1::EPSILON_GREEDY);
}

TEST_F(ModelAdminTest, DeleteRemovesTheModelAndARecreatedNameStartsFresh) {
  ASSERT_THAT(admin().CreateModel(CreateRequest(BasicSpec("m"))), IsOk());
  LearnOnce("m", {"a"});
  bandit::v1::ChooseResponse pending;
  ASSERT_THAT(h_->decisions().Choose(MakeChoose("m", {1, 1}, {"a"}), &pending), IsOk());
  ASSERT_THAT(admin().DeleteModel(DeleteRequest("m")), IsOk());

  EXPECT_THAT(admin().GetModel(GetRequest("m")), StatusIs(absl::StatusCode::kNotFound, HasSubstr("m")));
  bandit::v1::ChooseResponse refused;
  EXPECT_THAT(h_->decisions().Choose(MakeChoose("m", {1, 1}, {"a"}), &refused),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("model")));
  // The deleted model's pending decision takes no reward, and its expiry is dropped quietly.
  bandit::v1::RewardRequest reward;
  reward.set_event_id(pending.event_id());
  reward.set_reward(1.0);
  absl::StatusOr<RewardVerdict> v = h_->rewards().Reward(reward);
  ASSERT_THAT(v, IsOk());
  EXPECT_EQ(v->kind, RewardVerdictKind::kUnknown);

  ASSERT_THAT(admin().CreateModel(CreateRequest(BasicSpec("m"))), IsOk());
  ASSERT_THAT(h_.AdvanceAndExpire(61'000'000), IsOk());
  EXPECT_EQ(h_->learner_lag(), 0u);
  absl::StatusOr<bandit::v1::GetArmResponse> arm = Arm("m", "a");
  ASSERT_THAT(arm, IsOk());
  EXPECT_TRUE(arm->at_prior());
  EXPECT_EQ(arm->update_count(), 0);
  absl::StatusOr<bandit::v1::Model> got = admin().GetModel(GetRequest("m"));
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(got->arm_count(), 0);
  EXPECT_EQ(got->version(), 1);
}

TEST_F(ModelAdminTest, ImportCreatesOrReplacesTheArmsItCarries) {
  const bandit::v1::ModelSpec spec = BasicSpec("w");
  EXPECT_THAT(admin().ImportModel(ImportRequest(spec, {"a", "b"}, 0.0)),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("set create")));
  const bandit::v1::ImportModelRequest first = ImportRequest(spec, {"a", "b"}, 0.0, /*create=*/true);
  absl::StatusOr<bandit::v1::ImportModelResponse> created = admin().ImportModel(first);
  ASSERT_THAT(created, IsOk());
  EXPECT_EQ(created->arms_imported(), 2);
  EXPECT_EQ(created->model().version(), 1);
  EXPECT_EQ(Theta("w", "a"), ThetaOf(first.snapshot().arms(0)));
  EXPECT_EQ(Theta("w", "b"), ThetaOf(first.snapshot().arms(1)));

  // Re-import with new posteriors (and a mutable field changed): version + 1.
  bandit::v1::ModelSpec changed = spec;
  changed.set_alpha(0.5);
  const bandit::v1::ImportModelRequest second = ImportRequest(changed, {"a", "b"}, 10.0);
  absl::StatusOr<bandit::v1::ImportModelResponse> replaced = admin().ImportModel(second);
  ASSERT_THAT(replaced, IsOk());
  EXPECT_EQ(replaced->model().version(), 2);
  EXPECT_EQ(replaced->model().spec().alpha(), 0.5);
  EXPECT_NE(ThetaOf(second.snapshot().arms(0)), ThetaOf(first.snapshot().arms(0)));
  EXPECT_EQ(Theta("w", "a"), ThetaOf(second.snapshot().arms(0)));
  EXPECT_EQ(Theta("w", "b"), ThetaOf(second.snapshot().arms(1)));
  absl::StatusOr<bandit::v1::Model> got = admin().GetModel(GetRequest("w"));
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(got->arm_count(), 2);
  // Learning continues from the imported posterior.
  absl::StatusOr<bandit::v1::GetArmResponse> before = Arm("w", "a");
  ASSERT_THAT(before, IsOk());
  LearnOnce("w", {"a"});
  absl::StatusOr<bandit::v1::GetArmResponse> after = Arm("w", "a");
  ASSERT_THAT(after, IsOk());
  EXPECT_EQ(after->update_count(), before->update_count() + 1);
}

TEST_F(ModelAdminTest, ImportErrorsNameTheFieldAndReplaceNothing) {
  const bandit::v1::ModelSpec spec = BasicSpec("w");
  const bandit::v1::ImportModelRequest good = ImportRequest(spec, {"a", "b"}, 0.0, true);
  ASSERT_THAT(admin().ImportModel(good), IsOk());

  bandit::v1::ImportModelRequest req = ImportRequest(spec, {"a", "b"}, 5.0);
  req.mutable_snapshot()->set_format_version(2);
  EXPECT_THAT(admin().ImportModel(req), StatusIs(absl::StatusCode::kInvalidArgument,
                                                 HasSubstr("snapshot.format_version 2")));
  req = ImportRequest(spec, {"a", "b"}, 5.0);
  req.mutable_snapshot()->mutable_spec()->set_ts_scale(-1);
  EXPECT_THAT(admin().ImportModel(req), StatusIs(absl::StatusCode::kInvalidArgument,
                                                 HasSubstr("snapshot.spec.ts_scale")));
  req = ImportRequest(spec, {"a", "b", "a"}, 5.0);
  EXPECT_THAT(admin().ImportModel(req), StatusIs(absl::StatusCode::kInvalidArgument,
                                                 HasSubstr("snapshot.arms[2].arm_id \"a\" is duplicated")));
  req = ImportRequest(spec, {"a", "b"}, 5.0);
  req.mutable_snapshot()->mutable_arms(1)->set_posterior(
      bandit::Posterior(kDim + 1, bandit::PosteriorOptions{}).Encode());
  EXPECT_THAT(admin().ImportModel(req), StatusIs(absl::StatusCode::kInvalidArgument,
                                                 HasSubstr("snapshot.arms[1].posterior has dimension 4")));
  req = ImportRequest(spec, {"a", "b"}, 5.0);
  req.mutable_snapshot()->mutable_arms(0)->set_posterior("garbage");
  EXPECT_THAT(admin().ImportModel(req), StatusIs(absl::StatusCode::kInvalidArgument,
                                                 HasSubstr("snapshot.arms[0].posterior")));
  req = ImportRequest(spec, {"a", "b"}, 5.0);
  req.mutable_snapshot()->mutable_arms(0)->set_posterior(
      bandit::Posterior(kDim, bandit::PosteriorOptions{.ridge_lambda = 3.0}).Encode());
  EXPECT_THAT(admin().ImportModel(req), StatusIs(absl::StatusCode::kInvalidArgument,
                                                 HasSubstr("snapshot.arms[0].posterior was trained")));
  // Finite statistics no learning reaches (S[0][0] = 1e300; learning adds <= ~1e24 per update):
  // refused at the door, before the learner could overflow them.
  req = ImportRequest(spec, {"a", "b"}, 5.0);
  {
    bandit::Posterior huge(kDim, bandit::PosteriorOptions{});
    Eigen::VectorXd x = Eigen::VectorXd::Zero(kDim);
    x(0) = 1e150;
    huge.Update(x, 0.0);
    ASSERT_THAT(bandit::Posterior::Decode(huge.Encode()), IsOk()) << "the decoder accepts it";
    req.mutable_snapshot()->mutable_arms(1)->set_posterior(huge.Encode());
  }
  EXPECT_THAT(admin().ImportModel(req),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("snapshot.arms[1].posterior statistic S[0][0] = 1e+300 exceeds")));
  bandit::v1::ModelSpec immutable = spec;
  immutable.set_bias(false);
  req = ImportRequest(immutable, {}, 5.0);
  EXPECT_THAT(admin().ImportModel(req), StatusIs(absl::StatusCode::kInvalidArgument,
                                                 HasSubstr("spec.bias cannot change")));

  // Nothing was replaced by any of them.
  absl::StatusOr<bandit::v1::Model> got = admin().GetModel(GetRequest("w"));
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(got->version(), 1);
  EXPECT_TRUE(got->spec().bias());
  EXPECT_EQ(Theta("w", "a"), ThetaOf(good.snapshot().arms(0)));
  EXPECT_EQ(Theta("w", "b"), ThetaOf(good.snapshot().arms(1)));
}

// Readers (Choose and GetArm, filling the hot-arm cache from the store) race repeated imports.
// Whatever a reader saw mid-import, the first read after ImportModel returns is the imported
// posterior, and no reader ever sees a posterior that was never imported. The cache is smaller
// than the arms, so readers keep missing and filling from the store: a fill that read the store
// before an import and inserts after it is what this race is about.
TEST_F(ModelAdminTest, ReadsAfterAnImportReturnTheImportedPosteriorNeverAnOlderOne) {
  h_.config().set_arm_cache_capacity(16);  // the minimum: one entry per shard
  ASSERT_THAT(h_.Restart(), IsOk());
  constexpr int kImports = 300;
  const bandit::v1::ModelSpec spec = BasicSpec("hot");
  std::vector<std::string> arms;
  for (int i = 0; i < 24; ++i) arms.push_back(absl::StrCat("a", i));
  std::vector<bandit::v1::ImportModelRequest> imports;
  std::set<std::vector<double>> known;
  for (int i = 0; i <= kImports; ++i) {
    imports.push_back(ImportRequest(spec, arms, 100.0 * i, /*create=*/i == 0));
    for (const auto& a : imports.back().snapshot().arms()) known.insert(ThetaOf(a));
  }
  ASSERT_EQ(known.size(), arms.size() * (kImports + 1)) << "every import must differ";
  ASSERT_THAT(admin().ImportModel(imports[0]), IsOk());

  std::atomic<bool> done{false};
  std::atomic<int64_t> reads{0};
  std::atomic<int64_t> unknown_reads{0};
  auto read_until_done = [&] {
    bandit::v1::ChooseRequest choose = MakeChoose("hot", {0.5, -0.5}, {});
    for (const std::string& a : arms) choose.add_candidates()->set_arm_id(a);
    // Deferred and never activated: the decision reads (and caches) every arm, but is never
    // learned from, so the arms hold exactly what was imported.
    choose.set_defer_learning(true);
    while (!done.load()) {
      bandit::v1::ChooseResponse resp;
      if (!h_->decisions().Choose(choose, &resp).ok()) unknown_reads.fetch_add(1);
      for (const std::string& a : arms) {
        bandit::v1::GetArmRequest req;
        req.set_model("hot");
        req.set_arm_id(a);
        absl::StatusOr<bandit::v1::GetArmResponse> r = h_->reports().GetArm(req);
        if (!r.ok() || !known.contains(std::vector<double>(r->theta().begin(), r->theta().end()))) {
          unknown_reads.fetch_add(1);
        }
        reads.fetch_add(1);
      }
    }
  };
  std::thread reader(read_until_done);
  std::thread second_reader(read_until_done);

  for (int i = 1; i <= kImports && !HasFailure(); ++i) {
    // No ASSERT while the readers run: they must be joined first.
    if (absl::Status s = admin().ImportModel(imports[i]).status(); !s.ok()) {
      ADD_FAILURE() << "import " << i << ": " << s;
      break;
    }
    for (int a = 0; a < static_cast<int>(arms.size()); ++a) {
      EXPECT_EQ(Theta("hot", arms[a]), ThetaOf(imports[i].snapshot().arms(a)))
          << "import " << i << ", arm " << arms[a];
    }
  }
  done = true;
  reader.join();
  second_reader.join();
  ASSERT_THAT(h_->Drain(), IsOk());
  for (int a = 0; a < static_cast<int>(arms.size()); ++a) {
    EXPECT_EQ(Theta("hot", arms[a]), ThetaOf(imports[kImports].snapshot().arms(a)));
  }
  EXPECT_EQ(unknown_reads.load(), 0) << "a reader saw a posterior that was never imported";
  EXPECT_GT(reads.load(), 0);
  RecordProperty("concurrent_reads", static_cast<int>(reads.load()));
  absl::StatusOr<bandit::v1::Model> got = admin().GetModel(GetRequest("hot"));
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(got->version(), kImports + 1);
}

}  // namespace
}  // namespace server

namespace server {
namespace {

// GetModel's arm_count is a stored counter (one point read), so it must track the arms
// actually stored: new arms learned, arms an import adds (not those it replaces), and rows
// written before the counter existed, which the restore counts once.
TEST_F(ModelAdminTest, ArmCountFollowsLearningImportAndRowsWithoutTheCounter) {
  ASSERT_THAT(admin().CreateModel(CreateRequest(BasicSpec("w"))), IsOk());
  LearnOnce("w", {"a", "b", "c"});
  LearnOnce("w", {"a", "b", "c"});
  absl::StatusOr<bandit::v1::Model> got = admin().GetModel(GetRequest("w"));
  ASSERT_THAT(got, IsOk());
  const int64_t learned = got->arm_count();
  EXPECT_GE(learned, 1);
  EXPECT_LE(learned, 3);
  // "a" is stored iff it was chosen; "z1", "z2" are new.
  absl::StatusOr<bandit::v1::GetArmResponse> a = Arm("w", "a");
  ASSERT_THAT(a, IsOk());
  const int64_t expected = learned + 2 + (a->at_prior() ? 1 : 0);
  ASSERT_THAT(admin().ImportModel(ImportRequest(BasicSpec("w"), {"a", "z1", "z2"}, 1.0)), IsOk());
  got = admin().GetModel(GetRequest("w"));
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(got->arm_count(), expected);

  // Strip the counter, as a row written before it existed, and restart: it is recounted.
  h_.Close();
  {
    storage::StoreOptions options;
    options.path = h_.config().data_dir();
    absl::StatusOr<std::unique_ptr<storage::Store>> store = storage::Store::Open(options);
    ASSERT_THAT(store, IsOk());
    absl::StatusOr<std::optional<storage::StoredModel>> m = (*store)->GetModel("w");
    ASSERT_THAT(m, IsOk());
    ASSERT_TRUE(m->has_value());
    const uint64_t id = (*m)->model_id();
    absl::StatusOr<storage::ModelCounters> c = (*store)->GetCounters(id);
    ASSERT_THAT(c, IsOk());
    ASSERT_TRUE(c->has_stored_arms());
    absl::StatusOr<int64_t> scanned = (*store)->CountArms(id);
    ASSERT_THAT(scanned, IsOk());
    EXPECT_EQ(c->stored_arms(), *scanned);
    c->clear_stored_arms();
    storage::Batch batch = (*store)->NewBatch();
    batch.PutCounters(id, *c);
    ASSERT_THAT((*store)->Commit(batch), IsOk());
  }
  ASSERT_THAT(h_.Open(), IsOk());
  got = admin().GetModel(GetRequest("w"));
  ASSERT_THAT(got, IsOk());
  EXPECT_EQ(got->arm_count(), expected);
}

}  // namespace
}  // namespace server
