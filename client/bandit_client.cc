#include "client/bandit_client.h"

#include <algorithm>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"

namespace bandit::client {
namespace {

bool IsRetryableCode(grpc::StatusCode code) {
  return code == grpc::StatusCode::UNAVAILABLE || code == grpc::StatusCode::DEADLINE_EXCEEDED;
}

}  // namespace

absl::Status FromGrpcStatus(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  // Both enums are the canonical codes with the same numbers (0..16); anything else is UNKNOWN.
  const int code = static_cast<int>(status.error_code());
  if (code < 0 || code > static_cast<int>(absl::StatusCode::kUnauthenticated)) {
    return absl::UnknownError(status.error_message());
  }
  return absl::Status(static_cast<absl::StatusCode>(code), status.error_message());
}

absl::StatusOr<std::unique_ptr<BanditClient>> BanditClient::Connect(const ClientOptions& options) {
  if (options.target.empty()) return absl::InvalidArgumentError("target is empty");
  if (options.deadline <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        absl::StrCat("deadline must be > 0, got ", absl::FormatDuration(options.deadline)));
  }
  if (options.stream_deadline <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError(absl::StrCat("stream_deadline must be > 0, got ",
                                                   absl::FormatDuration(options.stream_deadline)));
  }
  if (options.max_retries < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_retries must be >= 0, got ", options.max_retries));
  }
  if (options.initial_backoff <= absl::ZeroDuration() ||
      options.max_backoff < options.initial_backoff) {
    return absl::InvalidArgumentError(absl::StrCat("need 0 < initial_backoff <= max_backoff, got ",
                                                   absl::FormatDuration(options.initial_backoff),
                                                   " and ",
                                                   absl::FormatDuration(options.max_backoff)));
  }
  if (options.tls_cert_pem.empty() != options.tls_key_pem.empty()) {
    return absl::InvalidArgumentError(
        "tls_cert_pem and tls_key_pem go together (the client certificate of mutual TLS)");
  }
  std::shared_ptr<grpc::ChannelCredentials> credentials = options.credentials;
  if (credentials == nullptr && options.tls) {
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = options.tls_ca_pem;
    ssl.pem_cert_chain = options.tls_cert_pem;
    ssl.pem_private_key = options.tls_key_pem;
    credentials = grpc::SslCredentials(ssl);
  }
  if (credentials == nullptr) credentials = grpc::InsecureChannelCredentials();
  grpc::ChannelArguments args;
  if (!options.tls_server_name.empty()) args.SetSslTargetNameOverride(options.tls_server_name);
  // The client does its own retries, with the idempotency rules above; gRPC's transparent
  // retry policy would not know them.
  args.SetInt(GRPC_ARG_ENABLE_RETRIES, 0);
  std::shared_ptr<grpc::Channel> channel =
      grpc::CreateCustomChannel(options.target, credentials, args);
  if (channel == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat("cannot create a channel to ", options.target));
  }
  return std::unique_ptr<BanditClient>(new BanditClient(options, std::move(channel)));
}

BanditClient::BanditClient(const ClientOptions& options, std::shared_ptr<grpc::Channel> channel)
    : options_(options),
      channel_(std::move(channel)),
      stub_(v1::BanditService::NewStub(channel_)) {}

void BanditClient::Prepare(grpc::ClientContext& context, absl::Duration deadline) const {
  if (deadline != absl::InfiniteDuration()) {
    context.set_deadline(absl::ToChronoTime(absl::Now() + deadline));
  }
  if (!options_.bearer_token.empty()) {
    context.AddMetadata("authorization", absl::StrCat("Bearer ", options_.bearer_token));
  }
}

absl::Duration BanditClient::Backoff(int retry) const {
  absl::Duration wait = options_.initial_backoff;
  for (int i = 0; i < retry && wait < options_.max_backoff; ++i) wait *= 2;
  return std::min(wait, options_.max_backoff);
}

absl::Status BanditClient::Call(
    bool retryable, absl::FunctionRef<grpc::Status(grpc::ClientContext&)> attempt) const {
  const int attempts = retryable ? options_.max_retries + 1 : 1;
  grpc::Status status;
  for (int i = 0; i < attempts; ++i) {
    if (i > 0) absl::SleepFor(Backoff(i - 1));
    grpc::ClientContext context;
    Prepare(context, options_.deadline);
    status = attempt(context);
    if (status.ok() || !IsRetryableCode(status.error_code())) break;
  }
  return FromGrpcStatus(status);
}

absl::StatusOr<v1::Model> BanditClient::CreateModel(const v1::ModelSpec& spec) const {
  v1::CreateModelRequest request;
  *request.mutable_spec() = spec;
  v1::Model response;
  absl::Status status = Call(/*retryable=*/false, [&](grpc::ClientContext& context) {
    return stub_->CreateModel(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::Model> BanditClient::UpdateModel(const v1::ModelSpec& spec) const {
  v1::UpdateModelRequest request;
  *request.mutable_spec() = spec;
  v1::Model response;
  absl::Status status = Call(/*retryable=*/false, [&](grpc::ClientContext& context) {
    return stub_->UpdateModel(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::Status BanditClient::DeleteModel(const std::string& name) const {
  v1::DeleteModelRequest request;
  request.set_name(name);
  v1::DeleteModelResponse response;
  return Call(/*retryable=*/false, [&](grpc::ClientContext& context) {
    return stub_->DeleteModel(&context, request, &response);
  });
}

absl::StatusOr<v1::ImportModelResponse> BanditClient::ImportModel(const v1::ModelSnapshot& snapshot,
                                                                  bool create) const {
  v1::ImportModelRequest request;
  *request.mutable_snapshot() = snapshot;
  request.set_create(create);
  v1::ImportModelResponse response;
  absl::Status status = Call(/*retryable=*/false, [&](grpc::ClientContext& context) {
    return stub_->ImportModel(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::CreateCheckpointResponse> BanditClient::CreateCheckpoint(
    const std::string& directory) const {
  v1::CreateCheckpointRequest request;
  request.set_directory(directory);
  v1::CreateCheckpointResponse response;
  absl::Status status = Call(/*retryable=*/false, [&](grpc::ClientContext& context) {
    return stub_->CreateCheckpoint(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::Model> BanditClient::GetModel(const std::string& name) const {
  v1::GetModelRequest request;
  request.set_name(name);
  v1::Model response;
  absl::Status status = Call(/*retryable=*/true, [&](grpc::ClientContext& context) {
    response.Clear();
    return stub_->GetModel(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::ListModelsResponse> BanditClient::ListModels() const {
  v1::ListModelsRequest request;
  v1::ListModelsResponse response;
  absl::Status status = Call(/*retryable=*/true, [&](grpc::ClientContext& context) {
    response.Clear();
    return stub_->ListModels(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::TaskGroup> BanditClient::CreateGroup(const v1::TaskGroup& group) const {
  v1::CreateGroupRequest request;
  *request.mutable_group() = group;
  v1::TaskGroup response;
  absl::Status status = Call(/*retryable=*/false, [&](grpc::ClientContext& context) {
    return stub_->CreateGroup(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::Status BanditClient::DeleteGroup(const std::string& name) const {
  v1::DeleteGroupRequest request;
  request.set_name(name);
  v1::DeleteGroupResponse response;
  return Call(/*retryable=*/false, [&](grpc::ClientContext& context) {
    return stub_->DeleteGroup(&context, request, &response);
  });
}

absl::StatusOr<v1::GetGroupResponse> BanditClient::GetGroup(const std::string& name) const {
  v1::GetGroupRequest request;
  request.set_name(name);
  v1::GetGroupResponse response;
  absl::Status status = Call(/*retryable=*/true, [&](grpc::ClientContext& context) {
    response.Clear();
    return stub_->GetGroup(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::ListGroupsResponse> BanditClient::ListGroups() const {
  v1::ListGroupsRequest request;
  v1::ListGroupsResponse response;
  absl::Status status = Call(/*retryable=*/true, [&](grpc::ClientContext& context) {
    response.Clear();
    return stub_->ListGroups(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::GetRegretResponse> BanditClient::GetRegret(const std::string& model) const {
  v1::GetRegretRequest request;
  request.set_model(model);
  v1::GetRegretResponse response;
  absl::Status status = Call(/*retryable=*/true, [&](grpc::ClientContext& context) {
    response.Clear();
    return stub_->GetRegret(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::GetArmResponse> BanditClient::GetArm(const v1::GetArmRequest& request) const {
  v1::GetArmResponse response;
  absl::Status status = Call(/*retryable=*/true, [&](grpc::ClientContext& context) {
    response.Clear();
    return stub_->GetArm(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::ChooseResponse> BanditClient::Choose(const v1::ChooseRequest& request) const {
  v1::ChooseResponse response;
  absl::Status status = Call(/*retryable=*/false, [&](grpc::ClientContext& context) {
    return stub_->Choose(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::RewardResponse> BanditClient::Reward(const v1::RewardRequest& request) const {
  v1::RewardResponse response;
  absl::Status status = Call(/*retryable=*/true, [&](grpc::ClientContext& context) {
    response.Clear();
    return stub_->Reward(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::ActivateResponse> BanditClient::Activate(
    const v1::ActivateRequest& request) const {
  v1::ActivateResponse response;
  absl::Status status = Call(/*retryable=*/true, [&](grpc::ClientContext& context) {
    response.Clear();
    return stub_->Activate(&context, request, &response);
  });
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::RewardStreamSummary> BanditClient::RewardStream(
    absl::Span<const v1::RewardRequest> rewards) const {
  size_t next_index = 0;
  return RewardStream([&](v1::RewardRequest& out) {
    if (next_index == rewards.size()) return false;
    out = rewards[next_index++];
    return true;
  });
}

absl::StatusOr<v1::RewardStreamSummary> BanditClient::RewardStream(
    absl::FunctionRef<bool(v1::RewardRequest&)> next) const {
  grpc::ClientContext context;
  Prepare(context, options_.stream_deadline);
  v1::RewardStreamSummary summary;
  std::unique_ptr<grpc::ClientWriter<v1::RewardRequest>> writer =
      stub_->RewardStream(&context, &summary);
  v1::RewardRequest request;
  while (next(request)) {
    // A failed write means the stream is broken; Finish() below reports why.
    if (!writer->Write(request)) break;
    request.Clear();
  }
  writer->WritesDone();
  absl::Status status = FromGrpcStatus(writer->Finish());
  if (!status.ok()) return status;
  return summary;
}

absl::Status BanditClient::ExportDecisions(
    const v1::ExportDecisionsRequest& request,
    absl::FunctionRef<absl::Status(const v1::DecisionRecord&)> on_record) const {
  for (int attempt = 0;; ++attempt) {
    if (attempt > 0) absl::SleepFor(Backoff(attempt - 1));
    grpc::ClientContext context;
    Prepare(context, options_.stream_deadline);
    std::unique_ptr<grpc::ClientReader<v1::DecisionRecord>> reader =
        stub_->ExportDecisions(&context, request);
    v1::DecisionRecord record;
    bool delivered = false;
    absl::Status callback_status;
    while (reader->Read(&record)) {
      delivered = true;
      callback_status = on_record(record);
      if (!callback_status.ok()) {
        context.TryCancel();
        // Drain so that Finish() does not block on unread messages.
        while (reader->Read(&record)) {
        }
        break;
      }
    }
    const grpc::Status status = reader->Finish();
    if (!callback_status.ok()) return callback_status;
    if (status.ok() || delivered || !IsRetryableCode(status.error_code()) ||
        attempt >= options_.max_retries) {
      return FromGrpcStatus(status);
    }
  }
}

}  // namespace bandit::client
