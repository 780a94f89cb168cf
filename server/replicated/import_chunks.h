// ImportModel on the replicated log (server/replicated/README.md, "ImportModel in chunks"): a
// ModelSnapshot can be far larger than one NATS message, so the publishing replica splits the
// serialised ImportModelRequest into chunks, published in order under the message ids
// "import:<32 hex digits>:<i>/<n>" (a retried chunk is deduplicated by the stream), and every
// replica's applier reassembles them with an ImportAssembler and applies the whole import at
// the position of its LAST chunk.
//
// Every rule below is a function of the stream (sequences and chunk ids), never of a replica's
// memory or clock, so every replica keeps, drops and completes the same imports at the same
// positions. The assembler's state is persisted by the replica (one meta row per buffered chunk,
// storage/FORMAT.md, in the same WriteBatch as the stream cursor) and rebuilt with Restore, so
// a crash between chunks resumes exactly.
//
// Rules for a chunk (id, i, n) at stream sequence s:
//   - i == 0 opens the import (n == 1: complete at once), unless the open imports' bytes plus
//     this chunk's would exceed max_buffered_bytes: dropped.
//   - Chunks of an open import must come in order: i == next (the publisher sends chunk i + 1
//     only after chunk i was acknowledged); i < next is ignored (a redelivery after the stream's
//     duplicate window), i > next drops the import (a chunk is missing: it cannot complete).
//   - Any chunk of an import that is not open (finished, dropped, or never opened here: a
//     straggler) is ignored; a chunk whose n differs from the import's drops it.
//   - An import still open more than max_span_records sequences after its first chunk is
//     dropped (Expired(s), asked before every record), as is one whose next chunk would exceed
//     max_buffered_bytes.
//
// Threading: not thread-safe; the applier thread owns one. The const methods only judge, the
// mutating ones are called after the judged change is committed.
#ifndef SERVER_REPLICATED_IMPORT_CHUNKS_H_
#define SERVER_REPLICATED_IMPORT_CHUNKS_H_

#include <cstdint>
#include <map>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"

namespace server::replicated {

// Chunks of one import at most (a bound on the message id, not on size).
inline constexpr uint32_t kMaxImportChunks = 1u << 20;

struct ChunkId {
  std::string import_id;  // 32 lowercase hex digits
  uint32_t index = 0;
  uint32_t count = 0;
};

// "import:<id>:<i>/<n>".
std::string ChunkMessageId(const ChunkId& id);
// The inverse. INVALID_ARGUMENT for anything else (not an import chunk, i >= n, n == 0 or
// n > kMaxImportChunks, an id that is not 32 hex digits).
absl::StatusOr<ChunkId> ParseChunkMessageId(std::string_view message_id);
// `data` in pieces of at most chunk_bytes (REQUIRES: chunk_bytes > 0); one empty piece for
// empty data.
std::vector<std::string> SplitIntoChunks(std::string_view data, size_t chunk_bytes);

// What a chunk's NATS message holds beyond its data, rounded up: the headers of a publish,
// "NATS/1.0", Nats-Msg-Id (ChunkMessageId: at most 61 bytes) and Nats-Expected-Stream (the
// stream name), ~112 bytes + the name. A server's max_payload limits headers + data.
inline constexpr int64_t kChunkHeaderRoom = 1024;
// OK when a chunk of `chunk_bytes` with its headers (kChunkHeaderRoom, and the stream name)
// fits a message of `max_payload` bytes, the limit of the NATS server connected to (1 MiB by
// default). Else INVALID_ARGUMENT naming replicated_log.import_chunk_bytes and both sizes: a
// replica refuses to start rather than have every import's publish refused.
absl::Status CheckChunkFitsMaxPayload(int64_t chunk_bytes, std::string_view stream,
                                      int64_t max_payload);

struct ImportLimits {
  int64_t max_buffered_bytes = 256 << 20;  // over every open import
  uint64_t max_span_records = 100000;     // last chunk at most this many sequences after the first
};

class ImportAssembler {
 public:
  explicit ImportAssembler(ImportLimits limits) : limits_(limits) {}

  enum class Action {
    kBuffer,    // keep the chunk (Buffer)
    kComplete,  // the last chunk: Assemble, apply, then Remove
    kIgnore,    // nothing changes
    kDrop,      // the import is given up: Remove
  };
  struct Judgement {
    Action action = Action::kIgnore;
    std::string reason;  // kIgnore / kDrop: why, for the log and the waiting caller
  };
  // What the chunk `id` of `bytes` bytes at stream sequence `sequence` does (rules above), the
  // imports Expired(sequence) names counting as removed.
  Judgement Judge(uint64_t sequence, const ChunkId& id, size_t bytes) const;
  // The open imports the span rule drops at `sequence` (before the record there is applied).
  std::vector<std::string> Expired(uint64_t sequence) const;
  // The whole request: the buffered chunks of `import_id` then `last`. REQUIRES: Judge said
  // kComplete for `last`'s chunk.
  std::string Assemble(const std::string& import_id, std::string_view last) const;

  // REQUIRES: Judge said kBuffer for this chunk.
  void Buffer(uint64_t sequence, const ChunkId& id, std::string data);
  // Forgets the import (no-op when it is not open).
  void Remove(const std::string& import_id);
  // Rebuilds one buffered chunk from the store. Chunks of one import come in index order.
  void Restore(uint64_t sequence, const ChunkId& id, std::string data);

  // Chunks of an open import, for deleting its rows (0 when not open).
  uint32_t BufferedChunks(const std::string& import_id) const;
  int64_t buffered_bytes() const { return buffered_bytes_; }
  size_t open_imports() const { return open_.size(); }

 private:
  struct Open {
    uint64_t first_sequence = 0;
    uint32_t count = 0;
    std::vector<std::string> chunks;  // indexes 0 .. next - 1
    int64_t bytes = 0;
  };
  bool Expires(const Open& o, uint64_t sequence) const;

  const ImportLimits limits_;
  std::map<std::string, Open> open_;  // by import id
  int64_t buffered_bytes_ = 0;
};

}  // namespace server::replicated

#endif  // SERVER_REPLICATED_IMPORT_CHUNKS_H_
