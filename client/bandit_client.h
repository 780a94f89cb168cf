// BanditClient: a thin, synchronous wrapper over the bandit.v1.BanditService gRPC stub.
//
// Every RPC becomes one method returning absl::Status / absl::StatusOr<Response>. The gRPC status
// is converted to absl::Status exactly once, here, keeping its code and message unchanged (the
// numeric codes of grpc::StatusCode and absl::StatusCode are the same canonical codes).
//
// Deadlines: every unary attempt gets its own deadline of ClientOptions::deadline; the streaming
// calls (RewardStream, ExportDecisions) get ClientOptions::stream_deadline for the whole stream.
//
// Retries: only calls that are safe to repeat are retried, and only on UNAVAILABLE or
// DEADLINE_EXCEEDED (the server was not reached, or did not answer in time):
//   - GetModel, ListModels, GetRegret, GetArm: reads.
//   - Reward: the server keeps the first reward of an event, so a repeat is reported as
//     `duplicate = true` and changes nothing. (A retried Reward whose first attempt was in fact
//     applied therefore answers duplicate = true.)
//   - Activate: a repeat finds the decision active and answers already_active = true.
//   - ExportDecisions: retried only while no record has been delivered to the callback yet;
//     after the first record the stream's failure is returned, because a restart would repeat
//     records.
// Never retried: CreateModel, UpdateModel, DeleteModel, ImportModel (a repeat may observe its own
// first attempt, e.g. ALREADY_EXISTS), Choose (each call is a new decision), RewardStream (the
// summary counts would no longer describe one pass over the input).
// Retry attempts wait initial_backoff, then twice that, ... capped at max_backoff (no jitter: the
// client is a CLI and test tool, not a fleet).
//
// Threading: a BanditClient is thread-safe once constructed; all methods are const and may be
// called concurrently from any number of threads (the gRPC channel and stub are thread-safe and
// each call uses its own grpc::ClientContext). Methods block the calling thread.
#ifndef CLIENT_BANDIT_CLIENT_H_
#define CLIENT_BANDIT_CLIENT_H_

#include <grpcpp/grpcpp.h>

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/functional/function_ref.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "absl/types/span.h"
#include "bandit/v1/bandit.grpc.pb.h"

namespace bandit::client {

struct ClientOptions {
  // gRPC target, e.g. "localhost:50051" or "dns:///bandit.internal:50051". Must be non-empty.
  std::string target = "localhost:50051";
  // Deadline of each unary attempt (each retry gets a fresh one). Must be > 0.
  absl::Duration deadline = absl::Seconds(2);
  // Deadline of a whole streaming call (RewardStream, ExportDecisions). Must be > 0;
  // absl::InfiniteDuration() means none.
  absl::Duration stream_deadline = absl::Minutes(10);
  // Retries after the first attempt of a retryable call (so at most max_retries + 1 attempts).
  // Must be >= 0; 0 disables retries.
  int max_retries = 3;
  // Wait before the first retry; doubled per retry up to max_backoff. 0 < initial <= max.
  absl::Duration initial_backoff = absl::Milliseconds(20);
  absl::Duration max_backoff = absl::Seconds(1);
  // When non-empty, sent on every call as "authorization: Bearer <bearer_token>" metadata.
  std::string bearer_token;
  // Channel credentials; null means insecure (plaintext), the default for a local server,
  // unless `tls` is set.
  std::shared_ptr<grpc::ChannelCredentials> credentials;
  // TLS (a server started with tls_cert), used when `credentials` is null and `tls` is true.
  // tls_ca_pem: PEM of the CA(s) that verify the server's certificate; empty means the system's
  // roots. tls_cert_pem + tls_key_pem: the client's certificate and key for mutual TLS (both or
  // neither). tls_server_name: the name checked against the server's certificate instead of the
  // target's host (e.g. connecting by IP to a certificate issued for a name); empty: the host.
  bool tls = false;
  std::string tls_ca_pem;
  std::string tls_cert_pem;
  std::string tls_key_pem;
  std::string tls_server_name;
};

// Converts a gRPC status to an absl::Status with the same code and message.
absl::Status FromGrpcStatus(const grpc::Status& status);

class BanditClient {
 public:
  // Validates `options` (INVALID_ARGUMENT when a field is out of range, or when only one of
  // tls_cert_pem / tls_key_pem is set) and creates the channel.
  // Does not wait for the server: the connection is made lazily, and a server that is down shows
  // up as UNAVAILABLE on the first call.
  static absl::StatusOr<std::unique_ptr<BanditClient>> Connect(const ClientOptions& options);

  BanditClient(const BanditClient&) = delete;
  BanditClient& operator=(const BanditClient&) = delete;

  const ClientOptions& options() const { return options_; }

  // Model management. Not retried (see the file comment).
  absl::StatusOr<bandit::v1::Model> CreateModel(const bandit::v1::ModelSpec& spec) const;
  absl::StatusOr<bandit::v1::Model> UpdateModel(const bandit::v1::ModelSpec& spec) const;
  absl::Status DeleteModel(const std::string& name) const;
  absl::StatusOr<bandit::v1::ImportModelResponse> ImportModel(
      const bandit::v1::ModelSnapshot& snapshot, bool create) const;

  // A checkpoint of the server's data directory into `directory` (absolute, inside the server's
  // checkpoint_root). Not retried: a repeat after a lost answer would find ALREADY_EXISTS.
  absl::StatusOr<bandit::v1::CreateCheckpointResponse> CreateCheckpoint(
      const std::string& directory) const;

  // Task groups. Create and delete are not retried; get and list are.
  absl::StatusOr<bandit::v1::TaskGroup> CreateGroup(const bandit::v1::TaskGroup& group) const;
  absl::Status DeleteGroup(const std::string& name) const;
  absl::StatusOr<bandit::v1::GetGroupResponse> GetGroup(const std::string& name) const;
  absl::StatusOr<bandit::v1::ListGroupsResponse> ListGroups() const;

  // Reads. Retried.
  absl::StatusOr<bandit::v1::Model> GetModel(const std::string& name) const;
  absl::StatusOr<bandit::v1::ListModelsResponse> ListModels() const;
  absl::StatusOr<bandit::v1::GetRegretResponse> GetRegret(const std::string& model) const;
  absl::StatusOr<bandit::v1::GetArmResponse> GetArm(const bandit::v1::GetArmRequest& request) const;

  // One decision. Never retried: on UNAVAILABLE / DEADLINE_EXCEEDED the decision may or may not
  // have been made; the caller may repeat it with the same event_id and get ALREADY_EXISTS if it
  // was.
  absl::StatusOr<bandit::v1::ChooseResponse> Choose(const bandit::v1::ChooseRequest& request) const;

  // One reward. Retried (first reward wins on the server).
  absl::StatusOr<bandit::v1::RewardResponse> Reward(const bandit::v1::RewardRequest& request) const;

  // Marks a deferred decision as shown. Retried (a repeat answers already_active = true).
  absl::StatusOr<bandit::v1::ActivateResponse> Activate(
      const bandit::v1::ActivateRequest& request) const;

  // Streams `rewards` in order and returns the server's summary. Not retried.
  absl::StatusOr<bandit::v1::RewardStreamSummary> RewardStream(
      absl::Span<const bandit::v1::RewardRequest> rewards) const;
  // Generator form: `next` fills its argument and returns true, or returns false at the end.
  // `next` runs on the calling thread, between writes.
  absl::StatusOr<bandit::v1::RewardStreamSummary> RewardStream(
      absl::FunctionRef<bool(bandit::v1::RewardRequest&)> next) const;

  // Streams the decision log of `request.model()`, calling `on_record` once per record, in the
  // server's order, on the calling thread. If `on_record` returns a non-OK status the stream is
  // cancelled and that status is returned. Returns OK after the last record.
  absl::Status ExportDecisions(
      const bandit::v1::ExportDecisionsRequest& request,
      absl::FunctionRef<absl::Status(const bandit::v1::DecisionRecord&)> on_record) const;

 private:
  BanditClient(const ClientOptions& options, std::shared_ptr<grpc::Channel> channel);

  // Sets the deadline and metadata of one attempt.
  void Prepare(grpc::ClientContext& context, absl::Duration deadline) const;
  // Runs `attempt` (one RPC on a fresh context) once, or with retries when `retryable`.
  absl::Status Call(bool retryable,
                    absl::FunctionRef<grpc::Status(grpc::ClientContext&)> attempt) const;
  // The wait before retry number `retry` (0-based).
  absl::Duration Backoff(int retry) const;

  const ClientOptions options_;
  const std::shared_ptr<grpc::Channel> channel_;
  const std::unique_ptr<bandit::v1::BanditService::Stub> stub_;
};

}  // namespace bandit::client

#endif  // CLIENT_BANDIT_CLIENT_H_
