// gRPC adapter: each handler checks the caller's token, calls BanditCore, and converts the
// absl::Status to a grpc::Status once. No behaviour lives here.
//
// Threading: handlers run on gRPC's callback threads; BanditCore is thread-safe. The calls that
// wait for a storage commit (Choose, Reward, Activate, RewardStream's rewards) run on the
// service's own worker threads instead (kBlockingWorkers): gRPC runs every callback handler on
// a few threads (2 on a 2-core machine), so a handler waiting for its commit, an fsync with
// sync_writes, would hold up every other call and leave RocksDB's group commit at most that
// many writers to group.
#ifndef SERVER_GRPC_SERVICE_H_
#define SERVER_GRPC_SERVICE_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "bandit/v1/bandit.grpc.pb.h"
#include "server/auth.h"
#include "server/admission.h"
#include "server/bandit_core.h"

namespace server {

grpc::Status ToGrpcStatus(const absl::Status& s);

class BlockingWork;

class GrpcService final : public bandit::v1::BanditService::CallbackService {
 public:
  // Default number of worker threads for the calls that wait for a commit: enough for RocksDB
  // to group that many commits (one fsync each group with sync_writes); calls beyond queue for
  // a worker (their number is bounded by the admission limits).
  static constexpr int kBlockingWorkers = 16;
  // tokens: accepted bearer tokens and their roles (server/auth.h); empty disables
  // authentication. admission: the in-flight bounds and drain state (server/admission.h); null
  // admits every call.
  // blocking_workers: threads for the calls that wait for a commit; 0 runs them on gRPC's
  // callback threads.
  GrpcService(BanditCore* core, TokenTable tokens, Admission* admission = nullptr,
              int blocking_workers = kBlockingWorkers);
  // Finishes the queued blocking calls, then joins the workers. Destroy after the gRPC server
  // has shut down.
  ~GrpcService() override;

  // Blocks until gRPC has reported every admitted call of this service done (its answer
  // written, or the call cancelled) or `deadline` passes; true if none is left. A graceful stop
  // waits for this after Admission::WaitIdle: a call gives its admission slot back as soon as its
  // answer is ready, before gRPC sends it (gRPC reports a call done only after its client has the
  // answer, so holding the slot until then refused clients that wait for each answer), and the
  // answer may still be unwritten then. Thread-safe.
  bool WaitCallsDone(absl::Time deadline) const;

  // Counts an admitted call from its handler until its reactor is destroyed (in OnDone), for
  // WaitCallsDone. Moves like Admission::Ticket; an empty one counts nothing.
  class LiveCall {
   public:
    LiveCall() = default;
    explicit LiveCall(const GrpcService* service);
    LiveCall(LiveCall&& other) noexcept : service_(other.service_) { other.service_ = nullptr; }
    LiveCall& operator=(LiveCall&& other) noexcept;
    ~LiveCall() { Release(); }

   private:
    void Release();
    const GrpcService* service_ = nullptr;
  };

  // A call past authentication and admission (status OK, a held ticket and a live count), or
  // the status to answer with.
  struct Admitted {
    grpc::Status status;
    Admission::Ticket ticket;
    LiveCall live;
  };

  grpc::ServerUnaryReactor* CreateModel(grpc::CallbackServerContext* ctx,
                                        const bandit::v1::CreateModelRequest* req,
                                        bandit::v1::Model* resp) override;
  grpc::ServerUnaryReactor* GetModel(grpc::CallbackServerContext* ctx,
                                     const bandit::v1::GetModelRequest* req,
                                     bandit::v1::Model* resp) override;
  grpc::ServerUnaryReactor* ListModels(grpc::CallbackServerContext* ctx,
                                       const bandit::v1::ListModelsRequest* req,
                                       bandit::v1::ListModelsResponse* resp) override;
  grpc::ServerUnaryReactor* UpdateModel(grpc::CallbackServerContext* ctx,
                                        const bandit::v1::UpdateModelRequest* req,
                                        bandit::v1::Model* resp) override;
  grpc::ServerUnaryReactor* DeleteModel(grpc::CallbackServerContext* ctx,
                                        const bandit::v1::DeleteModelRequest* req,
                                        bandit::v1::DeleteModelResponse* resp) override;
  grpc::ServerUnaryReactor* Choose(grpc::CallbackServerContext* ctx,
                                   const bandit::v1::ChooseRequest* req,
                                   bandit::v1::ChooseResponse* resp) override;
  grpc::ServerUnaryReactor* Reward(grpc::CallbackServerContext* ctx,
                                   const bandit::v1::RewardRequest* req,
                                   bandit::v1::RewardResponse* resp) override;
  grpc::ServerReadReactor<bandit::v1::RewardRequest>* RewardStream(
      grpc::CallbackServerContext* ctx, bandit::v1::RewardStreamSummary* summary) override;
  grpc::ServerUnaryReactor* GetRegret(grpc::CallbackServerContext* ctx,
                                      const bandit::v1::GetRegretRequest* req,
                                      bandit::v1::GetRegretResponse* resp) override;
  grpc::ServerUnaryReactor* GetArm(grpc::CallbackServerContext* ctx,
                                   const bandit::v1::GetArmRequest* req,
                                   bandit::v1::GetArmResponse* resp) override;
  grpc::ServerWriteReactor<bandit::v1::DecisionRecord>* ExportDecisions(
      grpc::CallbackServerContext* ctx, const bandit::v1::ExportDecisionsRequest* req) override;
  grpc::ServerUnaryReactor* ImportModel(grpc::CallbackServerContext* ctx,
                                        const bandit::v1::ImportModelRequest* req,
                                        bandit::v1::ImportModelResponse* resp) override;
  // Blocks a callback thread for at most 1 s (BanditCore::WaitForLearner).
  grpc::ServerUnaryReactor* Drain(grpc::CallbackServerContext* ctx,
                                  const bandit::v1::DrainRequest* req,
                                  bandit::v1::DrainResponse* resp) override;
  grpc::ServerUnaryReactor* Activate(grpc::CallbackServerContext* ctx,
                                     const bandit::v1::ActivateRequest* req,
                                     bandit::v1::ActivateResponse* resp) override;
  grpc::ServerUnaryReactor* CreateGroup(grpc::CallbackServerContext* ctx,
                                        const bandit::v1::CreateGroupRequest* req,
                                        bandit::v1::TaskGroup* resp) override;
  grpc::ServerUnaryReactor* GetGroup(grpc::CallbackServerContext* ctx,
                                     const bandit::v1::GetGroupRequest* req,
                                     bandit::v1::GetGroupResponse* resp) override;
  grpc::ServerUnaryReactor* ListGroups(grpc::CallbackServerContext* ctx,
                                       const bandit::v1::ListGroupsRequest* req,
                                       bandit::v1::ListGroupsResponse* resp) override;
  grpc::ServerUnaryReactor* DeleteGroup(grpc::CallbackServerContext* ctx,
                                        const bandit::v1::DeleteGroupRequest* req,
                                        bandit::v1::DeleteGroupResponse* resp) override;
  // On a worker: it waits for a memtable flush with the learner held (server/checkpoint.h).
  grpc::ServerUnaryReactor* CreateCheckpoint(grpc::CallbackServerContext* ctx,
                                             const bandit::v1::CreateCheckpointRequest* req,
                                             bandit::v1::CreateCheckpointResponse* resp) override;

 private:
  // server::Authorize (server/auth.h) for the call's "authorization" metadata and `method`, the
  // handler's full method name: UNAUTHENTICATED, PERMISSION_DENIED or OK.
  grpc::Status Authorize(grpc::CallbackServerContext* ctx, std::string_view method) const;
  // Authorize, then Admission::Admit(c) (RESOURCE_EXHAUSTED past the class's limit, UNAVAILABLE
  // while draining; both counted).
  Admitted Admit(grpc::CallbackServerContext* ctx, RpcClass c, std::string_view method) const;

  BanditCore* const core_;
  const TokenTable tokens_;
  mutable absl::Mutex live_mu_;
  mutable int64_t live_calls_ ABSL_GUARDED_BY(live_mu_) = 0;
  Admission* const admission_;
  const std::unique_ptr<BlockingWork> blocking_;
};

}  // namespace server

#endif  // SERVER_GRPC_SERVICE_H_
