// The metrics endpoint's config: metrics_address is validated once at start (INVALID_ARGUMENT
// naming the field), and the deprecated metrics_port stays a shorthand for loopback.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "server/config.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

bandit::server::v1::ServerConfig WithDefaults(bandit::server::v1::ServerConfig c) {
  ApplyConfigDefaults(&c);
  return c;
}

TEST(MetricsConfigTest, UnsetMeansNoEndpoint) {
  const auto c = WithDefaults({});
  EXPECT_EQ(c.metrics_address(), "");
  EXPECT_THAT(ValidateConfig(c), IsOk());
}

TEST(MetricsConfigTest, MetricsPortIsALoopbackShorthand) {
  bandit::server::v1::ServerConfig c;
  c.set_metrics_port(9090);
  c = WithDefaults(c);
  EXPECT_EQ(c.metrics_address(), "127.0.0.1:9090");
  EXPECT_EQ(c.metrics_port(), 0);
  EXPECT_THAT(ValidateConfig(c), IsOk());
}

TEST(MetricsConfigTest, PortAndAddressTogetherAreRefused) {
  bandit::server::v1::ServerConfig c;
  c.set_metrics_port(9090);
  c.set_metrics_address("0.0.0.0:9100");
  EXPECT_THAT(ValidateConfig(WithDefaults(c)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("config.metrics_port")));
}

TEST(MetricsConfigTest, OutOfRangePortIsRefusedNamingIt) {
  bandit::server::v1::ServerConfig c;
  c.set_metrics_port(70000);
  EXPECT_THAT(ValidateConfig(WithDefaults(c)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("config.metrics_port")));
}

TEST(MetricsConfigTest, AddressMustBeHostColonPort) {
  for (const char* good : {"127.0.0.1:0", "0.0.0.0:9090", "localhost:65535", "[::1]:9090"}) {
    bandit::server::v1::ServerConfig c;
    c.set_metrics_address(good);
    EXPECT_THAT(ValidateConfig(WithDefaults(c)), IsOk()) << good;
  }
  for (const char* bad : {"9090", ":9090", "localhost:", "localhost:65536", "host:90a", "::1:9090",
                          "127.0.0.1:123456"}) {
    bandit::server::v1::ServerConfig c;
    c.set_metrics_address(bad);
    EXPECT_THAT(ValidateConfig(WithDefaults(c)),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("config.metrics_address")))
        << bad;
  }
}

}  // namespace
}  // namespace server
