#include "server/grpc_service.h"

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <optional>
#include <thread>
#include <utility>
#include <vector>

#include "absl/synchronization/mutex.h"

#include "server/rewards.h"

namespace server {

// A fixed set of threads running queued calls in order of arrival (see kBlockingWorkers).
class BlockingWork {
 public:
  explicit BlockingWork(int threads) {
    for (int i = 0; i < threads; ++i) threads_.emplace_back([this] { Loop(); });
  }
  ~BlockingWork() {
    {
      absl::MutexLock lock(&mu_);
      stop_ = true;
    }
    for (std::thread& t : threads_) t.join();
  }
  // Runs fn on a worker, or at once on the calling thread when there are none.
  void Run(std::function<void()> fn) {
    if (threads_.empty()) {
      fn();
      return;
    }
    absl::MutexLock lock(&mu_);
    queue_.push_back(std::move(fn));
  }

 private:
  void Loop() {
    while (true) {
      std::function<void()> fn;
      {
        absl::MutexLock lock(&mu_);
        auto ready = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stop_ || !queue_.empty(); };
        mu_.Await(absl::Condition(&ready));
        if (queue_.empty()) return;  // stopping, and everything queued has run
        fn = std::move(queue_.front());
        queue_.pop_front();
      }
      fn();
    }
  }

  absl::Mutex mu_;
  std::deque<std::function<void()>> queue_ ABSL_GUARDED_BY(mu_);
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<std::thread> threads_;
};

namespace {

// Decision records an export reads from the store at a time.
constexpr size_t kExportChunk = 1024;

// Counts the answers the operator watches for (rejected input, shed load).
void CountAnswer(ServerCounters& c, const absl::Status& s) {
  if (absl::IsInvalidArgument(s)) c.invalid_requests.fetch_add(1);
  if (absl::IsResourceExhausted(s)) c.resource_exhausted.fetch_add(1);
}

// The edge from a reactor's StartRead / StartWrite / Finish to the OnReadDone / OnWriteDone /
// OnDone that gRPC then runs on another thread, for ThreadSanitizer: gRPC provides it inside
// libgrpc's completion queue, which TSan cannot see in Debian's uninstrumented library, so it
// reports the reactor's own members (written before the call, read in the callback) as racing.
// Released just before each such call and acquired first thing in each callback; it orders
// nothing that gRPC does not already order.
class CallbackEdge {
 public:
  void Release() { edge_.fetch_add(1, std::memory_order_release); }
  void Acquire() { (void)edge_.load(std::memory_order_acquire); }

 private:
  std::atomic<uint32_t> edge_{0};
};

// A unary call's reactor. It gives the call's admission slot back when the answer is ready,
// just before Finish: gRPC reports a call done (OnDone) only after its client has the answer,
// at times much later on a loaded machine, so a client waiting for each answer before sending
// the next call was refused while none of its calls was being worked on. The live count is
// kept until OnDone (GrpcService::WaitCallsDone: a graceful stop lets the answer be written).
class AdmittedUnaryReactor final : public grpc::ServerUnaryReactor {
 public:
  explicit AdmittedUnaryReactor(GrpcService::Admitted admitted)
      : ticket_(std::move(admitted.ticket)), live_(std::move(admitted.live)) {}
  void Answer(const grpc::Status& status) {
    ticket_ = Admission::Ticket();
    Finish(status);
  }
  void OnDone() override { delete this; }
  // OnDone only frees (the live count's decrement is one uncontended lock), so gRPC may run it
  // on the thread that completes the call instead of handing it to its executor thread: one
  // thread wake-up less per call (bench/server_load_notes.md, "Context switches per call").
  bool InternalInlineable() override { return true; }

 private:
  Admission::Ticket ticket_;
  GrpcService::LiveCall live_;
};

template <typename Fn>
grpc::ServerUnaryReactor* Unary(BanditCore* core, grpc::CallbackServerContext*,
                                GrpcService::Admitted admitted, Fn fn) {
  const grpc::Status admission = admitted.status;
  AdmittedUnaryReactor* reactor = new AdmittedUnaryReactor(std::move(admitted));
  if (!admission.ok()) {
    reactor->Answer(admission);
    return reactor;
  }
  const absl::Status s = fn();
  CountAnswer(core->counters(), s);
  reactor->Answer(ToGrpcStatus(s));
  return reactor;
}

// Unary, with fn run on a worker (fn must capture by value: the handler has returned by then).
// A reactor may be finished from any thread, also before gRPC has bound it to the call.
template <typename Fn>
grpc::ServerUnaryReactor* BlockingUnary(BanditCore* core, BlockingWork* work,
                                        GrpcService::Admitted admitted, Fn fn) {
  const grpc::Status admission = admitted.status;
  AdmittedUnaryReactor* reactor = new AdmittedUnaryReactor(std::move(admitted));
  if (!admission.ok()) {
    reactor->Answer(admission);
    return reactor;
  }
  work->Run([core, reactor, fn = std::move(fn)]() {
    const absl::Status s = fn();
    CountAnswer(core->counters(), s);
    reactor->Answer(ToGrpcStatus(s));
  });
  return reactor;
}

template <typename T, typename Resp>
absl::Status Assign(absl::StatusOr<T> result, Resp* resp) {
  if (!result.ok()) return result.status();
  *resp = *std::move(result);
  return absl::OkStatus();
}

}  // namespace

grpc::Status ToGrpcStatus(const absl::Status& s) {
  if (s.ok()) return grpc::Status::OK;
  // absl and gRPC share the canonical code numbers.
  return grpc::Status(static_cast<grpc::StatusCode>(s.code()), std::string(s.message()));
}

GrpcService::GrpcService(BanditCore* core, TokenTable tokens, Admission* admission,
                         int blocking_workers)
    : core_(core),
      tokens_(std::move(tokens)),
      admission_(admission),
      blocking_(std::make_unique<BlockingWork>(blocking_workers)) {}

GrpcService::~GrpcService() = default;

GrpcService::Admitted GrpcService::Admit(grpc::CallbackServerContext* ctx, RpcClass c,
                                         std::string_view method) const {
  Admitted a;
  a.status = Authorize(ctx, method);
  if (!a.status.ok()) return a;
  if (admission_ != nullptr) {
    absl::StatusOr<Admission::Ticket> ticket = admission_->Admit(c);
    if (!ticket.ok()) {
      CountAnswer(core_->counters(), ticket.status());
      a.status = ToGrpcStatus(ticket.status());
      return a;
    }
    a.ticket = *std::move(ticket);
  }
  a.live = LiveCall(this);
  return a;
}

GrpcService::LiveCall::LiveCall(const GrpcService* service) : service_(service) {
  absl::MutexLock lock(&service_->live_mu_);
  ++service_->live_calls_;
}

GrpcService::LiveCall& GrpcService::LiveCall::operator=(LiveCall&& other) noexcept {
  if (this != &other) {
    Release();
    service_ = other.service_;
    other.service_ = nullptr;
  }
  return *this;
}

void GrpcService::LiveCall::Release() {
  if (service_ == nullptr) return;
  absl::MutexLock lock(&service_->live_mu_);
  --service_->live_calls_;
  service_ = nullptr;
}

bool GrpcService::WaitCallsDone(absl::Time deadline) const {
  absl::MutexLock lock(&live_mu_);
  auto none = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(live_mu_) { return live_calls_ == 0; };
  return live_mu_.AwaitWithDeadline(absl::Condition(&none), deadline);
}

grpc::Status GrpcService::Authorize(grpc::CallbackServerContext* ctx,
                                    std::string_view method) const {
  std::optional<std::string_view> authorization;
  const auto& md = ctx->client_metadata();
  if (auto it = md.find("authorization"); it != md.end()) {
    authorization.emplace(it->second.data(), it->second.size());
  }
  return ToGrpcStatus(server::Authorize(tokens_, authorization, method));
}

grpc::ServerUnaryReactor* GrpcService::CreateModel(grpc::CallbackServerContext* ctx,
                                                   const bandit::v1::CreateModelRequest* req,
                                                   bandit::v1::Model* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/CreateModel"),
               [&] { return Assign(core_->admin().CreateModel(*req), resp); });
}
grpc::ServerUnaryReactor* GrpcService::GetModel(grpc::CallbackServerContext* ctx,
                                                const bandit::v1::GetModelRequest* req,
                                                bandit::v1::Model* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/GetModel"),
               [&] { return Assign(core_->admin().GetModel(*req), resp); });
}
grpc::ServerUnaryReactor* GrpcService::ListModels(grpc::CallbackServerContext* ctx,
                                                  const bandit::v1::ListModelsRequest*,
                                                  bandit::v1::ListModelsResponse* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/ListModels"),
               [&] { return Assign(core_->admin().ListModels(), resp); });
}
grpc::ServerUnaryReactor* GrpcService::UpdateModel(grpc::CallbackServerContext* ctx,
                                                   const bandit::v1::UpdateModelRequest* req,
                                                   bandit::v1::Model* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/UpdateModel"),
               [&] { return Assign(core_->admin().UpdateModel(*req), resp); });
}
grpc::ServerUnaryReactor* GrpcService::DeleteModel(grpc::CallbackServerContext* ctx,
                                                   const bandit::v1::DeleteModelRequest* req,
                                                   bandit::v1::DeleteModelResponse*) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/DeleteModel"),
               [&] { return core_->admin().DeleteModel(*req); });
}
grpc::ServerUnaryReactor* GrpcService::Choose(grpc::CallbackServerContext* ctx,
                                              const bandit::v1::ChooseRequest* req,
                                              bandit::v1::ChooseResponse* resp) {
  return BlockingUnary(core_, blocking_.get(),
                       Admit(ctx, RpcClass::kChoose, "/bandit.v1.BanditService/Choose"),
                       [core = core_, req, resp] { return core->decisions().Choose(*req, resp); });
}
grpc::ServerUnaryReactor* GrpcService::Reward(grpc::CallbackServerContext* ctx,
                                              const bandit::v1::RewardRequest* req,
                                              bandit::v1::RewardResponse* resp) {
  return BlockingUnary(core_, blocking_.get(),
                       Admit(ctx, RpcClass::kRewards, "/bandit.v1.BanditService/Reward"),
                       [core = core_, req, resp]() -> absl::Status {
    absl::StatusOr<RewardVerdict> v = core->rewards().Reward(*req);
    if (!v.ok()) return v.status();
    resp->set_duplicate(v->kind == RewardVerdictKind::kDuplicate);
    return VerdictStatus(*v);
  });
}
grpc::ServerUnaryReactor* GrpcService::GetRegret(grpc::CallbackServerContext* ctx,
                                                 const bandit::v1::GetRegretRequest* req,
                                                 bandit::v1::GetRegretResponse* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/GetRegret"),
               [&] { return Assign(core_->reports().GetRegret(*req), resp); });
}
grpc::ServerUnaryReactor* GrpcService::GetArm(grpc::CallbackServerContext* ctx,
                                              const bandit::v1::GetArmRequest* req,
                                              bandit::v1::GetArmResponse* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/GetArm"),
               [&] { return Assign(core_->reports().GetArm(*req), resp); });
}
grpc::ServerUnaryReactor* GrpcService::ImportModel(grpc::CallbackServerContext* ctx,
                                                   const bandit::v1::ImportModelRequest* req,
                                                   bandit::v1::ImportModelResponse* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/ImportModel"),
               [&] { return Assign(core_->admin().ImportModel(*req), resp); });
}
grpc::ServerUnaryReactor* GrpcService::Drain(grpc::CallbackServerContext* ctx,
                                             const bandit::v1::DrainRequest* req,
                                             bandit::v1::DrainResponse* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/Drain"), [&] {
    *resp = core_->WaitForLearner(*req);
    return absl::OkStatus();
  });
}
grpc::ServerUnaryReactor* GrpcService::Activate(grpc::CallbackServerContext* ctx,
                                                const bandit::v1::ActivateRequest* req,
                                                bandit::v1::ActivateResponse* resp) {
  return BlockingUnary(core_, blocking_.get(),
                       Admit(ctx, RpcClass::kRewards, "/bandit.v1.BanditService/Activate"),
                       [core = core_, req, resp]() -> absl::Status {
    absl::StatusOr<RewardVerdict> v = core->rewards().Activate(*req);
    if (!v.ok()) return v.status();
    resp->set_already_active(v->kind == RewardVerdictKind::kDuplicate);
    return VerdictStatus(*v);
  });
}

grpc::ServerUnaryReactor* GrpcService::CreateGroup(grpc::CallbackServerContext* ctx,
                                                   const bandit::v1::CreateGroupRequest* req,
                                                   bandit::v1::TaskGroup* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/CreateGroup"),
               [&] { return Assign(core_->groups().CreateGroup(*req), resp); });
}
grpc::ServerUnaryReactor* GrpcService::GetGroup(grpc::CallbackServerContext* ctx,
                                                const bandit::v1::GetGroupRequest* req,
                                                bandit::v1::GetGroupResponse* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/GetGroup"),
               [&] { return Assign(core_->groups().GetGroup(*req), resp); });
}
grpc::ServerUnaryReactor* GrpcService::ListGroups(grpc::CallbackServerContext* ctx,
                                                  const bandit::v1::ListGroupsRequest*,
                                                  bandit::v1::ListGroupsResponse* resp) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/ListGroups"), [&] {
    *resp = core_->groups().ListGroups();
    return absl::OkStatus();
  });
}
grpc::ServerUnaryReactor* GrpcService::DeleteGroup(grpc::CallbackServerContext* ctx,
                                                   const bandit::v1::DeleteGroupRequest* req,
                                                   bandit::v1::DeleteGroupResponse*) {
  return Unary(core_, ctx, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/DeleteGroup"), [&] {
    return core_->groups().DeleteGroup(*req);
  });
}

grpc::ServerUnaryReactor* GrpcService::CreateCheckpoint(
    grpc::CallbackServerContext* ctx, const bandit::v1::CreateCheckpointRequest* req,
    bandit::v1::CreateCheckpointResponse* resp) {
  return BlockingUnary(
      core_, blocking_.get(),
      Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/CreateCheckpoint"),
      [core = core_, req, resp] { return Assign(core->checkpoints().Create(*req), resp); });
}

// Client-streaming rewards: each message goes through the same path as Reward; the summary
// counts the outcomes.
grpc::ServerReadReactor<bandit::v1::RewardRequest>* GrpcService::RewardStream(
    grpc::CallbackServerContext* ctx, bandit::v1::RewardStreamSummary* summary) {
  class Reactor : public grpc::ServerReadReactor<bandit::v1::RewardRequest> {
   public:
    Reactor(BanditCore* core, BlockingWork* work, bandit::v1::RewardStreamSummary* summary,
            Admitted admitted)
        : core_(core),
          work_(work),
          summary_(summary),
          ticket_(std::move(admitted.ticket)),
          live_(std::move(admitted.live)) {
      if (!admitted.status.ok()) {
        Answer(admitted.status);
        return;
      }
      Read();
    }
    void OnReadDone(bool ok) override {
      callback_edge_.Acquire();
      if (!ok) {
        Answer(grpc::Status::OK);
        return;
      }
      // On a worker (the reward waits for its commit); it ends with StartRead or Finish, so
      // OnDone cannot run before it has returned.
      work_->Run([this] { Apply(); });
    }
    void OnDone() override {
      callback_edge_.Acquire();
      delete this;
    }

   private:
    // The stream's slot is given back when its summary is ready (as a unary call's: see
    // AdmittedUnaryReactor), the live count when gRPC reports it done.
    void Answer(const grpc::Status& status) {
      ticket_ = Admission::Ticket();
      callback_edge_.Release();
      Finish(status);
    }
    void Read() {
      callback_edge_.Release();
      StartRead(&request_);
    }
    void Apply() {
      absl::StatusOr<RewardVerdict> v = core_->rewards().Reward(request_);
      if (!v.ok()) {
        // Shed load or a store failure: end the stream; the client retries what was not
        // counted in the summary.
        CountAnswer(core_->counters(), v.status());
        Answer(ToGrpcStatus(v.status()));
        return;
      }
      switch (v->kind) {
        case RewardVerdictKind::kAccepted:
          summary_->set_accepted(summary_->accepted() + 1);
          break;
        case RewardVerdictKind::kDuplicate:
          summary_->set_duplicate(summary_->duplicate() + 1);
          break;
        case RewardVerdictKind::kUnknown:
          summary_->set_unknown(summary_->unknown() + 1);
          break;
        case RewardVerdictKind::kLate:
          summary_->set_late(summary_->late() + 1);
          break;
        case RewardVerdictKind::kInvalid:
          summary_->set_invalid(summary_->invalid() + 1);
          break;
      }
      if (!v->message.empty() && summary_->errors_size() < 10) {
        summary_->add_errors(VerdictStatus(*v).ToString());
      }
      Read();
    }

    BanditCore* core_;
    BlockingWork* work_;
    bandit::v1::RewardStreamSummary* summary_;
    bandit::v1::RewardRequest request_;
    Admission::Ticket ticket_;  // held until Answer
    LiveCall live_;             // held until OnDone
    CallbackEdge callback_edge_;
  };
  return new Reactor(core_, blocking_.get(), summary,
                     Admit(ctx, RpcClass::kStream, "/bandit.v1.BanditService/RewardStream"));
}

// Server-streaming export: records are read in chunks so memory stays bounded, and written one
// at a time as the client takes them.
grpc::ServerWriteReactor<bandit::v1::DecisionRecord>* GrpcService::ExportDecisions(
    grpc::CallbackServerContext* ctx, const bandit::v1::ExportDecisionsRequest* req) {
  class Reactor : public grpc::ServerWriteReactor<bandit::v1::DecisionRecord> {
   public:
    Reactor(BanditCore* core, const bandit::v1::ExportDecisionsRequest& req, Admitted admitted)
        : core_(core),
          req_(req),
          ticket_(std::move(admitted.ticket)),
          live_(std::move(admitted.live)) {
      if (!admitted.status.ok()) {
        Answer(admitted.status);
        return;
      }
      Next();
    }
    void OnWriteDone(bool ok) override {
      callback_edge_.Acquire();
      if (!ok) {
        Answer(grpc::Status(grpc::StatusCode::CANCELLED, "client went away"));
        return;
      }
      Next();
    }
    void OnDone() override {
      callback_edge_.Acquire();
      delete this;
    }

   private:
    // The slot is given back with the final status (see AdmittedUnaryReactor); the records
    // before it were written while the call held it.
    void Answer(const grpc::Status& status) {
      ticket_ = Admission::Ticket();
      callback_edge_.Release();
      Finish(status);
    }
    void Next() {
      if (buffer_.empty() && !exhausted_) {
        absl::Status s = Fill();
        if (!s.ok()) {
          Answer(ToGrpcStatus(s));
          return;
        }
      }
      if (buffer_.empty()) {
        Answer(grpc::Status::OK);
        return;
      }
      current_ = std::move(buffer_.front());
      buffer_.pop_front();
      callback_edge_.Release();
      StartWrite(&current_);
    }
    // Reads the next chunk, resuming after the last record sent (same time, larger event id).
    absl::Status Fill() {
      bandit::v1::ExportDecisionsRequest r = req_;
      if (have_last_) *r.mutable_start_time() = last_time_;
      size_t taken = 0;
      absl::Status s =
          core_->reports().ExportDecisions(r, [&](const bandit::v1::DecisionRecord& rec) {
            if (have_last_) {
              const auto& t = rec.finalize_time();
              const bool same_time =
                  t.seconds() == last_time_.seconds() && t.nanos() == last_time_.nanos();
              if (same_time && rec.event_id() <= last_id_) return true;
            }
            buffer_.push_back(rec);
            return ++taken < kExportChunk;
          });
      if (!s.ok()) return s;
      if (taken < kExportChunk) exhausted_ = true;
      if (!buffer_.empty()) {
        have_last_ = true;
        last_time_ = buffer_.back().finalize_time();
        last_id_ = buffer_.back().event_id();
      }
      return absl::OkStatus();
    }

    BanditCore* core_;
    bandit::v1::ExportDecisionsRequest req_;
    std::deque<bandit::v1::DecisionRecord> buffer_;
    bandit::v1::DecisionRecord current_;
    bool exhausted_ = false;
    bool have_last_ = false;
    google::protobuf::Timestamp last_time_;
    std::string last_id_;
    Admission::Ticket ticket_;  // held until Answer
    LiveCall live_;             // held until OnDone
    CallbackEdge callback_edge_;
  };
  return new Reactor(core_, *req, Admit(ctx, RpcClass::kOther, "/bandit.v1.BanditService/ExportDecisions"));
}

}  // namespace server
