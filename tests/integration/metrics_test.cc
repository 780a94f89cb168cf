// The Prometheus endpoint of a real server: it binds the configured address (port 0 here,
// announced through --metrics_port_file), its exposition passes Debian's `promtool check
// metrics`, and its counters move exactly as calls are made (N Chooses: decisions and the
// per-RPC OK counter move by N; a bad request: the INVALID_ARGUMENT-labelled counter moves by
// one; rewards by verdict; the regret estimate lies within its interval).
#include <arpa/inet.h>
#include <civetweb.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace v1 = ::bandit::v1;
using ::testing::_;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr char kPromtool[] = "/usr/bin/promtool";

// One GET over a fresh loopback connection; the body, or an error naming what failed.
absl::StatusOr<std::string> HttpGet(const std::string& host_port, const std::string& path) {
  const size_t colon = host_port.rfind(':');
  int port = 0;
  if (colon == std::string::npos || !absl::SimpleAtoi(host_port.substr(colon + 1), &port)) {
    return absl::InvalidArgumentError("bad address " + host_port);
  }
  // "[v6]:port" or "v4:port".
  const bool v6 = host_port.front() == '[';
  const std::string host =
      v6 ? host_port.substr(1, colon - 2) : host_port.substr(0, colon);
  const int fd = ::socket(v6 ? AF_INET6 : AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return absl::InternalError("socket");
  sockaddr_storage storage{};
  socklen_t len = 0;
  if (v6) {
    auto* addr = reinterpret_cast<sockaddr_in6*>(&storage);
    addr->sin6_family = AF_INET6;
    addr->sin6_port = htons(static_cast<uint16_t>(port));
    ::inet_pton(AF_INET6, host.c_str(), &addr->sin6_addr);
    len = sizeof(*addr);
  } else {
    auto* addr = reinterpret_cast<sockaddr_in*>(&storage);
    addr->sin_family = AF_INET;
    addr->sin_port = htons(static_cast<uint16_t>(port));
    ::inet_pton(AF_INET, host.c_str(), &addr->sin_addr);
    len = sizeof(*addr);
  }
  // A hung server fails the test instead of blocking it.
  timeval tv{30, 0};
  ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
  if (::connect(fd, reinterpret_cast<sockaddr*>(&storage), len) != 0) {
    ::close(fd);
    return absl::UnavailableError("connect " + host_port);
  }
  const std::string req = "GET " + path + " HTTP/1.0\r\nHost: " + host_port + "\r\n\r\n";
  if (::send(fd, req.data(), req.size(), MSG_NOSIGNAL) != static_cast<ssize_t>(req.size())) {
    ::close(fd);
    return absl::UnavailableError("send");
  }
  std::string resp;
  char buf[8192];
  for (ssize_t n; (n = ::recv(fd, buf, sizeof(buf), 0)) > 0;) resp.append(buf, n);
  ::close(fd);
  const size_t body = resp.find("\r\n\r\n");
  if (resp.rfind("HTTP/1.1 200", 0) != 0 && resp.rfind("HTTP/1.0 200", 0) != 0) {
    return absl::UnavailableError("GET " + path + " answered: " + resp.substr(0, 200));
  }
  if (body == std::string::npos) return absl::DataLossError("no HTTP body");
  return resp.substr(body + 4);
}

// A parsed exposition: one value per series, keyed by the metric name and its sorted labels.
class Exposition {
 public:
  explicit Exposition(const std::string& text) : text_(text) {
    for (absl::string_view line : absl::StrSplit(text, '\n', absl::SkipEmpty())) {
      if (line.front() == '#') continue;
      const size_t space = line.rfind(' ');
      if (space == absl::string_view::npos) continue;
      double value = 0;
      if (!absl::SimpleAtod(line.substr(space + 1), &value)) continue;
      absl::string_view series = line.substr(0, space);
      std::string name(series.substr(0, series.find('{')));
      std::map<std::string, std::string> labels;
      if (const size_t brace = series.find('{'); brace != absl::string_view::npos) {
        absl::string_view inside = series.substr(brace + 1, series.size() - brace - 2);
        // Label values here hold no commas or quotes (model names, codes, methods).
        for (absl::string_view kv : absl::StrSplit(inside, ',', absl::SkipEmpty())) {
          const size_t eq = kv.find('=');
          labels[std::string(kv.substr(0, eq))] =
              std::string(absl::StripSuffix(absl::StripPrefix(kv.substr(eq + 1), "\""), "\""));
        }
      }
      samples_.push_back({std::move(name), std::move(labels), value});
    }
  }
  // The value of the one series of `name` whose labels include `labels`; nullopt when none.
  std::optional<double> Get(const std::string& name,
                            const std::map<std::string, std::string>& labels = {}) const {
    for (const Sample& s : samples_) {
      if (s.name != name) continue;
      bool match = true;
      for (const auto& [k, v] : labels) {
        auto it = s.labels.find(k);
        match = match && it != s.labels.end() && it->second == v;
      }
      if (match) return s.value;
    }
    return std::nullopt;
  }
  // Get, with 0 for an absent series (a counter not yet created).
  double Value(const std::string& name,
               const std::map<std::string, std::string>& labels = {}) const {
    return Get(name, labels).value_or(0.0);
  }
  const std::string& text() const { return text_; }

 private:
  struct Sample {
    std::string name;
    std::map<std::string, std::string> labels;
    double value;
  };
  std::string text_;
  std::vector<Sample> samples_;
};

// Runs `cmd` through the shell; its exit status and combined output.
std::pair<int, std::string> RunCommand(const std::string& cmd) {
  FILE* p = ::popen((cmd + " 2>&1").c_str(), "r");
  if (p == nullptr) return {-1, "popen failed"};
  std::string out;
  char buf[4096];
  for (size_t n; (n = std::fread(buf, 1, sizeof(buf), p)) > 0;) out.append(buf, n);
  const int status = ::pclose(p);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
}

std::map<std::string, std::string> Rpc(const std::string& method, const std::string& code) {
  return {
      {"grpc_service", "bandit.v1.BanditService"}, {"grpc_method", method}, {"grpc_code", code}};
}

class MetricsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/bandit_metrics_test_XXXXXX";
    ASSERT_NE(::mkdtemp(tmpl), nullptr);
    dir_ = tmpl;
    ServerOptions options;
    // One RewardStream at most, so that a test can make the server shed a call.
    options.extra_flags = {"--metrics_address=127.0.0.1:0",
                           "--metrics_port_file=" + dir_ + "/metrics_port",
                           "--max_reward_streams=1"};
    auto server = ServerHarness::Start(options);
    if (!server.ok() && server.status().code() == absl::StatusCode::kFailedPrecondition) {
      GTEST_SKIP() << server.status().ToString();
    }
    ASSERT_THAT(server.status(), IsOk());
    server_ = *std::move(server);
    // The server writes the metrics port file before the gRPC port file the harness waited on.
    std::ifstream in(dir_ + "/metrics_port");
    ASSERT_TRUE(std::getline(in, metrics_address_)) << "no " << dir_ << "/metrics_port";
  }
  void TearDown() override {
    server_.reset();
    std::error_code ignored;
    std::filesystem::remove_all(dir_, ignored);
  }

  Exposition Scrape() {
    absl::StatusOr<std::string> body = HttpGet(metrics_address_, "/metrics");
    EXPECT_THAT(body.status(), IsOk()) << server_->LogTail();
    return Exposition(body.value_or(""));
  }

  void CreateModel(const std::string& name) {
    v1::CreateModelRequest req;
    v1::ModelSpec* spec = req.mutable_spec();
    spec->set_name(name);
    spec->set_policy(v1::LINUCB);
    spec->set_context_dim(2);
    spec->mutable_reward_window()->set_seconds(600);  // nothing expires during the test
    spec->set_seed(7);
    v1::Model resp;
    ASSERT_THAT(ToAbsl(server_->stub().CreateModel(MakeContext().get(), req, &resp)), IsOk());
  }
  absl::StatusOr<v1::ChooseResponse> Choose(const std::string& model, int i) {
    v1::ChooseRequest req;
    req.set_model(model);
    req.mutable_context()->add_dense(0.1 * i);
    req.mutable_context()->add_dense(1.0);
    req.add_candidates()->set_arm_id("a");
    req.add_candidates()->set_arm_id("b");
    v1::ChooseResponse resp;
    absl::Status s = ToAbsl(server_->stub().Choose(MakeContext().get(), req, &resp));
    if (!s.ok()) return s;
    return resp;
  }
  absl::Status Reward(const std::string& event_id, double reward) {
    v1::RewardRequest req;
    req.set_event_id(event_id);
    req.set_reward(reward);
    v1::RewardResponse resp;
    return ToAbsl(server_->stub().Reward(MakeContext().get(), req, &resp));
  }

  std::string dir_;
  std::unique_ptr<ServerHarness> server_;
  std::string metrics_address_;
};

TEST_F(MetricsTest, ServesOnlyTheConfiguredLoopbackAddress) {
  EXPECT_EQ(metrics_address_.rfind("127.0.0.1:", 0), 0u) << metrics_address_;
  absl::StatusOr<std::string> missing = HttpGet(metrics_address_, "/nope");
  EXPECT_THAT(missing.status(), StatusIs(absl::StatusCode::kUnavailable, _));
}

TEST_F(MetricsTest, ExpositionPassesPromtool) {
  CreateModel("ads");
  for (int i = 0; i < 5; ++i) {
    absl::StatusOr<v1::ChooseResponse> r = Choose("ads", i);
    ASSERT_THAT(r.status(), IsOk());
    ASSERT_THAT(Reward(r->event_id(), 1.0), IsOk());
  }
  EXPECT_THAT(Choose("", 0).status(), StatusIs(absl::StatusCode::kInvalidArgument, _));
  const Exposition e = Scrape();
  // Every family this server promises is there (deploy/README.md, "Metrics").
  for (const char* name : {"grpc_server_handled_total",
                           "grpc_server_handling_seconds_bucket",
                           "bandit_decisions_total",
                           "bandit_rewards_total",
                           "bandit_activations_total",
                           "bandit_errors_total",
                           "bandit_learner_lag_events",
                           "bandit_learner_lag_seconds_count",
                           "bandit_arm_cache_entries",
                           "bandit_arm_cache_lookups_total",
                           "bandit_arm_cache_hit_ratio",
                           "bandit_model_decisions_total",
                           "bandit_model_rewards_total",
                           "bandit_model_dropped_decisions_total",
                           "bandit_pending_decisions",
                           "bandit_regret_cumulative",
                           "bandit_regret_cumulative_interval",
                           "bandit_regret_recent_rate",
                           "bandit_regret_recent_rate_interval",
                           "bandit_rocksdb_live_data_bytes",
                           "bandit_rocksdb_sst_files_bytes",
                           "bandit_rocksdb_memtable_bytes",
                           "bandit_rocksdb_pending_compaction_bytes",
                           "bandit_rocksdb_writes_stopped",
                           "bandit_rocksdb_write_stalls_total",
                           "bandit_storage_resumes_total",
                           "bandit_admission_in_flight",
                           "bandit_admission_limit",
                           "bandit_admission_shed_total",
                           "bandit_admission_refused_draining_total"}) {
    EXPECT_TRUE(e.Get(name).has_value()) << name << " missing from\n" << e.text();
  }
  if (::access(kPromtool, X_OK) != 0) {
    GTEST_SKIP() << kPromtool << " not installed (Debian package prometheus): lint skipped";
  }
  const std::string file = dir_ + "/exposition.txt";
  std::ofstream(file) << e.text();
  const auto [status, out] = RunCommand(std::string(kPromtool) + " check metrics < " + file);
  EXPECT_EQ(status, 0) << "promtool check metrics:\n" << out << "\non:\n" << e.text();
}

// The shipped Grafana dashboard queries only metrics this server exports, its PromQL parses
// (promtool check rules on the queries as recording rules), and it has the regret panel with
// the interval.
TEST_F(MetricsTest, GrafanaDashboardQueriesExportedMetrics) {
  std::ifstream in(std::string(BANDIT_SOURCE_DIR) + "/deploy/grafana/bandit-dashboard.json");
  ASSERT_TRUE(in) << "deploy/grafana/bandit-dashboard.json missing";
  const nlohmann::json dash = nlohmann::json::parse(in);
  std::vector<std::string> exprs;
  bool regret_with_interval = false;
  for (const auto& panel : dash.at("panels")) {
    std::string joined;
    for (const auto& t : panel.value("targets", nlohmann::json::array())) {
      exprs.push_back(t.at("expr").get<std::string>());
      joined += exprs.back() + "\n";
    }
    regret_with_interval |= joined.find("bandit_regret_cumulative{") != std::string::npos &&
                            joined.find("bandit_regret_cumulative_interval{") != std::string::npos;
  }
  EXPECT_TRUE(regret_with_interval) << "no panel plots the regret estimate with its interval";
  ASSERT_FALSE(exprs.empty());

  CreateModel("ads");
  ASSERT_THAT(Choose("ads", 0).status(), IsOk());
  const Exposition e = Scrape();
  const std::regex name_re("\\b(bandit|grpc_server)_[a-z_]+\\b");
  std::set<std::string> names;
  for (const std::string& expr : exprs) {
    for (std::sregex_iterator it(expr.begin(), expr.end(), name_re), end; it != end; ++it) {
      names.insert(it->str());
    }
  }
  for (const std::string& name : names) {
    EXPECT_TRUE(e.Get(name).has_value())
        << "the dashboard queries " << name << ", which the server does not export";
  }
  if (::access(kPromtool, X_OK) != 0) GTEST_SKIP() << kPromtool << " not installed";
  const std::string rules = dir_ + "/dashboard_rules.yml";
  {
    std::ofstream out(rules);
    out << "groups:\n- name: dashboard\n  rules:\n";
    for (size_t i = 0; i < exprs.size(); ++i) {
      std::string q = exprs[i];
      for (const auto& [var, value] : std::vector<std::pair<std::string, std::string>>{
               {"$__rate_interval", "5m"}, {"$instance", ".*"}, {"$model", ".*"}}) {
        for (size_t at; (at = q.find(var)) != std::string::npos;) q.replace(at, var.size(), value);
      }
      out << "  - record: dashboard:query" << i << "\n    expr: " << nlohmann::json(q).dump()
          << "\n";
    }
  }
  const auto [status, out] = RunCommand(std::string(kPromtool) + " check rules " + rules);
  EXPECT_EQ(status, 0) << out;
}

TEST_F(MetricsTest, ChooseMovesDecisionsAndItsRpcCounterByN) {
  CreateModel("ads");
  const Exposition before = Scrape();
  constexpr int kN = 7;
  for (int i = 0; i < kN; ++i) ASSERT_THAT(Choose("ads", i).status(), IsOk());
  const Exposition after = Scrape();
  EXPECT_EQ(after.Value("bandit_decisions_total") - before.Value("bandit_decisions_total"), kN);
  EXPECT_EQ(after.Value("grpc_server_handled_total", Rpc("Choose", "OK")) -
                before.Value("grpc_server_handled_total", Rpc("Choose", "OK")),
            kN);
  EXPECT_EQ(after.Value("bandit_model_decisions_total", {{"model", "ads"}}), kN);
  // Every call landed in the latency histogram, in some bucket at or below +Inf.
  const std::map<std::string, std::string> choose = {{"grpc_method", "Choose"}};
  EXPECT_EQ(after.Value("grpc_server_handling_seconds_count", choose) -
                before.Value("grpc_server_handling_seconds_count", choose),
            kN);
  // Nothing was rewarded and no window ended: every decision is pending.
  EXPECT_EQ(after.Value("bandit_pending_decisions", {{"model", "ads"}}), kN);
}

TEST_F(MetricsTest, BadRequestMovesTheInvalidArgumentCounter) {
  CreateModel("ads");
  ASSERT_THAT(Choose("ads", 0).status(), IsOk());  // creates the Choose series
  const Exposition before = Scrape();
  EXPECT_THAT(Choose("", 0).status(), StatusIs(absl::StatusCode::kInvalidArgument, _));
  const Exposition after = Scrape();
  EXPECT_EQ(after.Value("grpc_server_handled_total", Rpc("Choose", "INVALID_ARGUMENT")) -
                before.Value("grpc_server_handled_total", Rpc("Choose", "INVALID_ARGUMENT")),
            1);
  EXPECT_EQ(after.Value("grpc_server_handled_total", Rpc("Choose", "OK")),
            before.Value("grpc_server_handled_total", Rpc("Choose", "OK")));
  EXPECT_EQ(after.Value("bandit_decisions_total"), before.Value("bandit_decisions_total"));
}

TEST_F(MetricsTest, RewardsAreCountedByVerdict) {
  CreateModel("ads");
  absl::StatusOr<v1::ChooseResponse> a = Choose("ads", 1);
  absl::StatusOr<v1::ChooseResponse> b = Choose("ads", 2);
  ASSERT_THAT(a.status(), IsOk());
  ASSERT_THAT(b.status(), IsOk());
  ASSERT_THAT(Reward(a->event_id(), 1.0), IsOk());
  ASSERT_THAT(Reward(b->event_id(), 0.0), IsOk());
  ASSERT_THAT(Reward(a->event_id(), 1.0), IsOk());  // duplicate: OK, counted as such
  EXPECT_THAT(Reward("never-chosen", 1.0), StatusIs(absl::StatusCode::kNotFound, _));
  EXPECT_THAT(Reward("", 1.0), StatusIs(absl::StatusCode::kInvalidArgument, _));
  const Exposition e = Scrape();
  EXPECT_EQ(e.Value("bandit_rewards_total", {{"verdict", "accepted"}}), 2);
  EXPECT_EQ(e.Value("bandit_rewards_total", {{"verdict", "duplicate"}}), 1);
  EXPECT_EQ(e.Value("bandit_rewards_total", {{"verdict", "unknown"}}), 1);
  EXPECT_EQ(e.Value("bandit_rewards_total", {{"verdict", "invalid"}}), 1);
  EXPECT_EQ(e.Value("bandit_rewards_total", {{"verdict", "late"}}), 0);
  EXPECT_EQ(e.Value("grpc_server_handled_total", Rpc("Reward", "OK")), 3);
  EXPECT_EQ(e.Value("grpc_server_handled_total", Rpc("Reward", "NOT_FOUND")), 1);
  EXPECT_EQ(e.Value("bandit_model_rewards_total", {{"model", "ads"}, {"verdict", "duplicate"}}), 1);
}

TEST_F(MetricsTest, LearnedRewardsAndRegretIntervalAppearOnceApplied) {
  CreateModel("ads");
  constexpr int kN = 20;
  for (int i = 0; i < kN; ++i) {
    absl::StatusOr<v1::ChooseResponse> r = Choose("ads", i);
    ASSERT_THAT(r.status(), IsOk());
    ASSERT_THAT(Reward(r->event_id(), r->arm_id() == "a" ? 1.0 : 0.0), IsOk());
  }
  // The metrics read what GetRegret reports; wait for the learner through it.
  ASSERT_THAT(
      WaitForRegret(*server_, "ads", "all rewards learned",
                    [&](const v1::GetRegretResponse& r) { return r.rewards_received() == kN; })
          .status(),
      IsOk());
  const Exposition e = Scrape();
  EXPECT_EQ(e.Value("bandit_model_rewards_total", {{"model", "ads"}, {"verdict", "accepted"}}), kN);
  EXPECT_EQ(e.Value("bandit_pending_decisions", {{"model", "ads"}}), 0);
  EXPECT_EQ(e.Value("bandit_learner_lag_seconds_count"), kN);
  const double lo =
      e.Value("bandit_regret_cumulative_interval", {{"model", "ads"}, {"bound", "lower"}});
  const double hi =
      e.Value("bandit_regret_cumulative_interval", {{"model", "ads"}, {"bound", "upper"}});
  const std::optional<double> est = e.Get("bandit_regret_cumulative", {{"model", "ads"}});
  ASSERT_TRUE(est.has_value()) << e.text();
  EXPECT_LE(lo, *est);
  EXPECT_LE(*est, hi);
  EXPECT_GT(e.Value("bandit_arm_cache_lookups_total", {{"result", "hit"}}) +
                e.Value("bandit_arm_cache_lookups_total", {{"result", "miss"}}),
            0);
}

// A call refused by admission moves its class's shed counter by exactly one (and no other), the
// in-flight gauge shows the call holding the slot, and the exposition still passes promtool.
TEST_F(MetricsTest, AShedCallMovesItsClassShedCounterByOne) {
  CreateModel("ads");
  absl::StatusOr<v1::ChooseResponse> d = Choose("ads", 0);
  ASSERT_THAT(d.status(), IsOk());
  // Stream A takes the only slot (--max_reward_streams=1): once its reward is applied it is
  // certainly admitted and open.
  grpc::ClientContext a_ctx;
  v1::RewardStreamSummary a_summary;
  auto a = server_->stub().RewardStream(&a_ctx, &a_summary);
  v1::RewardRequest reward;
  reward.set_event_id(d->event_id());
  reward.set_reward(1.0);
  ASSERT_TRUE(a->Write(reward));
  ASSERT_THAT(
      WaitForRegret(*server_, "ads", "the stream's reward learned",
                    [](const v1::GetRegretResponse& r) { return r.rewards_received() == 1; })
          .status(),
      IsOk());
  const std::map<std::string, std::string> streams = {{"class", "streams"},
                                                      {"limit", "max_reward_streams"}};
  const std::map<std::string, std::string> choose = {{"class", "choose"},
                                                     {"limit", "max_inflight_choose"}};
  const Exposition before = Scrape();
  EXPECT_EQ(before.Value("bandit_admission_in_flight", streams), 1);
  EXPECT_EQ(before.Value("bandit_admission_limit", streams), 1);
  EXPECT_EQ(before.Value("bandit_admission_limit", choose), 64);
  {
    grpc::ClientContext b_ctx;
    v1::RewardStreamSummary b_summary;
    auto b = server_->stub().RewardStream(&b_ctx, &b_summary);
    b->WritesDone();
    EXPECT_THAT(ToAbsl(b->Finish()), StatusIs(absl::StatusCode::kResourceExhausted,
                                              ::testing::HasSubstr("max_reward_streams")));
  }
  const Exposition after = Scrape();
  EXPECT_EQ(after.Value("bandit_admission_shed_total", streams) -
                before.Value("bandit_admission_shed_total", streams),
            1);
  EXPECT_EQ(after.Value("bandit_admission_shed_total", choose),
            before.Value("bandit_admission_shed_total", choose));
  EXPECT_EQ(after.Value("bandit_admission_in_flight", streams), 1);
  EXPECT_EQ(after.Value("grpc_server_handled_total", Rpc("RewardStream", "RESOURCE_EXHAUSTED")) -
                before.Value("grpc_server_handled_total", Rpc("RewardStream", "RESOURCE_EXHAUSTED")),
            1);
  ASSERT_TRUE(a->WritesDone());
  ASSERT_THAT(ToAbsl(a->Finish()), IsOk());
  if (::access(kPromtool, X_OK) != 0) GTEST_SKIP() << kPromtool << " not installed";
  const std::string file = dir_ + "/exposition_shed.txt";
  std::ofstream(file) << after.text();
  const auto [status, out] = RunCommand(std::string(kPromtool) + " check metrics < " + file);
  EXPECT_EQ(status, 0) << "promtool check metrics:\n" << out << "\non:\n" << after.text();
}

TEST(MetricsConfigTest, MalformedMetricsAddressIsRefusedNamingTheField) {
  ServerOptions options;
  options.extra_flags = {"--metrics_address=localhost"};
  auto server = ServerHarness::Start(options);
  if (!server.ok() && server.status().code() == absl::StatusCode::kFailedPrecondition) {
    GTEST_SKIP() << server.status().ToString();
  }
  ASSERT_FALSE(server.ok());
  EXPECT_THAT(std::string(server.status().message()), ::testing::HasSubstr("metrics_address"));
}

// IPv6 metrics_address ("[::1]:0"): served over IPv6 where prometheus-cpp's HTTP server
// (civetweb) has IPv6 support; where it has none (Debian 12's libcivetweb 1.15, built without
// USE_IPV6), the server refuses to start naming metrics_address, IPv6 and an IPv4 alternative,
// instead of civetweb's "null context". Which case applies is asked of the same libcivetweb the
// server loads, so each run asserts one of them in full.
TEST(MetricsConfigTest, AnIpv6MetricsAddressIsServedOverIpv6OrRefusedSayingWhy) {
  char tmpl[] = "/tmp/bandit_metrics_v6_XXXXXX";
  ASSERT_NE(::mkdtemp(tmpl), nullptr);
  const std::string dir = tmpl;
  ServerOptions options;
  options.extra_flags = {"--metrics_address=[::1]:0", "--metrics_port_file=" + dir + "/port"};
  auto server = ServerHarness::Start(options);
  if (!server.ok() && server.status().code() == absl::StatusCode::kFailedPrecondition) {
    GTEST_SKIP() << server.status().ToString();
  }
  if (mg_check_feature(8) != 0) {
    ASSERT_THAT(server.status(), IsOk());
    std::string address;
    std::ifstream in(dir + "/port");
    ASSERT_TRUE(std::getline(in, address));
    EXPECT_EQ(address.rfind("[::1]:", 0), 0u) << address;
    absl::StatusOr<std::string> body = HttpGet(address, "/metrics");
    ASSERT_THAT(body.status(), IsOk());
    EXPECT_THAT(*body, ::testing::HasSubstr("bandit_decisions_total"));
  } else {
    EXPECT_THAT(server.status(),
                StatusIs(absl::StatusCode::kUnavailable,
                         ::testing::AllOf(::testing::HasSubstr("metrics_address [::1]:0 is IPv6"),
                                          ::testing::HasSubstr("no IPv6 support"),
                                          ::testing::HasSubstr("127.0.0.1:9090"))));
  }
  std::error_code ignored;
  std::filesystem::remove_all(dir, ignored);
}

}  // namespace
}  // namespace integration
