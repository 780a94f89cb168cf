// jetstream_load: what the JetStream log costs, measured against a running cluster
// (deploy/nats/README.md, "On one host"). Prints, each against the same run's plain NATS
// request/reply round trip (the floor any acknowledged append pays):
//   - sequential acknowledged publishes (one in flight): latency p50 / p99 and the ratio to the RTT;
//   - concurrent publishers (--threads, each one in flight): appends per second;
//   - one StreamReader reading the stream from sequence 1: messages per second.
//
//   jetstream_load --urls=nats://127.0.0.1:4222,nats://127.0.0.1:4223,nats://127.0.0.1:4224
#include <nats/nats.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "server/replicated/jetstream_client.h"

ABSL_FLAG(std::string, urls, "nats://127.0.0.1:4222,nats://127.0.0.1:4223,nats://127.0.0.1:4224",
          "comma-separated client URLs of the cluster");
ABSL_FLAG(int, replicas, 3, "replicas of the load stream");
ABSL_FLAG(int, messages, 2000, "sequential publishes (and round trips) measured");
ABSL_FLAG(int, threads, 8, "concurrent publishers for the throughput run");
ABSL_FLAG(int, per_thread, 1000, "publishes per concurrent publisher");
ABSL_FLAG(int, payload_bytes, 300, "bytes per message (a decision record is ~200-500)");

namespace {

using Clock = std::chrono::steady_clock;
using server::replicated::JetStreamClient;

double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(p * static_cast<double>(v.size())))];
}

double Micros(Clock::duration d) {
  return std::chrono::duration<double, std::micro>(d).count();
}

void Echo(natsConnection* nc, natsSubscription*, natsMsg* msg, void*) {
  natsConnection_Publish(nc, natsMsg_GetReply(msg), natsMsg_GetData(msg),
                         natsMsg_GetDataLength(msg));
  natsMsg_Destroy(msg);
}

// Plain NATS request/reply through the cluster (responder and requester on different
// connections, like a publisher and the stream leader): microseconds per round trip.
std::vector<double> RoundTrips(const std::vector<std::string>& urls, int n,
                               const std::string& payload) {
  std::vector<const char*> servers;
  for (const std::string& u : urls) servers.push_back(u.c_str());
  natsOptions* opts = nullptr;
  natsOptions_Create(&opts);
  natsOptions_SetServers(opts, servers.data(), static_cast<int>(servers.size()));
  // Send each message at once rather than through libnats' flusher thread (which adds up to a
  // millisecond to a reply sent from a callback): the floor, not the library's batching.
  natsOptions_SetSendAsap(opts, true);
  natsConnection* responder = nullptr;
  natsConnection* requester = nullptr;
  std::vector<double> out;
  if (natsConnection_Connect(&responder, opts) != NATS_OK ||
      natsConnection_Connect(&requester, opts) != NATS_OK) {
    std::fprintf(stderr, "cannot connect for the round-trip baseline\n");
    return out;
  }
  natsSubscription* sub = nullptr;
  natsConnection_Subscribe(&sub, responder, "load.echo", Echo, nullptr);
  natsConnection_Flush(responder);
  natsConnection_Flush(requester);
  for (int i = 0; i < n + 100; ++i) {
    natsMsg* reply = nullptr;
    const auto start = Clock::now();
    natsStatus s = natsConnection_Request(&reply, requester, "load.echo", payload.data(),
                                          static_cast<int>(payload.size()), 5000);
    const auto end = Clock::now();
    if (s == NATS_OK && i >= 100) out.push_back(Micros(end - start));  // first 100: warm-up
    natsMsg_Destroy(reply);
  }
  natsSubscription_Destroy(sub);
  natsConnection_Destroy(requester);
  natsConnection_Destroy(responder);
  natsOptions_Destroy(opts);
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  const std::vector<std::string> urls = absl::StrSplit(absl::GetFlag(FLAGS_urls), ',');
  const std::string payload(static_cast<size_t>(absl::GetFlag(FLAGS_payload_bytes)), 'p');
  const int n = absl::GetFlag(FLAGS_messages);

  server::replicated::JetStreamOptions options;
  options.urls = urls;
  options.connection_name = "jetstream_load";
  absl::StatusOr<std::unique_ptr<JetStreamClient>> client = JetStreamClient::Connect(options);
  if (!client.ok()) {
    std::fprintf(stderr, "%s\n", client.status().ToString().c_str());
    return 1;
  }
  // A fresh stream per run, so sequences start at 1 and runs do not mix.
  const std::string stream = absl::StrCat("LOAD_", absl::ToUnixMillis(absl::Now()));
  server::replicated::StreamSpec spec;
  spec.name = stream;
  spec.subjects = {absl::StrCat("load.", stream, ".>")};
  spec.replicas = absl::GetFlag(FLAGS_replicas);
  if (absl::Status s = (*client)->EnsureStream(spec); !s.ok()) {
    std::fprintf(stderr, "%s\n", s.ToString().c_str());
    return 1;
  }
  const std::string subject = absl::StrCat("load.", stream, ".decision");

  const std::vector<double> rtt = RoundTrips(urls, n, payload);

  std::vector<double> publish;
  for (int i = 0; i < n + 100; ++i) {
    const auto start = Clock::now();
    absl::StatusOr<server::replicated::PublishAck> ack = (*client)->Publish(
        stream, subject, absl::StrCat("seq-", i), payload, absl::Seconds(5));
    const auto end = Clock::now();
    if (!ack.ok()) {
      std::fprintf(stderr, "%s\n", ack.status().ToString().c_str());
      return 1;
    }
    if (i >= 100) publish.push_back(Micros(end - start));
  }

  const int threads = absl::GetFlag(FLAGS_threads);
  const int per_thread = absl::GetFlag(FLAGS_per_thread);
  std::atomic<int> failures{0};
  const auto tp_start = Clock::now();
  std::vector<std::thread> workers;
  for (int t = 0; t < threads; ++t) {
    workers.emplace_back([&, t] {
      for (int i = 0; i < per_thread; ++i) {
        if (!(*client)->Publish(stream, subject, absl::StrCat("t", t, "-", i), payload,
                                absl::Seconds(5)).ok()) {
          failures.fetch_add(1);
        }
      }
    });
  }
  for (std::thread& w : workers) w.join();
  const double tp_seconds = std::chrono::duration<double>(Clock::now() - tp_start).count();
  const int appended = threads * per_thread - failures.load();

  const uint64_t total = static_cast<uint64_t>(n + 100 + appended);
  absl::StatusOr<std::unique_ptr<server::replicated::StreamReader>> reader =
      (*client)->OpenReader(stream, spec.subjects[0], 1);
  if (!reader.ok()) {
    std::fprintf(stderr, "%s\n", reader.status().ToString().c_str());
    return 1;
  }
  uint64_t read = 0;
  const auto rd_start = Clock::now();
  for (int fetch = 0; read < total && fetch < 100000; ++fetch) {
    absl::StatusOr<std::vector<server::replicated::LogMessage>> batch =
        (*reader)->Next(512, absl::Milliseconds(500));
    if (batch.ok()) read += batch->size();
  }
  const double rd_seconds = std::chrono::duration<double>(Clock::now() - rd_start).count();

  const double rtt50 = Percentile(rtt, 0.5), rtt99 = Percentile(rtt, 0.99);
  const double pub50 = Percentile(publish, 0.5), pub99 = Percentile(publish, 0.99);
  std::printf("stream %s, R=%d, %zu-byte messages, servers %s\n", stream.c_str(), spec.replicas,
              payload.size(), absl::GetFlag(FLAGS_urls).c_str());
  std::printf("plain NATS request/reply:   p50 %8.0f us  p99 %8.0f us  (%zu round trips)\n",
              rtt50, rtt99, rtt.size());
  std::printf("acknowledged publish:       p50 %8.0f us  p99 %8.0f us  (x%.1f / x%.1f the RTT)\n",
              pub50, pub99, rtt50 > 0 ? pub50 / rtt50 : 0, rtt99 > 0 ? pub99 / rtt99 : 0);
  std::printf("sequential publish rate:    %8.0f appends/s (1 in flight)\n",
              pub50 > 0 ? 1e6 / pub50 : 0);
  std::printf("%2d concurrent publishers:  %8.0f appends/s (%d failed; x%.1f the sequential rate)\n",
              threads, appended / tp_seconds, failures.load(),
              pub50 > 0 ? (appended / tp_seconds) / (1e6 / pub50) : 0);
  std::printf("reader from sequence 1:     %8.0f messages/s (%llu of %llu)\n",
              static_cast<double>(read) / rd_seconds, static_cast<unsigned long long>(read),
              static_cast<unsigned long long>(total));
  return failures.load() == 0 && read == total ? 0 : 1;
}
