#include "server/replicated/jetstream_client.h"

#include <nats/nats.h>

#include <algorithm>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

namespace server::replicated {
namespace {

constexpr char kMsgIdHeader[] = "Nats-Msg-Id";
constexpr jsErrCode kNoJsError = static_cast<jsErrCode>(0);
// A consumer the reader abandoned (its server died, or a gap) is removed by the cluster after
// this long without pull requests, so re-creations leave no garbage behind.
constexpr int64_t kConsumerInactiveNs = 30LL * 1000 * 1000 * 1000;
// How long freeing retired subscriptions waits for its flush round trip (a loopback or LAN
// round trip takes well under a millisecond; when it does not come, they wait for a later call).
constexpr absl::Duration kRetiredFlushWait = absl::Milliseconds(200);

int64_t Millis(absl::Duration d) { return std::max<int64_t>(1, absl::ToInt64Milliseconds(d)); }
int64_t Nanos(absl::Duration d) { return absl::ToInt64Nanoseconds(d); }

// libnats' own description of the last error on this thread (it keeps one per thread).
std::string LastErrorText(natsStatus s) {
  natsStatus last = NATS_OK;
  const char* text = nats_GetLastError(&last);
  std::string out = natsStatus_GetText(s);
  if (text != nullptr && *text != '\0' && last == s) absl::StrAppend(&out, ": ", text);
  return out;
}

// One place decides what a libnats failure means to our callers: anything that says "the
// cluster did not answer in time" is UNAVAILABLE (retry later), with the operation, the stream
// and the servers in the message.
absl::Status ToStatus(natsStatus s, jsErrCode jerr, const std::string& what,
                      const std::string& stream, const std::string& servers) {
  std::string message = absl::StrCat("JetStream ", what, " (stream ", stream, ", servers ",
                                     servers, "): ", LastErrorText(s));
  if (jerr != 0) absl::StrAppend(&message, " [JetStream error code ", static_cast<int>(jerr), "]");
  // libnats reports "no responders" to a publish or API request as JSNotEnabledErr too, but in
  // a cluster it means no server is taking that subject right now (no stream leader between
  // elections, no meta leader): retry later.
  if (s == NATS_NO_RESPONDERS) return absl::UnavailableError(message);
  switch (jerr) {
    case JSStreamNotFoundErr:
      return absl::NotFoundError(message);
    case JSClusterNotAvailErr:
    case JSClusterNoPeersErr:
    case JSClusterNotLeaderErr:
    case JSStreamOfflineErr:
    case JSInsufficientResourcesErr:
      return absl::UnavailableError(message);
    case JSNotEnabledErr:
    case JSNotEnabledForAccountErr:
    case JSStreamReplicasNotSupportedErr:
      return absl::FailedPreconditionError(message);
    default:
      break;
  }
  switch (s) {
    case NATS_TIMEOUT:
    case NATS_NO_RESPONDERS:
    case NATS_CONNECTION_CLOSED:
    case NATS_CONNECTION_DISCONNECTED:
    case NATS_NO_SERVER:
    case NATS_STALE_CONNECTION:
    case NATS_IO_ERROR:
    case NATS_MISSED_HEARTBEAT:
    case NATS_DRAINING:
    case NATS_SLOW_CONSUMER:
    case NATS_INSUFFICIENT_BUFFER:  // publishing while reconnecting (no reconnect buffer)
      return absl::UnavailableError(message);
    case NATS_NOT_FOUND:
      return absl::NotFoundError(message);
    case NATS_INVALID_ARG:
    case NATS_INVALID_SUBJECT:
    case NATS_MAX_PAYLOAD:  // headers + data over the server's max_payload: never fits
      return absl::InvalidArgumentError(message);
    default:
      return absl::InternalError(message);
  }
}

// Frees a libnats object on scope exit.
template <typename T, void (*Destroy)(T*)>
struct Owned {
  T* p = nullptr;
  ~Owned() {
    if (p != nullptr) Destroy(p);
  }
};

absl::Status ValidateSpec(const StreamSpec& spec) {
  if (spec.name.empty()) return absl::InvalidArgumentError("stream spec: name is empty");
  if (spec.name.find_first_of(" .*>\t\r\n") != std::string::npos) {
    return absl::InvalidArgumentError(
        absl::StrCat("stream spec: name '", spec.name, "' may not contain spaces, '.', '*' or '>'"));
  }
  if (spec.subjects.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("stream spec ", spec.name, ": subjects is empty"));
  }
  for (const std::string& s : spec.subjects) {
    if (s.empty()) {
      return absl::InvalidArgumentError(
          absl::StrCat("stream spec ", spec.name, ": subjects has an empty subject"));
    }
  }
  if (spec.replicas < 1 || spec.replicas > 5) {
    return absl::InvalidArgumentError(absl::StrCat("stream spec ", spec.name, ": replicas ",
                                                   spec.replicas, " is outside [1, 5]"));
  }
  if (spec.duplicate_window <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        absl::StrCat("stream spec ", spec.name, ": duplicate_window must be positive"));
  }
  if (spec.max_age < absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        absl::StrCat("stream spec ", spec.name, ": max_age must not be negative"));
  }
  return absl::OkStatus();
}

// The first field in which the existing stream's configuration differs from spec, or "".
std::string ConfigDifference(const StreamSpec& spec, const jsStreamConfig& have) {
  std::set<std::string> want_subjects(spec.subjects.begin(), spec.subjects.end());
  std::set<std::string> have_subjects;
  for (int i = 0; i < have.SubjectsLen; ++i) have_subjects.insert(have.Subjects[i]);
  if (want_subjects != have_subjects) {
    return absl::StrCat("subjects: stream has [", absl::StrJoin(have_subjects, ", "),
                        "], spec wants [", absl::StrJoin(want_subjects, ", "), "]");
  }
  if (have.Replicas != spec.replicas) {
    return absl::StrCat("replicas: stream has ", have.Replicas, ", spec wants ", spec.replicas);
  }
  if (have.Storage != js_FileStorage) return "storage: stream is not on file storage";
  if (have.Retention != js_LimitsPolicy) return "retention: stream does not use limits";
  if (have.Duplicates != Nanos(spec.duplicate_window)) {
    return absl::StrCat("duplicate_window: stream has ", have.Duplicates, " ns, spec wants ",
                        Nanos(spec.duplicate_window), " ns");
  }
  if (have.MaxAge != Nanos(spec.max_age)) {
    return absl::StrCat("max_age: stream has ", have.MaxAge, " ns, spec wants ",
                        Nanos(spec.max_age), " ns");
  }
  if (have.MaxBytes != spec.max_bytes) {
    return absl::StrCat("max_bytes: stream has ", have.MaxBytes, ", spec wants ", spec.max_bytes);
  }
  if (have.MaxMsgs != spec.max_messages) {
    return absl::StrCat("max_messages: stream has ", have.MaxMsgs, ", spec wants ",
                        spec.max_messages);
  }
  if (!have.DenyDelete || !have.DenyPurge) {
    return "deny_delete / deny_purge: stream allows removing messages from inside the log";
  }
  return "";
}

}  // namespace

JetStreamClient::JetStreamClient(JetStreamOptions options, natsConnection* nc, jsCtx* js)
    : options_(std::move(options)),
      servers_(absl::StrJoin(options_.urls, ",")),
      nc_(nc),
      js_(js) {}

JetStreamClient::~JetStreamClient() {
  jsCtx_Destroy(js_);
  // Close joins the connection's delivery thread: nothing can deliver to a retired
  // subscription after it.
  natsConnection_Close(nc_);
  {
    absl::MutexLock lock(&retired_mu_);
    for (natsSubscription* sub : retired_) natsSubscription_Destroy(sub);
    retired_.clear();
  }
  natsConnection_Destroy(nc_);
}

int64_t JetStreamClient::max_payload() const { return natsConnection_GetMaxPayload(nc_); }

void JetStreamClient::Retire(natsSubscription* sub) {
  // Out of the connection's table: the delivery thread no longer finds it for a new message.
  // (It fails only when the subscription is out already, or the connection is closed, when
  // there is no delivery thread.) A bound subscription: no consumer deletion.
  static_cast<void>(natsSubscription_Unsubscribe(sub));
  absl::MutexLock lock(&retired_mu_);
  retired_.push_back(sub);
}

void JetStreamClient::FreeRetired(absl::Duration wait) {
  std::vector<natsSubscription*> subs;
  {
    absl::MutexLock lock(&retired_mu_);
    subs.swap(retired_);
  }
  if (subs.empty()) return;
  // Each of `subs` left the table before this PING was written, so the delivery thread (the
  // same one, or a newer one, started only after a reconnect joined the old) parses the PONG
  // after finishing any message it had already looked up for them: then nothing refers to
  // them but us. Without a connection the flush could only time out: try again later.
  if (connected() && natsConnection_FlushTimeout(nc_, Millis(wait)) == NATS_OK) {
    for (natsSubscription* sub : subs) natsSubscription_Destroy(sub);
    return;
  }
  absl::MutexLock lock(&retired_mu_);
  retired_.insert(retired_.end(), subs.begin(), subs.end());
}

absl::StatusOr<std::unique_ptr<JetStreamClient>> JetStreamClient::Connect(
    const JetStreamOptions& options) {
  const std::string servers = absl::StrJoin(options.urls, ",");
  if (options.urls.empty()) return absl::InvalidArgumentError("JetStream: no server URLs given");
  for (const std::string& url : options.urls) {
    if (url.empty() || url.find_first_of(", \t") != std::string::npos) {
      return absl::InvalidArgumentError(absl::StrCat("JetStream: malformed server URL '", url, "'"));
    }
  }
  Owned<natsOptions, natsOptions_Destroy> opts;
  natsStatus s = natsOptions_Create(&opts.p);
  std::vector<const char*> urls;
  for (const std::string& url : options.urls) urls.push_back(url.c_str());
  if (s == NATS_OK) s = natsOptions_SetServers(opts.p, urls.data(), static_cast<int>(urls.size()));
  if (s == NATS_OK) s = natsOptions_SetName(opts.p, options.connection_name.c_str());
  if (s == NATS_OK) s = natsOptions_SetTimeout(opts.p, Millis(options.connect_timeout));
  if (s == NATS_OK) s = natsOptions_SetMaxReconnect(opts.p, -1);
  if (s == NATS_OK) s = natsOptions_SetReconnectWait(opts.p, Millis(options.reconnect_wait));
  // No reconnect buffer: by default libnats keeps publishes made while reconnecting (8 MB) and
  // sends them once connected again, so a publish answered UNAVAILABLE (its PubAck timed out)
  // could be stored minutes later, possibly beyond the duplicate window. With size 0 a publish
  // while disconnected fails at once (the size check is `buffered >= size`; glibc's malloc(0)
  // gives the empty buffer a valid pointer).
  if (s == NATS_OK) s = natsOptions_SetReconnectBufSize(opts.p, 0);
  // Publishes waiting for their PubAck fail as soon as the connection drops, instead of
  // waiting out their timeout (same outcome-unknown answer, sooner).
  if (s == NATS_OK) s = natsOptions_SetFailRequestsOnDisconnect(opts.p, true);
  if (s != NATS_OK) return ToStatus(s, kNoJsError, "connection options", "-", servers);

  natsConnection* nc = nullptr;
  s = natsConnection_Connect(&nc, opts.p);
  if (s != NATS_OK) return ToStatus(s, kNoJsError, "connect", "-", servers);
  jsOptions jo;
  jsOptions_Init(&jo);
  jo.Wait = Millis(options.request_timeout);
  jsCtx* js = nullptr;
  s = natsConnection_JetStream(&js, nc, &jo);
  if (s != NATS_OK) {
    natsConnection_Destroy(nc);
    return ToStatus(s, kNoJsError, "context", "-", servers);
  }
  return std::unique_ptr<JetStreamClient>(new JetStreamClient(options, nc, js));
}

bool JetStreamClient::connected() const {
  return natsConnection_Status(nc_) == NATS_CONN_STATUS_CONNECTED;
}

absl::Status JetStreamClient::EnsureStream(const StreamSpec& spec) {
  if (absl::Status v = ValidateSpec(spec); !v.ok()) return v;
  for (int attempt = 0; attempt < 2; ++attempt) {
    Owned<jsStreamInfo, jsStreamInfo_Destroy> info;
    jsErrCode jerr = kNoJsError;
    natsStatus s = js_GetStreamInfo(&info.p, js_, spec.name.c_str(), nullptr, &jerr);
    if (s == NATS_OK) {
      const std::string diff = ConfigDifference(spec, *info.p->Config);
      if (!diff.empty()) {
        return absl::FailedPreconditionError(absl::StrCat(
            "JetStream stream ", spec.name, " exists with another configuration: ", diff,
            " (servers ", servers_, "); change it deliberately (nats stream edit), not at start"));
      }
      return absl::OkStatus();
    }
    if (s != NATS_NOT_FOUND && jerr != JSStreamNotFoundErr) {
      return ToStatus(s, jerr, "stream info", spec.name, servers_);
    }
    std::vector<const char*> subjects;
    for (const std::string& subject : spec.subjects) subjects.push_back(subject.c_str());
    jsStreamConfig cfg;
    jsStreamConfig_Init(&cfg);
    cfg.Name = spec.name.c_str();
    cfg.Subjects = subjects.data();
    cfg.SubjectsLen = static_cast<int>(subjects.size());
    cfg.Storage = js_FileStorage;
    cfg.Retention = js_LimitsPolicy;
    cfg.Replicas = spec.replicas;
    cfg.Duplicates = Nanos(spec.duplicate_window);
    cfg.MaxAge = Nanos(spec.max_age);
    cfg.MaxBytes = spec.max_bytes;
    cfg.MaxMsgs = spec.max_messages;
    cfg.Discard = js_DiscardOld;
    // The log has no holes: only retention removes messages, and only from the front.
    cfg.DenyDelete = true;
    cfg.DenyPurge = true;
    Owned<jsStreamInfo, jsStreamInfo_Destroy> created;
    jerr = kNoJsError;
    s = js_AddStream(&created.p, js_, &cfg, nullptr, &jerr);
    if (s == NATS_OK) return absl::OkStatus();
    // Another replica created it between our two requests: check its configuration.
    if (jerr == JSStreamNameExistErr) continue;
    return ToStatus(s, jerr, "stream create", spec.name, servers_);
  }
  return absl::UnavailableError(absl::StrCat("JetStream stream ", spec.name,
                                             " was created and removed concurrently (servers ",
                                             servers_, ")"));
}

absl::StatusOr<PublishAck> JetStreamClient::Publish(std::string_view stream,
                                                    std::string_view subject,
                                                    std::string_view message_id,
                                                    std::string_view data,
                                                    absl::Duration timeout) {
  if (subject.empty()) return absl::InvalidArgumentError("JetStream publish: subject is empty");
  if (message_id.empty()) {
    return absl::InvalidArgumentError("JetStream publish: message_id is empty");
  }
  const std::string subject_s(subject), id_s(message_id), stream_s(stream);
  jsPubOptions po;
  jsPubOptions_Init(&po);
  po.MsgId = id_s.c_str();
  po.MaxWait = Millis(timeout);
  // A subject taken by another stream must not land there silently.
  if (!stream_s.empty()) po.ExpectStream = stream_s.c_str();
  Owned<jsPubAck, jsPubAck_Destroy> ack;
  jsErrCode jerr = kNoJsError;
  natsStatus s = js_Publish(&ack.p, js_, subject_s.c_str(), data.data(),
                            static_cast<int>(data.size()), &po, &jerr);
  if (s != NATS_OK) {
    return ToStatus(s, jerr, absl::StrCat("publish of ", id_s, " on ", subject_s), stream_s,
                    servers_);
  }
  return PublishAck{ack.p->Sequence, ack.p->Duplicate};
}

absl::StatusOr<StreamState> JetStreamClient::GetStreamState(std::string_view stream) {
  const std::string name(stream);
  Owned<jsStreamInfo, jsStreamInfo_Destroy> info;
  jsErrCode jerr = kNoJsError;
  natsStatus s = js_GetStreamInfo(&info.p, js_, name.c_str(), nullptr, &jerr);
  if (s != NATS_OK) return ToStatus(s, jerr, "stream info", name, servers_);
  StreamState state;
  state.messages = info.p->State.Msgs;
  state.first_sequence = info.p->State.FirstSeq;
  state.last_sequence = info.p->State.LastSeq;
  if (info.p->Cluster != nullptr && info.p->Cluster->Leader != nullptr) {
    state.leader = info.p->Cluster->Leader;
  }
  return state;
}

absl::StatusOr<std::unique_ptr<StreamReader>> JetStreamClient::OpenReader(
    std::string_view stream, std::string_view filter_subject, uint64_t start_sequence) {
  if (start_sequence == 0) {
    return absl::InvalidArgumentError("JetStream reader: start_sequence must be >= 1");
  }
  if (filter_subject.empty()) {
    return absl::InvalidArgumentError("JetStream reader: filter_subject is empty");
  }
  std::unique_ptr<StreamReader> reader(new StreamReader(
      this, std::string(stream), std::string(filter_subject), start_sequence));
  if (absl::Status s = reader->CreateConsumer(); !s.ok()) return s;
  return reader;
}

StreamReader::StreamReader(JetStreamClient* client, std::string stream, std::string filter,
                           uint64_t start_sequence)
    : client_(client),
      stream_(std::move(stream)),
      filter_(std::move(filter)),
      next_sequence_(start_sequence) {}

StreamReader::~StreamReader() {
  const std::string consumer = consumer_;
  DropConsumer();
  // Delete the consumer (a request to the cluster) rather than leave it to its inactivity
  // threshold; skip it when the connection is down rather than wait out its timeout.
  if (!consumer.empty() && client_->connected()) {
    static_cast<void>(js_DeleteConsumer(client_->js_, stream_.c_str(), consumer.c_str(),
                                        nullptr, nullptr));
  }
  client_->FreeRetired(kRetiredFlushWait);
}

void StreamReader::DropConsumer() {
  if (sub_ == nullptr) return;
  // Never natsSubscription_Destroy here: the delivery thread may be inside a message for it.
  client_->Retire(sub_);
  sub_ = nullptr;
  consumer_.clear();
}

absl::Status StreamReader::CreateConsumer() {
  DropConsumer();
  client_->FreeRetired(kRetiredFlushWait);
  // Retention may have removed next_sequence_ already; a consumer would silently start at the
  // first message still held.
  absl::StatusOr<StreamState> state = client_->GetStreamState(stream_);
  if (!state.ok()) return state.status();
  if (state->first_sequence > next_sequence_) {
    return absl::OutOfRangeError(absl::StrCat(
        "JetStream stream ", stream_, " no longer holds sequence ", next_sequence_,
        " (oldest held: ", state->first_sequence, "); catch up from a snapshot"));
  }
  // Created here and then bound by name, not created by js_PullSubscribe: libnats deletes a
  // consumer it created when its subscription is unsubscribed, a blocking request to the
  // cluster that DropConsumer must not make (it runs when that cluster may not answer).
  jsConsumerConfig cfg;
  jsConsumerConfig_Init(&cfg);
  cfg.FilterSubject = filter_.c_str();
  cfg.DeliverPolicy = js_DeliverByStartSequence;
  cfg.OptStartSeq = next_sequence_;
  cfg.AckPolicy = js_AckNone;
  cfg.MemoryStorage = true;
  cfg.Replicas = 1;
  cfg.InactiveThreshold = kConsumerInactiveNs;
  Owned<jsConsumerInfo, jsConsumerInfo_Destroy> info;
  jsErrCode jerr = kNoJsError;
  natsStatus s = js_AddConsumer(&info.p, client_->js_, stream_.c_str(), &cfg, nullptr, &jerr);
  if (s != NATS_OK) {
    return ToStatus(s, jerr, absl::StrCat("consumer create at ", next_sequence_), stream_,
                    client_->servers_);
  }
  const std::string name = info.p->Name != nullptr ? info.p->Name : "";
  jsSubOptions so;
  jsSubOptions_Init(&so);
  so.Stream = stream_.c_str();
  so.Consumer = name.c_str();
  so.Config = cfg;  // libnats checks a bound consumer against it (memory storage: no default)
  natsSubscription* sub = nullptr;
  jerr = kNoJsError;
  s = js_PullSubscribe(&sub, client_->js_, filter_.c_str(), nullptr, nullptr, &so, &jerr);
  if (s != NATS_OK) {
    // The consumer stays behind until its inactivity threshold removes it.
    return ToStatus(s, jerr, absl::StrCat("subscribe to consumer ", name, " at ", next_sequence_),
                    stream_, client_->servers_);
  }
  sub_ = sub;
  consumer_ = name;
  last_consumer_sequence_ = 0;
  ++consumers_created_;
  return absl::OkStatus();
}

absl::StatusOr<std::vector<LogMessage>> StreamReader::Next(int max_messages,
                                                          absl::Duration max_wait) {
  std::vector<LogMessage> out;
  if (max_messages <= 0) return out;
  if (sub_ == nullptr) {
    if (absl::Status s = CreateConsumer(); !s.ok()) return s;
  }
  jsFetchRequest req;
  jsFetchRequest_Init(&req);
  req.Batch = max_messages;
  req.Expires = Nanos(std::max(max_wait, absl::Milliseconds(1)));
  // Heartbeats from the consumer's server while the request waits: when they stop, that server
  // is gone and the fetch ends with NATS_MISSED_HEARTBEAT instead of timing out forever.
  if (max_wait >= absl::Milliseconds(40)) req.Heartbeat = req.Expires / 4;
  natsMsgList list{nullptr, 0};
  natsStatus s = natsSubscription_FetchRequest(&list, sub_, &req);
  if (s == NATS_TIMEOUT) return out;  // nothing new
  if (s != NATS_OK) {
    // The consumer or its server is gone (missed heartbeats, "consumer deleted", connection
    // lost): start a new one at next_sequence_ on the next call.
    DropConsumer();
    return out;
  }
  absl::Status gap = absl::OkStatus();
  for (int i = 0; i < list.Count; ++i) {
    natsMsg* msg = list.Msgs[i];
    Owned<jsMsgMetaData, jsMsgMetaData_Destroy> meta;
    if (natsMsg_GetMetaData(&meta.p, msg) != NATS_OK) {
      DropConsumer();
      break;
    }
    const uint64_t stream_seq = meta.p->Sequence.Stream;
    const uint64_t consumer_seq = meta.p->Sequence.Consumer;
    if (consumer_seq != last_consumer_sequence_ + 1) {
      // A delivery went missing between the server and us: the rest of this batch cannot be
      // trusted to follow; start over from what we have.
      DropConsumer();
      break;
    }
    last_consumer_sequence_ = consumer_seq;
    if (stream_seq < next_sequence_) continue;  // already delivered
    if (stream_seq > next_sequence_) {
      gap = absl::OutOfRangeError(absl::StrCat(
          "JetStream stream ", stream_, " skipped from sequence ", next_sequence_, " to ",
          stream_seq, " (retention removed messages not yet read); catch up from a snapshot"));
      DropConsumer();
      break;
    }
    LogMessage m;
    m.sequence = stream_seq;
    m.subject = natsMsg_GetSubject(msg);
    const char* id = nullptr;
    if (natsMsgHeader_Get(msg, kMsgIdHeader, &id) == NATS_OK && id != nullptr) m.message_id = id;
    m.data.assign(natsMsg_GetData(msg), natsMsg_GetDataLength(msg));
    m.stored_time_ns = meta.p->Timestamp;
    out.push_back(std::move(m));
    ++next_sequence_;
  }
  natsMsgList_Destroy(&list);
  if (!gap.ok() && out.empty()) return gap;
  return out;
}

}  // namespace server::replicated
