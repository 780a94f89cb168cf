// `banditctl simulate --env=multitask`'s library half: the --json schema, the plot, option
// validation, and that threads do not change the result. Tiny runs (T = 3, K = 5, 200 rounds,
// 4 seeds): the figures themselves are tested in tests/bandit/multitask_simulator_test.cc.
#include "replay/simulate_multitask.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <string>

#include "tests/testutil/status_matchers.h"

namespace bandit::replay {
namespace {

using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

MultitaskSimulateOptions Tiny() {
  MultitaskSimulateOptions o;
  o.tasks = 3;
  o.arms = 5;
  o.dim = 3;
  o.rounds = 200;
  o.seeds = 4;
  o.fresh_contexts = 100;
  return o;
}

TEST(MultitaskSimulateTest, JsonHasOneEntryPerStrategyAndDataSharingWithTheIssuesFields) {
  MultitaskSimulateOptions o = Tiny();
  o.task_set = TaskSet::kSimilar;
  o.json = true;
  std::ostringstream out;
  ASSERT_THAT(RunMultitaskSimulation(o, out), IsOk());
  const nlohmann::json j = nlohmann::json::parse(out.str());
  ASSERT_TRUE(j.contains("strategies"));
  ASSERT_TRUE(j["strategies"].is_array());
  ASSERT_EQ(j["strategies"].size(), 8u);
  std::set<std::pair<std::string, bool>> seen;
  for (const nlohmann::json& s : j["strategies"]) {
    ASSERT_TRUE(s["name"].is_string());
    ASSERT_TRUE(s["task_set"].is_string());
    ASSERT_TRUE(s["data_sharing"].is_boolean());
    for (const char* f : {"regret_mean", "regret_lo", "regret_hi", "final_suboptimality_mean"}) {
      ASSERT_TRUE(s[f].is_number()) << f;
    }
    EXPECT_EQ(s["task_set"], "similar");
    EXPECT_LE(s["regret_lo"].get<double>(), s["regret_mean"].get<double>());
    EXPECT_LE(s["regret_mean"].get<double>(), s["regret_hi"].get<double>());
    EXPECT_LT(s["regret_lo"].get<double>(), s["regret_hi"].get<double>());  // 4 seeds differ
    EXPECT_GT(s["regret_mean"].get<double>(), 0.0);
    EXPECT_GE(s["final_suboptimality_mean"].get<double>(), 0.0);
    EXPECT_EQ(s["regret_per_seed"].size(), 4u);
    seen.insert({s["name"].get<std::string>(), s["data_sharing"].get<bool>()});
  }
  for (const char* name :
       {"independent_egreedy", "shared_egreedy", "independent_linucb", "shared_linucb"}) {
    EXPECT_TRUE(seen.count({name, false}) && seen.count({name, true})) << name;
  }
  // 4 data-sharing effects (one per strategy) and 4 policy-sharing effects.
  ASSERT_EQ(j["effects"].size(), 8u);
  EXPECT_EQ(j["effects"][0]["mechanism"], "data_sharing");
  EXPECT_TRUE(j["effects"][0]["regret_reduction_lo"].is_number());
  EXPECT_EQ(j["tasks"], 3);
  EXPECT_EQ(j["seeds"], 4);
}

TEST(MultitaskSimulateTest, ColdTasksAddTheirOwnRegretFields) {
  MultitaskSimulateOptions o = Tiny();
  o.json = true;
  o.cold_tasks = 1;
  o.cold_start_round = 100;
  o.strategies = {"shared_egreedy"};
  o.data_sharing = {true};
  std::ostringstream out;
  ASSERT_THAT(RunMultitaskSimulation(o, out), IsOk());
  const nlohmann::json j = nlohmann::json::parse(out.str());
  ASSERT_EQ(j["strategies"].size(), 1u);
  EXPECT_TRUE(j["strategies"][0]["cold_regret_mean"].is_number());
  EXPECT_LT(j["strategies"][0]["cold_regret_mean"].get<double>(),
            j["strategies"][0]["regret_mean"].get<double>());
}

TEST(MultitaskSimulateTest, ThreadsGiveTheSameResultAsOne) {
  MultitaskSimulateOptions o = Tiny();
  o.strategies = {"independent_linucb", "shared_egreedy"};
  auto serial = RunMultitaskStudy(o);
  o.threads = 3;
  auto parallel = RunMultitaskStudy(o);
  ASSERT_THAT(serial.status(), IsOk());
  ASSERT_THAT(parallel.status(), IsOk());
  ASSERT_EQ(serial->size(), parallel->size());
  for (size_t i = 0; i < serial->size(); ++i) {
    EXPECT_EQ((*serial)[i].regret, (*parallel)[i].regret);
    EXPECT_EQ((*serial)[i].final_suboptimality, (*parallel)[i].final_suboptimality);
    EXPECT_EQ((*serial)[i].mean_regret_at, (*parallel)[i].mean_regret_at);
  }
}

TEST(MultitaskSimulateTest, TableAndPlotNameEveryStrategy) {
  MultitaskSimulateOptions o = Tiny();
  o.plot_path =
      (std::filesystem::temp_directory_path() / ("multitask_" + std::to_string(getpid()) + ".svg"))
          .string();
  std::ostringstream out;
  ASSERT_THAT(RunMultitaskSimulation(o, out), IsOk());
  EXPECT_THAT(out.str(), HasSubstr("shared_linucb +data"));
  EXPECT_THAT(out.str(), HasSubstr("policy_sharing"));
  std::ifstream in(o.plot_path);
  const std::string svg((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::filesystem::remove(o.plot_path);
  EXPECT_THAT(svg, HasSubstr("<svg"));
  EXPECT_THAT(svg, HasSubstr("independent_egreedy +data"));
}

TEST(MultitaskSimulateTest, RejectsBadOptionsNamingTheField) {
  MultitaskSimulateOptions o = Tiny();
  o.strategies = {"shared_softmax"};
  EXPECT_THAT(ValidateMultitaskSimulateOptions(o),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("strategies")));
  o = Tiny();
  o.seeds = 0;
  EXPECT_THAT(ValidateMultitaskSimulateOptions(o),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("seeds")));
  o = Tiny();
  o.similarity = -0.1;
  EXPECT_THAT(ValidateMultitaskSimulateOptions(o),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("similarity")));
  o = Tiny();
  o.alpha = -1;
  EXPECT_THAT(ValidateMultitaskSimulateOptions(o),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("alpha")));
  o = Tiny();
  o.cold_tasks = 3;
  EXPECT_THAT(ValidateMultitaskSimulateOptions(o),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("cold_tasks")));
}

}  // namespace
}  // namespace bandit::replay
