// The parts every concept of the server core shares (model admin, decisions, rewards,
// reports), wired once by BanditCore::Create. Owned by BanditCore; the concept classes hold a
// pointer to it.
//
// Threading: the members are thread-safe objects (see each); the struct itself is immutable
// after Create (admin_mu is a lock, not state).
#ifndef SERVER_CORE_CONTEXT_H_
#define SERVER_CORE_CONTEXT_H_

#include <memory>

#include "absl/synchronization/mutex.h"

#include "bandit/server/v1/server_config.pb.h"
#include "server/arm_cache.h"
#include "server/clock.h"
#include "server/counters.h"
#include "server/event_log.h"
#include "server/learner.h"
#include "server/model_registry.h"
#include "server/replicated/shared_log.h"
#include "server/task_groups.h"
#include "storage/store.h"

namespace server {

struct CoreContext {
  bandit::server::v1::ServerConfig config;  // validated, defaults applied
  Clock clock;
  ServerCounters counters;  // before the store: its fault hook counts here until it is closed
  std::unique_ptr<storage::Store> store;
  ModelRegistry models;
  std::unique_ptr<ArmCache> cache;
  std::unique_ptr<EventLog> log;
  std::unique_ptr<Learner> learner;
  TaskGroupRegistry groups;
  // Serialises model and group administration (ModelAdmin, GroupAdmin), so a model cannot be
  // deleted while a group that names it is being created.
  absl::Mutex admin_mu;
  // The replicated log (server/replicated/shared_log.h) when config.replicated_log is set, else
  // null: the embedded log. Set once, before serving (BanditCore::AttachSharedLog).
  SharedLog* shared_log = nullptr;
};

}  // namespace server

#endif  // SERVER_CORE_CONTEXT_H_
