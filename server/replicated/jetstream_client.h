// A small RAII wrapper over the NATS C client (libnats) for what a bandit-server replica needs
// from JetStream: one connection to a cluster, a stream that must exist with one configuration
// on every replica, publishes acknowledged by the stream (durable on a quorum of its replicas,
// deduplicated by message id), and an ordered reader that delivers the stream from a given
// sequence onward, so a replica resumes from its own cursor (server/replicated/README.md).
//
// Errors are absl::Status. Every failure of the cluster to answer in time (no quorum, no stream
// leader, a timeout, the connection lost or not yet re-established) is UNAVAILABLE, with a
// message naming the stream and the server URLs: the caller retries later. Nothing is thrown.
//
// Threading: JetStreamClient is thread-safe (libnats' connection and JetStream context are), so
// any number of threads may Publish at once. A StreamReader is for one thread at a time (one
// fetch in flight) and must be destroyed before the client that opened it.
//
// Subscription lifetime (the issue 12 replica crash): libnats 3.4's delivery thread looks a
// subscription up in the connection's table, lets go of the table's lock, copies the message
// and only then locks the subscription, holding no reference (natsConn_processMsg; fixed
// upstream in 3.6.1, nats.c commit 0a7dd28b). A subscription freed in that window is used after
// free, and the window grows with the message (a 512 KiB copy). So a subscription is never
// destroyed while a message may be on its way to it: it is unsubscribed (out of the table, so
// no later message finds it), and freed only after a flush round trip (the server's PONG is
// parsed by the same delivery thread after every message read before it) or once the
// connection is closed (its delivery thread joined).
#ifndef SERVER_REPLICATED_JETSTREAM_CLIENT_H_
#define SERVER_REPLICATED_JETSTREAM_CLIENT_H_

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

// libnats' types, kept out of this header.
struct __natsConnection;
struct __jsCtx;
struct __natsSubscription;

namespace server::replicated {

struct JetStreamOptions {
  // Client URLs of the cluster's servers, e.g. "nats://10.0.0.1:4222". Required. The client
  // connects to one of them and fails over to the others (and to servers the cluster
  // announces) when it is lost.
  std::vector<std::string> urls;
  // Connection name shown by the servers' monitoring (/connz).
  std::string connection_name = "bandit-server";
  // How long Connect tries one server before the next.
  absl::Duration connect_timeout = absl::Seconds(2);
  // Timeout of JetStream API requests (stream and consumer create / info).
  absl::Duration request_timeout = absl::Seconds(5);
  // Pause between reconnect attempts to the same server. Reconnection never gives up: a replica
  // without its log cannot do anything useful, and the caller sees UNAVAILABLE meanwhile.
  // Nothing is buffered while disconnected (see Publish).
  absl::Duration reconnect_wait = absl::Milliseconds(100);
};

// The stream's configuration. EnsureStream creates it from these fields or checks that the
// existing stream has exactly them.
struct StreamSpec {
  std::string name;                   // required; no spaces, '.', '*' or '>'
  std::vector<std::string> subjects;  // required, e.g. {"bandit.events.>"}
  int replicas = 3;                   // R; a publish is acknowledged once R/2+1 replicas hold it
  // Window in which a repeated message id is answered as a duplicate of the first publish (its
  // sequence, duplicate = true) instead of being stored again. Bounds how long a client may
  // retry an append safely.
  absl::Duration duplicate_window = absl::Minutes(2);
  // Retention: messages older than max_age (0: no limit), beyond max_bytes or max_messages
  // (-1: no limit) are removed from the front. Deletes and purges of single messages are refused
  // (the log has no holes), so a reader only ever finds the front moved (StreamReader::Next:
  // OUT_OF_RANGE).
  absl::Duration max_age = absl::ZeroDuration();
  int64_t max_bytes = -1;
  int64_t max_messages = -1;  // messages beyond it are removed from the front (-1: no limit)
};

struct PublishAck {
  uint64_t sequence = 0;   // the stream sequence of the message (of the first one if duplicate)
  bool duplicate = false;  // the message id was already stored within the duplicate window
};

struct StreamState {
  uint64_t messages = 0;
  // The oldest sequence still held (JetStream reports last_sequence + 1 once retention removed
  // every message, and 0 for a stream that never held one).
  uint64_t first_sequence = 0;
  uint64_t last_sequence = 0;  // 0 for a stream that never held a message
  std::string leader;           // server name of the stream leader, "" when it has none
};

// One message of the stream as a reader delivers it.
struct LogMessage {
  uint64_t sequence = 0;      // stream sequence, contiguous in delivery order
  std::string subject;
  std::string message_id;     // Nats-Msg-Id, "" when published without one
  std::string data;
  int64_t stored_time_ns = 0;  // the stream leader's clock when it stored the message
};

class StreamReader;

class JetStreamClient {
 public:
  // Connects to one of options.urls. Errors: INVALID_ARGUMENT for no URLs or a malformed one;
  // UNAVAILABLE when no server answers within connect_timeout each.
  static absl::StatusOr<std::unique_ptr<JetStreamClient>> Connect(const JetStreamOptions& options);

  JetStreamClient(const JetStreamClient&) = delete;
  JetStreamClient& operator=(const JetStreamClient&) = delete;
  // Closes the connection, then frees the subscriptions readers gave up whose round trip had
  // not completed. Readers must be gone first.
  ~JetStreamClient();

  // Creates the stream when it does not exist; when it does, checks it has spec's subjects,
  // replicas, file storage, limits retention, duplicate window, max_age / max_bytes and
  // deny_delete / deny_purge. Every replica calls this at start,
  // so the first one creates the stream and the others verify it. Errors: INVALID_ARGUMENT for
  // an empty name or subject list, or replicas outside [1, 5]; FAILED_PRECONDITION naming the
  // field when the existing stream differs (changing a live log is an operator's decision, not
  // a replica's); UNAVAILABLE when the cluster cannot answer (no meta leader, no quorum).
  absl::Status EnsureStream(const StreamSpec& spec);

  // Publishes `data` on `subject` of stream `stream` with message id `message_id` and waits up
  // to `timeout` for the stream's acknowledgement. On success the message is stored on a quorum
  // of the stream's replicas (or was already: duplicate). Errors: INVALID_ARGUMENT for an empty
  // subject or message id; UNAVAILABLE when no acknowledgement came in time (no quorum, no
  // stream leader, connection down) and when nothing listens on the subject ("no responders":
  // the cluster cannot tell a missing stream from one without a leader). UNAVAILABLE means
  // *outcome unknown*: the message may still be stored (a leader that had it may win the next
  // election), so the caller retries with the same message id within the duplicate window and
  // gets the first copy's sequence back, never a second copy. While the connection is down a publish
  // fails at once and is not kept for later (no reconnect buffer), so an UNAVAILABLE publish
  // cannot be stored long after its answer by a replay on reconnect.
  absl::StatusOr<PublishAck> Publish(std::string_view stream, std::string_view subject,
                                     std::string_view message_id, std::string_view data,
                                     absl::Duration timeout);

  // The stream's message count, sequence range and leader. Errors: NOT_FOUND for no such
  // stream; UNAVAILABLE.
  absl::StatusOr<StreamState> GetStreamState(std::string_view stream);

  // Opens a reader of the whole stream (filter: its subjects, e.g. "bandit.events.>") that
  // delivers messages from `start_sequence` (>= 1) onward, in sequence order. Errors:
  // INVALID_ARGUMENT for start_sequence 0 or an empty filter; NOT_FOUND for no such stream;
  // UNAVAILABLE. Opening needs the cluster's meta leader (it creates a consumer).
  absl::StatusOr<std::unique_ptr<StreamReader>> OpenReader(std::string_view stream,
                                                           std::string_view filter_subject,
                                                           uint64_t start_sequence);

  // Whether the connection is up right now (it reconnects by itself when it is not). Only a
  // hint: it may change the moment after.
  bool connected() const;
  // The URLs given to Connect, joined by commas: what error messages name.
  const std::string& servers() const { return servers_; }
  // The largest message (headers + data) the server this client is connected to accepts
  // (its max_payload, 1 MiB by default), as announced when the connection was made.
  int64_t max_payload() const;

 private:
  friend class StreamReader;
  JetStreamClient(JetStreamOptions options, __natsConnection* nc, __jsCtx* js);

  // Takes a reader's subscription out of the connection's table (no message is delivered to
  // it from then on) and keeps it until FreeRetired can free it safely (see the top of this
  // file). Never deletes the consumer behind it: that needs the cluster, and an abandoned
  // consumer is removed by its inactivity threshold. Any thread.
  void Retire(__natsSubscription* sub);
  // Frees the retired subscriptions once a flush round trip started after their retirement
  // completes; keeps them for a later call when it does not (connection down, no PONG within
  // `wait`). Any thread; waits at most `wait`.
  void FreeRetired(absl::Duration wait);

  const JetStreamOptions options_;
  const std::string servers_;
  __natsConnection* const nc_;
  __jsCtx* const js_;
  absl::Mutex retired_mu_;
  std::vector<__natsSubscription*> retired_ ABSL_GUARDED_BY(retired_mu_);
};

// Delivers a stream in sequence order from a start sequence, resuming by itself after the
// consumer behind it is lost. The consumer is an ephemeral pull consumer without acks, held in
// memory by one server: cheap, and disposable, because the position that matters is the
// replica's own cursor (next_sequence(), which the caller persists with its effects). When
// that server dies, its heartbeats stop, the reader notices and creates a new consumer at
// next_sequence() on a live server; messages it already delivered are skipped, a consumer
// sequence that jumps (a message lost in flight) makes it start over from next_sequence().
//
// Threading: one thread at a time.
class StreamReader {
 public:
  StreamReader(const StreamReader&) = delete;
  StreamReader& operator=(const StreamReader&) = delete;
  ~StreamReader();  // deletes the consumer when the cluster is reachable

  // Up to `max_messages` messages from next_sequence() on, waiting up to `max_wait` for the
  // first one; an empty vector when none arrived in that time (nothing new, or the consumer
  // was being re-created). Delivered messages advance next_sequence(). Errors (next_sequence()
  // unchanged): OUT_OF_RANGE when the stream no longer holds next_sequence() (retention removed
  // it: catch up from a snapshot); UNAVAILABLE when no consumer can be created (no meta leader,
  // the connection down): call again later.
  absl::StatusOr<std::vector<LogMessage>> Next(int max_messages, absl::Duration max_wait);

  // The sequence the next delivered message will have.
  uint64_t next_sequence() const { return next_sequence_; }
  // How many consumers this reader created (1 + re-creations after failures), for tests and
  // metrics.
  int consumers_created() const { return consumers_created_; }

 private:
  friend class JetStreamClient;
  StreamReader(JetStreamClient* client, std::string stream, std::string filter,
               uint64_t start_sequence);
  absl::Status CreateConsumer();
  // Stops using the consumer: its subscription is retired (JetStreamClient::Retire), never
  // destroyed here, and the consumer is left to its inactivity threshold.
  void DropConsumer();

  JetStreamClient* const client_;
  const std::string stream_;
  const std::string filter_;
  uint64_t next_sequence_;
  // Bound to a consumer this reader created (js_AddConsumer), so unsubscribing never deletes
  // the consumer as a side effect (libnats does for consumers it created itself).
  __natsSubscription* sub_ = nullptr;
  std::string consumer_;  // sub_'s consumer name
  uint64_t last_consumer_sequence_ = 0;  // of sub_'s consumer
  int consumers_created_ = 0;
};

}  // namespace server::replicated

#endif  // SERVER_REPLICATED_JETSTREAM_CLIENT_H_
