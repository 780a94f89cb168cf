// Checkpoints of the data directory (the CreateCheckpoint RPC): an openable copy of the whole
// RocksDB directory, taken between learner batches so the learner cursor inside it is exact.
// A server started on a copy of one (as its data_dir) restores a backup, or seeds a new
// replica that then reads the replicated log from the checkpoint's cursor (storage/FORMAT.md,
// "Checkpoints"; deploy/README.md, "Replicated").
//
// Where a client may make the server write: only strictly inside config.checkpoint_root, named
// by an absolute path that does not exist yet. The path is checked lexically (no "." or ".."
// parts) and then through the file system (the deepest existing ancestor, symbolic links
// resolved, must still be inside the root), so a link planted inside the root cannot lead out.
//
// Cost: the learner is held for the flush of the memtables plus the hard links (Store::
// CreateCheckpoint); Choose and Reward keep being logged meanwhile, so the learner lag grows by
// that long's worth of events (bounded by max_learner_lag like any lag) and is applied after.
//
// Threading: thread-safe; checkpoints run one at a time (each holds the learner).
#ifndef SERVER_CHECKPOINT_H_
#define SERVER_CHECKPOINT_H_

#include <string>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/v1/bandit.pb.h"
#include "server/core_context.h"

namespace server {

// The directory to write for a client's `requested` path under `root` (absolute, normalised:
// the config's checkpoint_root): `requested` with duplicate and trailing slashes removed, or
// INVALID_ARGUMENT naming `field` (empty, relative, a NUL byte, a "." or ".." part),
// PERMISSION_DENIED (not strictly inside `root`), FAILED_PRECONDITION (`root` empty:
// checkpoints are off). Lexical only: reads no file (CheckpointWriter::Create also checks the
// file system).
absl::StatusOr<std::string> ResolveCheckpointDirectory(std::string_view root,
                                                       std::string_view requested,
                                                       std::string_view field = "directory");

// OK when `root` is usable as config.checkpoint_root: empty (off), or an absolute path without
// "." or ".." parts that is neither inside `data_dir` nor contains it (a checkpoint written into
// the live RocksDB directory, or over it, would be refused late or worse). INVALID_ARGUMENT
// naming config.checkpoint_root otherwise. Lexical; `data_dir` may be relative (to the cwd).
absl::Status ValidateCheckpointRoot(std::string_view root, std::string_view data_dir);

class CheckpointWriter {
 public:
  // `core` must outlive this; its config's checkpoint_root is validated (ValidateCheckpointRoot).
  explicit CheckpointWriter(CoreContext* core) : c_(core) {}

  // Resolves req.directory (ResolveCheckpointDirectory), creates checkpoint_root and the missing
  // parents of the directory, and writes the checkpoint while no learner batch runs.
  // Errors: ResolveCheckpointDirectory's; PERMISSION_DENIED when the path leaves the root
  // through a symbolic link; ALREADY_EXISTS when it exists; UNAVAILABLE for an I/O error or a
  // full disk (nothing left behind but created parent directories); DATA_LOSS when the store
  // found corruption (storage::Store::CreateCheckpoint).
  absl::StatusOr<bandit::v1::CreateCheckpointResponse> Create(
      const bandit::v1::CreateCheckpointRequest& req);

 private:
  CoreContext* const c_;
};

}  // namespace server

#endif  // SERVER_CHECKPOINT_H_
