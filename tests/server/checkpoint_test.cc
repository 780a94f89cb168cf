// The lexical rules of server/checkpoint.h: which client paths may name a checkpoint directory
// under a checkpoint_root, and which roots a config may set. (The file-system half, links and
// existing paths, is tested against the real server: tests/integration/checkpoint_test.cc.)
#include "server/checkpoint.h"

#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;
using Code = absl::StatusCode;

TEST(ResolveCheckpointDirectoryTest, AcceptsAbsolutePathsStrictlyInsideTheRootNormalised) {
  auto r = ResolveCheckpointDirectory("/var/lib/bandit/checkpoints", "/var/lib/bandit/checkpoints/a");
  ASSERT_THAT(r, IsOk());
  EXPECT_EQ(*r, "/var/lib/bandit/checkpoints/a");
  r = ResolveCheckpointDirectory("/ck/", "//ck///n/2026-12-16//");
  ASSERT_THAT(r, IsOk());
  EXPECT_EQ(*r, "/ck/n/2026-12-16");
}

TEST(ResolveCheckpointDirectoryTest, RefusesWhatCouldLeaveTheRoot) {
  const std::string root = "/ck";
  EXPECT_THAT(ResolveCheckpointDirectory(root, ""),
              StatusIs(Code::kInvalidArgument, HasSubstr("directory must not be empty")));
  EXPECT_THAT(ResolveCheckpointDirectory(root, "ck/a"),
              StatusIs(Code::kInvalidArgument, HasSubstr("absolute")));
  EXPECT_THAT(ResolveCheckpointDirectory(root, "/ck/../etc"),
              StatusIs(Code::kInvalidArgument, HasSubstr("\"..\"")));
  EXPECT_THAT(ResolveCheckpointDirectory(root, "/ck/a/.."),
              StatusIs(Code::kInvalidArgument, HasSubstr("\"..\"")));
  EXPECT_THAT(ResolveCheckpointDirectory(root, "/ck/./a"),
              StatusIs(Code::kInvalidArgument, HasSubstr("\".\"")));
  EXPECT_THAT(ResolveCheckpointDirectory(root, std::string("/ck/a\0/b", 8)),
              StatusIs(Code::kInvalidArgument, HasSubstr("NUL")));
  EXPECT_THAT(ResolveCheckpointDirectory(root, "/ck"),
              StatusIs(Code::kPermissionDenied, HasSubstr("not inside")));
  EXPECT_THAT(ResolveCheckpointDirectory(root, "/ck2/a"),
              StatusIs(Code::kPermissionDenied, HasSubstr("\"/ck\"")));
  EXPECT_THAT(ResolveCheckpointDirectory(root, "/etc/cron.d/x"),
              StatusIs(Code::kPermissionDenied, HasSubstr("checkpoint_root")));
  EXPECT_THAT(ResolveCheckpointDirectory(root, "/"), StatusIs(Code::kPermissionDenied, testing::_));
  // The field name is the caller's.
  EXPECT_THAT(ResolveCheckpointDirectory(root, "x", "request.directory"),
              StatusIs(Code::kInvalidArgument, HasSubstr("request.directory")));
}

TEST(ResolveCheckpointDirectoryTest, NoRootMeansOff) {
  EXPECT_THAT(ResolveCheckpointDirectory("", "/anything"),
              StatusIs(Code::kFailedPrecondition, HasSubstr("checkpoint_root")));
}

TEST(ValidateCheckpointRootTest, AbsoluteAndBesideTheDataDirectory) {
  EXPECT_THAT(ValidateCheckpointRoot("", "./data"), IsOk());
  EXPECT_THAT(ValidateCheckpointRoot("/var/lib/bandit/checkpoints", "/var/lib/bandit/data"), IsOk());
  EXPECT_THAT(ValidateCheckpointRoot("checkpoints", "/data"),
              StatusIs(Code::kInvalidArgument, HasSubstr("config.checkpoint_root")));
  EXPECT_THAT(ValidateCheckpointRoot("/a/../b", "/data"),
              StatusIs(Code::kInvalidArgument, HasSubstr("config.checkpoint_root")));
  EXPECT_THAT(ValidateCheckpointRoot("/var/lib/bandit/data/ck", "/var/lib/bandit/data/"),
              StatusIs(Code::kInvalidArgument, HasSubstr("inside")));
  EXPECT_THAT(ValidateCheckpointRoot("/var/lib", "/var/lib/bandit/data"),
              StatusIs(Code::kInvalidArgument, HasSubstr("containing")));
  EXPECT_THAT(ValidateCheckpointRoot("/var/lib/bandit/data", "/var/lib/bandit/./data"),
              StatusIs(Code::kInvalidArgument, HasSubstr("config.checkpoint_root")));
}

}  // namespace
}  // namespace server
