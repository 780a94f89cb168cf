// Log readers: well-formed rows parse to the right events; every malformed-row class is rejected
// with "file:line: what", or skipped and counted with skip_bad.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "replay/decision_log_reader.h"
#include "replay/dsjson_reader.h"
#include "replay/obd_reader.h"
#include "tests/testutil/status_matchers.h"

namespace bandit::replay {
namespace {

using testing::HasSubstr;
using testutil::IsOk;
using testutil::StatusIs;

std::filesystem::path TempDir() {
  const auto dir = std::filesystem::temp_directory_path() /
                   ("replay_readers_test_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  return dir;
}

std::string WriteFile(const std::string& name, const std::string& text) {
  const auto path = TempDir() / name;
  std::ofstream(path) << text;
  return path.string();
}

// A 3-item OBD-shaped log: 2 user features, 3 affinities.
constexpr char kObdHeader[] =
    ",timestamp,item_id,position,click,propensity_score,user_feature_0,user_feature_1,"
    "user-item_affinity_0,user-item_affinity_1,user-item_affinity_2\n";
constexpr char kItems[] =
    ",item_id,item_feature_0,item_feature_1\n"
    "0,0,-0.5,aaa\n1,1,0.25,bbb\n2,2,1.5,aaa\n";
constexpr char kGoodRow[] = "0,2019-11-24 00:01:03.979311+00:00,2,1,1,0.05,u0a,u1b,0.0,3.0,0.0\n";

std::string WriteObd(const std::string& name, const std::string& rows) {
  WriteFile("item_context.csv", kItems);
  return WriteFile(name, std::string(kObdHeader) + rows);
}

TEST(ObdReaderTest, ParsesRowsIntoEvents) {
  const std::string path = WriteObd(
      "good.csv", std::string(kGoodRow) + "1,2019-11-24 00:02:00+00:00,0,3,0,1e-06,u0b,u1b,1.0,0.0,0.0\n");
  ObdReaderOptions options;
  options.user_feature_dim = 8;
  options.item_category_dim = 4;
  auto reader = ObdReader::Open(path, options);
  ASSERT_THAT(reader.status(), IsOk());
  EXPECT_EQ((*reader)->context_dim(), 8 + 3);
  EXPECT_EQ((*reader)->arm_feature_dim(), 1 + 4);
  LoggedEvent e;
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_EQ(e.num_actions(), 3);
  EXPECT_EQ(e.logged_action(), "2");
  EXPECT_EQ(e.logged_index, 2);
  EXPECT_DOUBLE_EQ(e.propensity, 0.05);
  EXPECT_DOUBLE_EQ(e.reward, 1.0);
  EXPECT_EQ(e.position, 1);
  EXPECT_EQ(e.line, 2);
  // 2019-11-24T00:01:03.979311Z
  EXPECT_NEAR(e.timestamp, 1574553663.979311, 1e-6);
  EXPECT_DOUBLE_EQ(e.context(8 + 1), 3.0);
  // Two one-hot user features hashed into 8 buckets: total absolute mass 2 (or 0 on a
  // cancelling collision).
  EXPECT_LE(e.context.head(8).cwiseAbs().sum(), 2.0);
  EXPECT_DOUBLE_EQ((*e.arm_features)(0, 1), 0.25);
  const auto actions_first = e.actions;
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_DOUBLE_EQ(e.propensity, 1e-6);
  EXPECT_EQ(e.actions.get(), actions_first.get());  // shared, not rebuilt per row
  EXPECT_FALSE(*(*reader)->Next(&e));
  // Rewind replays the same events.
  ASSERT_THAT((*reader)->Rewind(), IsOk());
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_EQ(e.line, 2);
}

TEST(ObdReaderTest, PositionFilterCountsFilteredRows) {
  const std::string path = WriteObd(
      "pos.csv", std::string(kGoodRow) + "1,2019-11-24 00:02:00+00:00,0,3,0,0.5,u0b,u1b,1.0,0.0,0.0\n");
  ObdReaderOptions options;
  options.position = 3;
  auto reader = ObdReader::Open(path, options);
  ASSERT_THAT(reader.status(), IsOk());
  LoggedEvent e;
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_EQ(e.position, 3);
  EXPECT_FALSE(*(*reader)->Next(&e));
  EXPECT_EQ((*reader)->stats().filtered, 1);
}

struct BadRow {
  const char* name;
  const char* row;
  const char* message;
};

class ObdBadRowTest : public testing::TestWithParam<BadRow> {};

TEST_P(ObdBadRowTest, RejectsWithFileAndLine) {
  const BadRow c = GetParam();
  const std::string path = WriteObd("men.csv", std::string(kGoodRow) + c.row + "\n" + kGoodRow);
  auto reader = ObdReader::Open(path, {});
  ASSERT_THAT(reader.status(), IsOk());
  LoggedEvent e;
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_THAT((*reader)->Next(&e).status(),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr(std::string("men.csv:3: ") + c.message)));

  // skip_bad: the bad row is counted and its message kept; the good rows still come through.
  ObdReaderOptions skip;
  skip.read.skip_bad = true;
  auto lenient = ObdReader::Open(path, skip);
  ASSERT_THAT(lenient.status(), IsOk());
  int rows = 0;
  while (*(*lenient)->Next(&e)) ++rows;
  EXPECT_EQ(rows, 2);
  EXPECT_EQ((*lenient)->stats().skipped, 1);
  ASSERT_EQ((*lenient)->stats().messages.size(), 1u);
  EXPECT_THAT((*lenient)->stats().messages[0], HasSubstr("men.csv:3: "));
}

INSTANTIATE_TEST_SUITE_P(
    Rows, ObdBadRowTest,
    testing::Values(
        BadRow{"missing_column", "0,2019-11-24 00:01:03+00:00,2,1,1,0.05,u0a,u1b,0.0,3.0",
               "expected 11 fields, got 10"},
        BadRow{"propensity_above_one", "0,2019-11-24 00:01:03+00:00,2,1,1,1.5,u0a,u1b,0.0,3.0,0.0",
               "propensity_score 1.5 outside (0, 1]"},
        BadRow{"propensity_zero", "0,2019-11-24 00:01:03+00:00,2,1,1,0,u0a,u1b,0.0,3.0,0.0",
               "propensity_score 0 outside (0, 1]"},
        BadRow{"propensity_not_a_number", "0,2019-11-24 00:01:03+00:00,2,1,1,0.0x5,u0a,u1b,0,3,0",
               "propensity_score \"0.0x5\" is not a number"},
        BadRow{"unknown_item", "0,2019-11-24 00:01:03+00:00,7,1,1,0.05,u0a,u1b,0.0,3.0,0.0",
               "unknown item_id 7"},
        BadRow{"bad_item", "0,2019-11-24 00:01:03+00:00,2.5,1,1,0.05,u0a,u1b,0.0,3.0,0.0",
               "item_id \"2.5\" is not an integer"},
        BadRow{"bad_click", "0,2019-11-24 00:01:03+00:00,2,1,2,0.05,u0a,u1b,0.0,3.0,0.0",
               "click \"2\" is not 0 or 1"},
        BadRow{"bad_affinity", "0,2019-11-24 00:01:03+00:00,2,1,1,0.05,u0a,u1b,0.0,nan,0.0",
               "user-item_affinity_1 \"nan\" is not a number"},
        BadRow{"bad_timestamp", "0,yesterday,2,1,1,0.05,u0a,u1b,0.0,3.0,0.0",
               "timestamp \"yesterday\" is not a time"},
        BadRow{"bad_position", "0,2019-11-24 00:01:03+00:00,2,x,1,0.05,u0a,u1b,0.0,3.0,0.0",
               "position \"x\" is not a position"}),
    [](const auto& info) { return std::string(info.param.name); });

TEST(ObdReaderTest, MissingHeaderColumnIsRejectedAtOpen) {
  WriteFile("item_context.csv", kItems);
  const std::string path = WriteFile("nocol.csv", ",timestamp,item_id,position,click\n");
  EXPECT_THAT(ObdReader::Open(path, {}).status(),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("nocol.csv:1: header has no column \"propensity_score\"")));
}

TEST(ObdReaderTest, NoItemContextNeedsNumItems) {
  const auto dir = TempDir() / "noitems";
  std::filesystem::create_directories(dir);
  const std::string path = (dir / "log.csv").string();
  std::ofstream(path) << kObdHeader << kGoodRow;
  EXPECT_THAT(ObdReader::Open(path, {}).status(), StatusIs(absl::StatusCode::kInvalidArgument,
                                                           HasSubstr("num_items")));
  ObdReaderOptions options;
  options.num_items = 3;
  auto reader = ObdReader::Open(path, options);
  ASSERT_THAT(reader.status(), IsOk());
  EXPECT_EQ((*reader)->arm_feature_dim(), 0);
  LoggedEvent e;
  EXPECT_TRUE(*(*reader)->Next(&e));
  EXPECT_EQ(e.arm_features, nullptr);
}

TEST(ObdReaderTest, MissingFileIsNotFound) {
  EXPECT_THAT(ObdReader::Open("/nonexistent/men.csv", {}).status(),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("/nonexistent/men.csv")));
}

constexpr char kDsjsonGood[] =
    R"({"_label_cost":-1,"_label_probability":0.8,"_label_Action":2,"_labelIndex":1,)"
    R"("Timestamp":"2019-11-24T00:01:03.5Z","EventId":"e1","a":[2,1,3],"p":[0.8,0.1,0.1],)"
    R"("c":{"User":{"age":25,"tier":"gold","vip":true},"_multi":[{"I":{"id":"x"}},{"I":{"id":"y"}},)"
    R"({"I":{"id":"z","price":[1.5,2]}}]}})";

TEST(DsjsonReaderTest, ParsesALine) {
  const std::string path = WriteFile("good.json", std::string(kDsjsonGood) + "\n\n");
  auto reader = DsjsonReader::Open(path, {});
  ASSERT_THAT(reader.status(), IsOk());
  LoggedEvent e;
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_EQ(e.num_actions(), 3);
  EXPECT_EQ(e.logged_index, 1);
  EXPECT_EQ(e.logged_action(), "2");
  EXPECT_DOUBLE_EQ(e.propensity, 0.8);
  EXPECT_DOUBLE_EQ(e.reward, 1.0);  // -cost
  EXPECT_EQ(e.event_id, "e1");
  EXPECT_NEAR(e.timestamp, 1574553663.5, 1e-6);
  ASSERT_EQ(e.context.size(), 32);
  // Hashed "User^age" = 25 plus two one-hots: mass 27 unless buckets collide with opposite signs.
  EXPECT_GT(e.context.cwiseAbs().sum(), 0.0);
  ASSERT_NE(e.arm_features, nullptr);
  EXPECT_EQ(e.arm_features->cols(), 3);
  EXPECT_FALSE(*(*reader)->Next(&e));
}

class DsjsonBadLineTest : public testing::TestWithParam<BadRow> {};

TEST_P(DsjsonBadLineTest, RejectsWithFileAndLine) {
  const BadRow c = GetParam();
  const std::string path =
      WriteFile("log.dsjson", std::string(kDsjsonGood) + "\n" + c.row + "\n");
  auto reader = DsjsonReader::Open(path, {});
  ASSERT_THAT(reader.status(), IsOk());
  LoggedEvent e;
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_THAT((*reader)->Next(&e).status(),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr(std::string("log.dsjson:2: ") + c.message)));
}

INSTANTIATE_TEST_SUITE_P(
    Lines, DsjsonBadLineTest,
    testing::Values(
        BadRow{"bad_json", R"({"_label_cost":-1,)", "not valid JSON"},
        BadRow{"missing_cost", R"({"_label_probability":0.5,"_labelIndex":0,"c":{"_multi":[{}]}})",
               "_label_cost missing"},
        BadRow{"probability_zero",
               R"({"_label_cost":0,"_label_probability":0,"_labelIndex":0,"c":{"_multi":[{}]}})",
               "_label_probability 0 outside (0, 1]"},
        BadRow{"probability_above_one",
               R"({"_label_cost":0,"_label_probability":1.5,"_labelIndex":0,"c":{"_multi":[{}]}})",
               "_label_probability 1.5 outside (0, 1]"},
        BadRow{"unknown_action",
               R"({"_label_cost":0,"_label_probability":0.5,"_label_Action":3,"c":{"_multi":[{},{}]}})",
               "unknown action"},
        BadRow{"index_disagrees",
               R"({"_label_cost":0,"_label_probability":0.5,"_labelIndex":0,"_label_Action":2,"c":{"_multi":[{},{}]}})",
               "_labelIndex 0 disagrees with _label_Action 2"},
        BadRow{"no_context", R"({"_label_cost":0,"_label_probability":0.5,"_labelIndex":0})",
               "c (the context) missing"},
        BadRow{"label_action_int64_min",
               R"({"_label_cost":0,"_label_probability":0.5,"_label_Action":-9223372036854775808,"c":{"_multi":[{}]}})",
               "unknown action"},
        BadRow{"cost_string",
               R"({"_label_cost":"x","_label_probability":0.5,"_labelIndex":0,"c":{"_multi":[{}]}})",
               "_label_cost missing or not a number"}),
    [](const auto& info) { return std::string(info.param.name); });

constexpr char kDecisionCamel[] =
    R"({"model":"m","eventId":"e1","decisionTime":"2024-01-02T03:04:05.250Z","context":[1,2.5],)"
    R"("candidateArms":["a","b"],"armFeatures":[0.1,0.2,0.3,0.4],"chosenIndex":1,"chosenArm":"b",)"
    R"("propensity":0.25,"policy":"LINUCB","modelVersion":"3","reward":1,"outcome":"REWARDED"})";
constexpr char kDecisionSnake[] =
    R"({"model":"m","event_id":"e2","context":[0,"1.5"],"candidate_arms":["a","b"],)"
    R"("arm_features":[1,2,3,4],"propensity":"0.5"})";

TEST(DecisionLogReaderTest, ParsesCamelAndSnakeCase) {
  const std::string path =
      WriteFile("decisions.jsonl", std::string(kDecisionCamel) + "\n" + kDecisionSnake + "\n");
  auto reader = DecisionLogReader::Open(path, {});
  ASSERT_THAT(reader.status(), IsOk());
  EXPECT_EQ((*reader)->context_dim(), 2);
  EXPECT_EQ((*reader)->arm_feature_dim(), 2);
  LoggedEvent e;
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_EQ(e.event_id, "e1");
  EXPECT_EQ(e.logged_action(), "b");
  EXPECT_DOUBLE_EQ(e.propensity, 0.25);
  EXPECT_DOUBLE_EQ(e.reward, 1.0);
  EXPECT_DOUBLE_EQ(e.context(1), 2.5);
  EXPECT_DOUBLE_EQ((*e.arm_features)(0, 1), 0.3);  // candidate-major: candidate 1, feature 0
  EXPECT_NEAR(e.timestamp, 1704164645.25, 1e-6);
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_EQ(e.event_id, "e2");
  EXPECT_EQ(e.logged_index, 0);      // proto3 default
  EXPECT_DOUBLE_EQ(e.reward, 0.0);   // proto3 default
  EXPECT_DOUBLE_EQ(e.context(1), 1.5);
  EXPECT_FALSE(*(*reader)->Next(&e));
}

class DecisionLogBadLineTest : public testing::TestWithParam<BadRow> {};

TEST_P(DecisionLogBadLineTest, RejectsWithFileAndLine) {
  const BadRow c = GetParam();
  const std::string path =
      WriteFile("export.jsonl", std::string(kDecisionCamel) + "\n" + c.row + "\n");
  auto reader = DecisionLogReader::Open(path, {});
  ASSERT_THAT(reader.status(), IsOk());
  LoggedEvent e;
  ASSERT_TRUE(*(*reader)->Next(&e));
  EXPECT_THAT((*reader)->Next(&e).status(),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr(std::string("export.jsonl:2: ") + c.message)));
}

INSTANTIATE_TEST_SUITE_P(
    Lines, DecisionLogBadLineTest,
    testing::Values(
        BadRow{"bad_json", "{\"model\":", "not valid JSON"},
        BadRow{"no_propensity", R"({"context":[1,2],"candidateArms":["a"],"armFeatures":[1,2]})",
               "propensity missing"},
        BadRow{"propensity_above_one",
               R"({"context":[1,2],"candidateArms":["a"],"armFeatures":[1,2],"propensity":2})",
               "propensity 2 outside (0, 1]"},
        BadRow{"propensity_nan",
               R"({"context":[1,2],"candidateArms":["a"],"armFeatures":[1,2],"propensity":"NaN"})",
               "propensity \"NaN\" is not a number"},
        BadRow{"unknown_action",
               R"({"context":[1,2],"candidateArms":["a"],"armFeatures":[1,2],"chosenIndex":3,"propensity":1})",
               "unknown action: chosenIndex 3"},
        BadRow{"chosen_arm_mismatch",
               R"({"context":[1,2],"candidateArms":["a"],"armFeatures":[1,2],"chosenArm":"z","propensity":1})",
               "chosenArm \"z\" is not candidateArms[0]"},
        BadRow{"context_dim_changes",
               R"({"context":[1],"candidateArms":["a"],"armFeatures":[1,2],"propensity":1})",
               "context has 1 values, expected 2"},
        BadRow{"no_candidates", R"({"context":[1,2],"propensity":1})",
               "candidateArms missing or empty"}),
    [](const auto& info) { return std::string(info.param.name); });

}  // namespace
}  // namespace bandit::replay
