// server/replicated/jetstream_client.h against a real 3-node JetStream cluster on loopback
// (tests/integration/nats_cluster.h): ordered delivery, deduplication by message id, resuming
// from a sequence, and what publishers and readers see when one node, then two, are killed.
//
// Skips (GTEST_SKIP, saying why) when nats-server is not installed.
#include "server/replicated/jetstream_client.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <chrono>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "tests/integration/nats_cluster.h"
#include "tests/testutil/status_matchers.h"

namespace {

using integration::NatsCluster;
using server::replicated::JetStreamClient;
using server::replicated::JetStreamOptions;
using server::replicated::LogMessage;
using server::replicated::PublishAck;
using server::replicated::StreamReader;
using server::replicated::StreamSpec;
using testing::HasSubstr;
using testutil::IsOk;
using testutil::StatusIs;

constexpr char kStream[] = "EVENTS";
constexpr char kFilter[] = "events.>";
// Long enough for a leader election on a loaded 2-core machine (a few seconds); a publish that
// needs longer is retried with the same message id.
constexpr absl::Duration kPublishTimeout = absl::Seconds(5);
// How often a test retries an UNAVAILABLE publish (what a replica does) before failing.
constexpr int kPublishAttempts = 8;
// Fetches per ReadAll before giving up; each waits at most kFetchWait for messages.
constexpr int kMaxFetches = 400;
constexpr absl::Duration kFetchWait = absl::Milliseconds(250);

StreamSpec Spec() {
  StreamSpec spec;
  spec.name = kStream;
  spec.subjects = {kFilter};
  spec.replicas = 3;
  return spec;
}

class JetStreamClientTest : public testing::Test {
 protected:
  void SetUp() override {
    if (integration::FindNatsServer().empty()) {
      GTEST_SKIP() << "nats-server is not installed (Debian: apt-get install nats-server, or set "
                      "BANDIT_NATS_SERVER): the JetStream client tests need a real cluster";
    }
    absl::StatusOr<std::unique_ptr<NatsCluster>> cluster = NatsCluster::Start({});
    ASSERT_THAT(cluster, IsOk());
    cluster_ = *std::move(cluster);
    client_ = Connect();
    ASSERT_NE(client_, nullptr);
    ASSERT_THAT(client_->EnsureStream(Spec()), IsOk());
    ASSERT_THAT(cluster_->WaitForStreamCurrent(kStream, 0), IsOk());
  }

  std::unique_ptr<JetStreamClient> Connect() {
    JetStreamOptions options;
    options.urls = cluster_->client_urls();
    absl::StatusOr<std::unique_ptr<JetStreamClient>> client = JetStreamClient::Connect(options);
    EXPECT_THAT(client, IsOk());
    return client.ok() ? *std::move(client) : nullptr;
  }

  // Publishes like a replica does: an UNAVAILABLE answer (outcome unknown) is retried with the
  // same message id, after the cluster reports some activity (an election, a peer back).
  absl::StatusOr<PublishAck> PublishRetrying(const std::string& id, const std::string& data) {
    absl::Status last;
    for (int attempt = 0; attempt < kPublishAttempts; ++attempt) {
      absl::StatusOr<PublishAck> ack =
          client_->Publish(kStream, "events.decision", id, data, kPublishTimeout);
      if (ack.ok() || !absl::IsUnavailable(ack.status())) return ack;
      last = ack.status();
      // The cluster is electing a leader: wait until it has one before the next attempt.
      static_cast<void>(cluster_->WaitForStreamCurrent(kStream, 0));
    }
    return last;
  }

  // Reads with `reader` until it has delivered `count` messages (or kMaxFetches fetches).
  static std::vector<LogMessage> ReadAll(StreamReader& reader, size_t count) {
    std::vector<LogMessage> out;
    for (int fetch = 0; fetch < kMaxFetches && out.size() < count; ++fetch) {
      absl::StatusOr<std::vector<LogMessage>> batch =
          reader.Next(static_cast<int>(count - out.size()), kFetchWait);
      if (!batch.ok()) {
        EXPECT_THAT(batch.status(), StatusIs(absl::StatusCode::kUnavailable, testing::_));
        continue;
      }
      for (LogMessage& m : *batch) out.push_back(std::move(m));
    }
    return out;
  }

  int NodeNamed(const std::string& name) {
    for (int i = 0; i < cluster_->size(); ++i) {
      if (cluster_->server_name(i) == name) return i;
    }
    ADD_FAILURE() << "no node named '" << name << "'";
    return 0;
  }

  std::unique_ptr<NatsCluster> cluster_;
  std::unique_ptr<JetStreamClient> client_;
};

// Every delivered message is the one published at that sequence, in publish order.
void ExpectSequence(const std::vector<LogMessage>& got, uint64_t first, uint64_t last,
                    const std::map<uint64_t, std::string>& id_at) {
  ASSERT_EQ(got.size(), last - first + 1);
  for (size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].sequence, first + i);
    auto it = id_at.find(first + i);
    ASSERT_NE(it, id_at.end()) << "sequence " << first + i << " was never acknowledged";
    EXPECT_EQ(got[i].message_id, it->second) << "at sequence " << first + i;
    EXPECT_EQ(got[i].data, "payload of " + it->second);
  }
}

TEST_F(JetStreamClientTest, PublishedMessagesAreDeliveredInSequenceOrder) {
  std::map<uint64_t, std::string> id_at;
  for (int i = 1; i <= 40; ++i) {
    const std::string id = absl::StrCat("event-", i);
    const std::string subject = i % 2 ? "events.decision" : "events.reward";
    absl::StatusOr<PublishAck> ack =
        client_->Publish(kStream, subject, id, "payload of " + id, kPublishTimeout);
    ASSERT_THAT(ack, IsOk());
    EXPECT_EQ(ack->sequence, static_cast<uint64_t>(i));
    EXPECT_FALSE(ack->duplicate);
    id_at[ack->sequence] = id;
  }
  absl::StatusOr<std::unique_ptr<StreamReader>> reader = client_->OpenReader(kStream, kFilter, 1);
  ASSERT_THAT(reader, IsOk());
  const std::vector<LogMessage> got = ReadAll(**reader, 40);
  ExpectSequence(got, 1, 40, id_at);
  EXPECT_EQ(got[0].subject, "events.decision");
  EXPECT_EQ(got[1].subject, "events.reward");
  EXPECT_GT(got[0].stored_time_ns, 0);
  EXPECT_EQ((*reader)->next_sequence(), 41u);
  // Nothing more: an empty batch, not an error.
  absl::StatusOr<std::vector<LogMessage>> more = (*reader)->Next(10, absl::Milliseconds(100));
  ASSERT_THAT(more, IsOk());
  EXPECT_TRUE(more->empty());
}

TEST_F(JetStreamClientTest, RepeatedMessageIdIsAnsweredWithTheFirstSequence) {
  absl::StatusOr<PublishAck> first = client_->Publish(kStream, "events.reward", "reward-a",
                                                      "payload of reward-a", kPublishTimeout);
  ASSERT_THAT(first, IsOk());
  absl::StatusOr<PublishAck> other = client_->Publish(kStream, "events.reward", "reward-b",
                                                      "payload of reward-b", kPublishTimeout);
  ASSERT_THAT(other, IsOk());
  // A retry (even with other bytes: the id decides) is not stored again.
  absl::StatusOr<PublishAck> again =
      client_->Publish(kStream, "events.reward", "reward-a", "a retry", kPublishTimeout);
  ASSERT_THAT(again, IsOk());
  EXPECT_FALSE(first->duplicate);
  EXPECT_TRUE(again->duplicate);
  EXPECT_EQ(again->sequence, first->sequence);
  EXPECT_EQ(other->sequence, first->sequence + 1);

  absl::StatusOr<server::replicated::StreamState> state = client_->GetStreamState(kStream);
  ASSERT_THAT(state, IsOk());
  EXPECT_EQ(state->messages, 2u);
  EXPECT_EQ(state->last_sequence, other->sequence);
  absl::StatusOr<std::unique_ptr<StreamReader>> reader = client_->OpenReader(kStream, kFilter, 1);
  ASSERT_THAT(reader, IsOk());
  ExpectSequence(ReadAll(**reader, 2), 1, 2, {{1, "reward-a"}, {2, "reward-b"}});
}

TEST_F(JetStreamClientTest, ReaderResumesFromTheGivenSequence) {
  std::map<uint64_t, std::string> id_at;
  for (int i = 1; i <= 20; ++i) {
    const std::string id = absl::StrCat("event-", i);
    absl::StatusOr<PublishAck> ack =
        client_->Publish(kStream, "events.decision", id, "payload of " + id, kPublishTimeout);
    ASSERT_THAT(ack, IsOk());
    id_at[ack->sequence] = id;
  }
  // A replica whose cursor says "applied up to 10" resumes at 11.
  absl::StatusOr<std::unique_ptr<StreamReader>> reader = client_->OpenReader(kStream, kFilter, 11);
  ASSERT_THAT(reader, IsOk());
  ExpectSequence(ReadAll(**reader, 10), 11, 20, id_at);

  // One that has applied everything waits at the end and gets what comes next.
  absl::StatusOr<std::unique_ptr<StreamReader>> tail = client_->OpenReader(kStream, kFilter, 21);
  ASSERT_THAT(tail, IsOk());
  absl::StatusOr<std::vector<LogMessage>> none = (*tail)->Next(5, absl::Milliseconds(100));
  ASSERT_THAT(none, IsOk());
  EXPECT_TRUE(none->empty());
  absl::StatusOr<PublishAck> ack = client_->Publish(kStream, "events.tick", "tick-1",
                                                    "payload of tick-1", kPublishTimeout);
  ASSERT_THAT(ack, IsOk());
  id_at[ack->sequence] = "tick-1";
  ExpectSequence(ReadAll(**tail, 1), 21, 21, id_at);

  EXPECT_THAT(client_->OpenReader(kStream, kFilter, 0),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("start_sequence")));
}

TEST_F(JetStreamClientTest, EnsureStreamAcceptsTheSameConfigAndRefusesAnother) {
  // A second replica starting: same spec, nothing to do.
  std::unique_ptr<JetStreamClient> second = Connect();
  ASSERT_NE(second, nullptr);
  EXPECT_THAT(second->EnsureStream(Spec()), IsOk());

  StreamSpec fewer = Spec();
  fewer.replicas = 1;
  EXPECT_THAT(second->EnsureStream(fewer),
              StatusIs(absl::StatusCode::kFailedPrecondition,
                       testing::AllOf(HasSubstr("replicas"), HasSubstr(kStream))));
  StreamSpec window = Spec();
  window.duplicate_window = absl::Minutes(5);
  EXPECT_THAT(second->EnsureStream(window),
              StatusIs(absl::StatusCode::kFailedPrecondition, HasSubstr("duplicate_window")));
  StreamSpec no_subjects = Spec();
  no_subjects.subjects.clear();
  EXPECT_THAT(second->EnsureStream(no_subjects),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("subjects")));
  EXPECT_THAT(second->Publish(kStream, "events.decision", "", "x", kPublishTimeout),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("message_id")));
}

TEST_F(JetStreamClientTest, ReaderBehindTheRetainedFrontIsOutOfRange) {
  // A small stream that keeps about 10 messages of 200 bytes.
  StreamSpec small = Spec();
  small.name = "SMALL";
  small.subjects = {"small.>"};
  small.max_bytes = 3000;
  ASSERT_THAT(client_->EnsureStream(small), IsOk());
  ASSERT_THAT(cluster_->WaitForStreamCurrent("SMALL", 0), IsOk());
  const std::string payload(200, 'x');
  for (int i = 1; i <= 40; ++i) {
    ASSERT_THAT(client_->Publish("SMALL", "small.decision", absl::StrCat("s", i), payload,
                                 kPublishTimeout),
                IsOk());
  }
  absl::StatusOr<server::replicated::StreamState> state = client_->GetStreamState("SMALL");
  ASSERT_THAT(state, IsOk());
  ASSERT_GT(state->first_sequence, 1u);
  EXPECT_EQ(state->last_sequence, 40u);
  // A replica whose cursor is at 1 must catch up from a snapshot, not skip what it never saw.
  EXPECT_THAT(client_->OpenReader("SMALL", "small.>", 1),
              StatusIs(absl::StatusCode::kOutOfRange,
                       testing::AllOf(HasSubstr("no longer holds sequence 1"),
                                      HasSubstr(absl::StrCat("oldest held: ",
                                                             state->first_sequence)))));
  // From the front on, it reads the rest.
  absl::StatusOr<std::unique_ptr<StreamReader>> reader =
      client_->OpenReader("SMALL", "small.>", state->first_sequence);
  ASSERT_THAT(reader, IsOk());
  const std::vector<LogMessage> got = ReadAll(**reader, 40 - state->first_sequence + 1);
  ASSERT_EQ(got.size(), 40 - state->first_sequence + 1);
  EXPECT_EQ(got.front().sequence, state->first_sequence);
  EXPECT_EQ(got.back().message_id, "s40");

  // A reader that falls behind while open: retention moves the front past its position.
  absl::StatusOr<std::unique_ptr<StreamReader>> slow = client_->OpenReader("SMALL", "small.>", 41);
  ASSERT_THAT(slow, IsOk());
  for (int i = 41; i <= 80; ++i) {
    ASSERT_THAT(client_->Publish("SMALL", "small.decision", absl::StrCat("s", i), payload,
                                 kPublishTimeout),
                IsOk());
  }
  absl::StatusOr<std::vector<LogMessage>> skipped = (*slow)->Next(10, kFetchWait);
  EXPECT_THAT(skipped, StatusIs(absl::StatusCode::kOutOfRange, HasSubstr("from sequence 41")));
  EXPECT_EQ((*slow)->next_sequence(), 41u);
}

// The crash of issue 12's replicas with 512 KiB import chunks: a reader that drops its consumer
// while the server is still sending it large messages. libnats 3.4's delivery thread looks the
// subscription up, lets go of the connection's lock and copies the message (long for 512 KiB)
// before it locks the subscription, holding no reference; a subscription freed in that window
// (natsSubscription_Destroy) crashed the process in natsConn_processMsg -> natsMutex_Lock.
// Here the drop is the retention gap (the front moved past the reader), found in the first
// message of a batch whose other messages are still arriving, as the applier fetches while
// behind: 256 at most, a 2 ms wait. Before the fix the test process died with SIGSEGV in about
// 2 of 3 runs; the reader must free the subscription only once nothing can still deliver to it.
TEST_F(JetStreamClientTest, AReaderDroppingItsConsumerWhileLargeMessagesArriveDoesNotCrash) {
  StreamSpec big = Spec();
  big.name = "BIG";
  big.subjects = {"big.>"};
  big.replicas = 1;  // the defect is the client's; one copy keeps the test light
  big.max_messages = 16;
  ASSERT_THAT(client_->EnsureStream(big), IsOk());  // R1: led by its one node once created
  constexpr int kRounds = 12;
  constexpr int kPublishedPerRound = 24;  // 8 more than the stream keeps: the reader's are gone
  const std::string payload(512 << 10, 'b');
  uint64_t published = 0;
  for (int round = 0; round < kRounds; ++round) {
    SCOPED_TRACE(absl::StrCat("round ", round));
    absl::StatusOr<std::unique_ptr<StreamReader>> reader =
        client_->OpenReader("BIG", "big.>", published + 1);
    ASSERT_THAT(reader, IsOk());
    for (int i = 0; i < kPublishedPerRound; ++i) {
      ++published;
      ASSERT_THAT(client_->Publish("BIG", "big.chunk", absl::StrCat("b", published), payload,
                                   kPublishTimeout),
                  IsOk());
    }
    absl::StatusOr<std::vector<LogMessage>> got = std::vector<LogMessage>();
    for (int fetch = 0; fetch < kMaxFetches && got.ok() && got->empty(); ++fetch) {
      got = (*reader)->Next(256, absl::Milliseconds(2));
    }
    EXPECT_THAT(got, StatusIs(absl::StatusCode::kOutOfRange,
                              HasSubstr(absl::StrCat("from sequence ", published -
                                                                           kPublishedPerRound + 1))));
  }
  // The client still works: a reader from the front gets the 16 messages kept, intact.
  absl::StatusOr<server::replicated::StreamState> state = client_->GetStreamState("BIG");
  ASSERT_THAT(state, IsOk());
  absl::StatusOr<std::unique_ptr<StreamReader>> reader =
      client_->OpenReader("BIG", "big.>", state->first_sequence);
  ASSERT_THAT(reader, IsOk());
  const std::vector<LogMessage> kept = ReadAll(**reader, 16);
  ASSERT_EQ(kept.size(), 16u);
  EXPECT_EQ(kept.back().message_id, absl::StrCat("b", published));
  EXPECT_EQ(kept.back().data, payload);
}

TEST_F(JetStreamClientTest, OneNodeKilledPublishesAndReadersContinue) {
  std::map<uint64_t, std::string> id_at;
  absl::StatusOr<std::unique_ptr<StreamReader>> reader = client_->OpenReader(kStream, kFilter, 1);
  ASSERT_THAT(reader, IsOk());
  for (int i = 1; i <= 10; ++i) {
    const std::string id = absl::StrCat("before-", i);
    absl::StatusOr<PublishAck> ack = PublishRetrying(id, "payload of " + id);
    ASSERT_THAT(ack, IsOk());
    id_at[ack->sequence] = id;
  }
  ExpectSequence(ReadAll(**reader, 10), 1, 10, id_at);

  // Kill the stream's leader: the hard case (an election before the next publish commits).
  absl::StatusOr<server::replicated::StreamState> state = client_->GetStreamState(kStream);
  ASSERT_THAT(state, IsOk());
  ASSERT_FALSE(state->leader.empty());
  const int killed = NodeNamed(state->leader);
  ASSERT_THAT(cluster_->Kill(killed), IsOk());

  for (int i = 1; i <= 10; ++i) {
    const std::string id = absl::StrCat("after-", i);
    absl::StatusOr<PublishAck> ack = PublishRetrying(id, "payload of " + id);
    ASSERT_THAT(ack, IsOk()) << cluster_->AllLogTails();
    // A retried publish whose first attempt was stored comes back as a duplicate of it; either
    // way the id is stored once, at the next sequence.
    EXPECT_EQ(ack->sequence, 10u + i);
    id_at[ack->sequence] = id;
  }
  ExpectSequence(ReadAll(**reader, 10), 11, 20, id_at);
  absl::StatusOr<server::replicated::StreamState> after = client_->GetStreamState(kStream);
  ASSERT_THAT(after, IsOk());
  EXPECT_EQ(after->messages, 20u);
  EXPECT_NE(after->leader, state->leader);

  // The killed node comes back and catches up with what it missed.
  ASSERT_THAT(cluster_->Restart(killed), IsOk());
  ASSERT_THAT(cluster_->WaitForStreamCurrent(kStream, 20), IsOk());
  // A reader started from scratch sees all of it, once.
  absl::StatusOr<std::unique_ptr<StreamReader>> fresh = client_->OpenReader(kStream, kFilter, 1);
  ASSERT_THAT(fresh, IsOk());
  ExpectSequence(ReadAll(**fresh, 20), 1, 20, id_at);
}

TEST_F(JetStreamClientTest, ReaderRecoversWhenItsConsumersServerIsKilled) {
  std::map<uint64_t, std::string> id_at;
  for (int i = 1; i <= 5; ++i) {
    const std::string id = absl::StrCat("event-", i);
    absl::StatusOr<PublishAck> ack = PublishRetrying(id, "payload of " + id);
    ASSERT_THAT(ack, IsOk());
    id_at[ack->sequence] = id;
  }
  absl::StatusOr<std::unique_ptr<StreamReader>> reader = client_->OpenReader(kStream, kFilter, 1);
  ASSERT_THAT(reader, IsOk());
  ExpectSequence(ReadAll(**reader, 5), 1, 5, id_at);
  // The reader's ephemeral consumer lives on one server (R1, memory): find it and kill it.
  int host = -1;
  int hosts = 0;
  for (int i = 0; i < cluster_->size(); ++i) {
    absl::StatusOr<integration::JetStreamView> view = cluster_->Inspect(i, kStream);
    ASSERT_THAT(view, IsOk());
    if (view->consumers_hosted > 0) {
      host = i;
      ++hosts;
    }
  }
  ASSERT_EQ(hosts, 1) << "the reader's consumer should live on exactly one node";
  ASSERT_THAT(cluster_->Kill(host), IsOk());
  for (int i = 6; i <= 10; ++i) {
    const std::string id = absl::StrCat("event-", i);
    absl::StatusOr<PublishAck> ack = PublishRetrying(id, "payload of " + id);
    ASSERT_THAT(ack, IsOk()) << cluster_->AllLogTails();
    id_at[ack->sequence] = id;
  }
  // The reader notices the silence (missed heartbeats) and carries on from sequence 6 on a
  // new consumer elsewhere: nothing lost, nothing twice.
  ExpectSequence(ReadAll(**reader, 5), 6, 10, id_at);
  EXPECT_GE((*reader)->consumers_created(), 2);
}

TEST_F(JetStreamClientTest, TwoNodesDownPublishIsUnavailableAndNothingIsStored) {
  std::map<uint64_t, std::string> id_at;
  for (int i = 1; i <= 5; ++i) {
    const std::string id = absl::StrCat("event-", i);
    absl::StatusOr<PublishAck> ack = PublishRetrying(id, "payload of " + id);
    ASSERT_THAT(ack, IsOk());
    id_at[ack->sequence] = id;
  }
  absl::StatusOr<server::replicated::StreamState> state = client_->GetStreamState(kStream);
  ASSERT_THAT(state, IsOk());
  // Kill the leader and one follower; the survivor alone is no quorum.
  const int leader = NodeNamed(state->leader);
  const int follower = (leader + 1) % 3;
  const int survivor = (leader + 2) % 3;
  ASSERT_THAT(cluster_->Kill(leader), IsOk());
  ASSERT_THAT(cluster_->Kill(follower), IsOk());
  ASSERT_THAT(cluster_->WaitForNoStreamLeader(survivor, kStream), IsOk());

  // Bounded by its own timeout (a hang is ended by ctest's TIMEOUT; no wall-clock assertion).
  absl::StatusOr<PublishAck> lost =
      client_->Publish(kStream, "events.reward", "during-outage", "payload of during-outage",
                       absl::Seconds(2));
  EXPECT_THAT(lost, StatusIs(absl::StatusCode::kUnavailable,
                             testing::AllOf(HasSubstr(kStream), HasSubstr("nats://127.0.0.1:"))));

  ASSERT_THAT(cluster_->Restart(leader), IsOk());
  ASSERT_THAT(cluster_->Restart(follower), IsOk());
  ASSERT_THAT(cluster_->WaitForStreamCurrent(kStream, 5), IsOk());
  absl::StatusOr<server::replicated::StreamState> after = client_->GetStreamState(kStream);
  ASSERT_THAT(after, IsOk());
  // Nothing of the failed publish was stored anywhere...
  EXPECT_EQ(after->messages, 5u);
  EXPECT_EQ(after->last_sequence, 5u);
  // ...so its retry stores it, once, right after what was acknowledged, and the log goes on.
  absl::StatusOr<PublishAck> retry = PublishRetrying("during-outage", "payload of during-outage");
  ASSERT_THAT(retry, IsOk());
  EXPECT_FALSE(retry->duplicate);
  EXPECT_EQ(retry->sequence, 6u);
  id_at[6] = "during-outage";
  absl::StatusOr<PublishAck> next = PublishRetrying("event-7", "payload of event-7");
  ASSERT_THAT(next, IsOk());
  id_at[next->sequence] = "event-7";
  absl::StatusOr<std::unique_ptr<StreamReader>> reader = client_->OpenReader(kStream, kFilter, 1);
  ASSERT_THAT(reader, IsOk());
  ExpectSequence(ReadAll(**reader, 7), 1, 7, id_at);
}

TEST_F(JetStreamClientTest, WholeClusterDownIsUnavailableAndTheClientReconnects) {
  std::map<uint64_t, std::string> id_at;
  for (int i = 1; i <= 3; ++i) {
    const std::string id = absl::StrCat("event-", i);
    absl::StatusOr<PublishAck> ack = PublishRetrying(id, "payload of " + id);
    ASSERT_THAT(ack, IsOk());
    id_at[ack->sequence] = id;
  }
  for (int i = 0; i < cluster_->size(); ++i) ASSERT_THAT(cluster_->Kill(i), IsOk());

  // The connected client: UNAVAILABLE within the publish's own timeout, naming the servers.
  EXPECT_THAT(client_->Publish(kStream, "events.decision", "down", "x", absl::Seconds(1)),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr(cluster_->client_url(0))));
  EXPECT_FALSE(client_->connected());
  // A new client cannot connect at all.
  JetStreamOptions options;
  options.urls = cluster_->client_urls();
  options.connect_timeout = absl::Milliseconds(500);
  EXPECT_THAT(JetStreamClient::Connect(options),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("connect")));

  // All three come back (from their own stores); the old client reconnects by itself.
  for (int i = 0; i < cluster_->size(); ++i) {
    ASSERT_THAT(cluster_->Restart(i, /*wait_for_meta_leader=*/false), IsOk());
  }
  ASSERT_THAT(cluster_->WaitForMetaLeader(), IsOk());
  ASSERT_THAT(cluster_->WaitForStreamCurrent(kStream, 3), IsOk());
  absl::StatusOr<PublishAck> after = PublishRetrying("event-4", "payload of event-4");
  ASSERT_THAT(after, IsOk());
  // "down" was never acknowledged, and the stream holds nothing of it.
  EXPECT_EQ(after->sequence, 4u);
  id_at[after->sequence] = "event-4";
  absl::StatusOr<std::unique_ptr<StreamReader>> reader = client_->OpenReader(kStream, kFilter, 1);
  ASSERT_THAT(reader, IsOk());
  ExpectSequence(ReadAll(**reader, 4), 1, 4, id_at);
}

}  // namespace
