// Runs a JetStream cluster of real nats-server processes on loopback for integration tests.
//
// Start writes one config file per node into a fresh temporary root (mkdtemp under /tmp): its
// server name (n0, n1, ...), a client port, a monitoring (HTTP) port and a cluster port, all
// free loopback ports chosen once and kept across restarts (clients and routes name them), its
// own JetStream store directory (root/nI/jetstream), and routes to every node. Each node's
// stdout/stderr goes to root/nI.log. Start returns once every node answers its monitoring
// endpoint and all of them report the same JetStream meta leader.
//
// Kill(i) is SIGKILL (no shutdown code runs: a crash); Restart(i) starts node i again on the
// same ports and store directory and waits until it reports a meta leader again. The destructor
// kills every running node and removes the root.
//
// Waiting: never on the wall clock. Conditions are read from the nodes' monitoring endpoints
// (/jsz, /healthz); between two probes the harness blocks until a node writes to its log
// (inotify on the root; leader elections, peers lost and found are all logged) or at most
// poll.max_wait, for at most poll.max_polls probes (PollPolicy, server_harness.h).
//
// Threading: one thread (the test's) drives the harness.
#ifndef TESTS_INTEGRATION_NATS_CLUSTER_H_
#define TESTS_INTEGRATION_NATS_CLUSTER_H_

#include <sys/types.h>

#include <chrono>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "tests/integration/server_harness.h"

namespace integration {

struct NatsClusterOptions {
  // Path of nats-server. Default: FindNatsServer().
  std::string binary;
  int nodes = 3;
  PollPolicy poll;
};

// $BANDIT_NATS_SERVER when set, else /usr/sbin/nats-server or /usr/bin/nats-server when
// executable, else "" (tests then GTEST_SKIP, saying so).
std::string FindNatsServer();

// What a node's /jsz?accounts=true&streams=true&consumers=true says, the parts the tests use.
struct JetStreamView {
  std::string meta_leader;    // "" when this node knows no meta leader
  std::string stream_leader;  // of the stream asked for; "" when it has none or is unknown here
  bool has_stream = false;    // the stream asked for is known to this node
  uint64_t stream_last_seq = 0;
  int consumers_hosted = 0;  // consumers of the stream this node holds a replica of
};

class NatsCluster {
 public:
  // Errors: FAILED_PRECONDITION when there is no nats-server binary; UNAVAILABLE (with the
  // nodes' log tails) when the cluster does not form a meta leader within the poll bound.
  static absl::StatusOr<std::unique_ptr<NatsCluster>> Start(const NatsClusterOptions& options);

  NatsCluster(const NatsCluster&) = delete;
  NatsCluster& operator=(const NatsCluster&) = delete;
  ~NatsCluster();

  int size() const { return static_cast<int>(nodes_.size()); }
  // Client URLs of every node (running or not), as a client's server list: nats://127.0.0.1:P.
  std::vector<std::string> client_urls() const;
  std::string client_url(int node) const;
  std::string server_name(int node) const;  // "n0", ...
  bool running(int node) const;

  // SIGKILL and reap. FAILED_PRECONDITION when the node is not running.
  absl::Status Kill(int node);
  // Starts a killed node again (same ports, same store) and, with wait_for_meta_leader, waits
  // until it reports the meta leader the others report (without: until it answers its
  // monitoring port, for restarting a cluster that has no quorum yet). FAILED_PRECONDITION when
  // it is running; UNAVAILABLE when it does not come up or rejoin within the poll bound.
  absl::Status Restart(int node, bool wait_for_meta_leader = true);

  // Waits until every running node reports the same meta leader, itself a running node.
  absl::Status WaitForMetaLeader();
  // Waits until node `node` reports `stream` without a leader (after quorum loss, the leader
  // steps down): what makes a publish fail with nothing appended anywhere.
  absl::Status WaitForNoStreamLeader(int node, const std::string& stream);
  // Waits until every running node knows `stream`, names the same running node as its leader
  // and reports last sequence >= min_last_seq (the replicas caught up).
  absl::Status WaitForStreamCurrent(const std::string& stream, uint64_t min_last_seq);

  // One /jsz probe of a running node. UNAVAILABLE when it does not answer.
  absl::StatusOr<JetStreamView> Inspect(int node, const std::string& stream) const;
  // GET http://127.0.0.1:<monitor port><path> on a node: the body of a 200 answer, else
  // UNAVAILABLE with the status line.
  absl::StatusOr<std::string> HttpGet(int node, const std::string& path) const;

  // Last bytes of a node's log, and of every node's, for failure messages.
  std::string LogTail(int node, size_t max_bytes = 2000) const;
  std::string AllLogTails(size_t max_bytes = 1500) const;

 private:
  struct Node {
    std::string name;
    int client_port = 0;
    int monitor_port = 0;
    int cluster_port = 0;
    std::string config_file;
    std::string log_file;
    pid_t pid = -1;
  };
  NatsCluster(NatsClusterOptions options, std::string root);
  absl::Status WriteConfigs();
  absl::Status Launch(int node);
  // Probes `check` until it returns true; between probes waits for log activity. The error
  // names `what` and carries the last probe's description and the log tails.
  absl::Status WaitUntil(const std::string& what,
                         const std::function<absl::StatusOr<bool>(std::string* last)>& check);
  void AwaitLogActivity() const;
  bool IsRunningNode(const std::string& name) const;

  NatsClusterOptions options_;
  std::string root_;
  std::vector<Node> nodes_;
  int inotify_fd_ = -1;
};

}  // namespace integration

#endif  // TESTS_INTEGRATION_NATS_CLUSTER_H_
