#include "server/replicated/import_chunks.h"

#include <algorithm>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace server::replicated {
namespace {

constexpr absl::string_view kPrefix = "import:";

bool IsHexId(absl::string_view s) {
  return s.size() == 32 && std::all_of(s.begin(), s.end(), [](char c) {
           return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f');
         });
}

}  // namespace

std::string ChunkMessageId(const ChunkId& id) {
  return absl::StrCat(kPrefix, id.import_id, ":", id.index, "/", id.count);
}

absl::StatusOr<ChunkId> ParseChunkMessageId(std::string_view message_id_std) {
  const absl::string_view message_id(message_id_std.data(), message_id_std.size());
  auto bad = [&] {
    return absl::InvalidArgumentError(
        absl::StrCat("\"", message_id, "\" is no import chunk id (import:<32 hex>:<i>/<n>)"));
  };
  if (message_id.substr(0, kPrefix.size()) != kPrefix) return bad();
  std::vector<absl::string_view> parts =
      absl::StrSplit(message_id.substr(kPrefix.size()), absl::MaxSplits(':', 1));
  if (parts.size() != 2 || !IsHexId(parts[0])) return bad();
  std::vector<absl::string_view> pos = absl::StrSplit(parts[1], absl::MaxSplits('/', 1));
  ChunkId id;
  id.import_id = std::string(parts[0]);
  if (pos.size() != 2 || !absl::SimpleAtoi(pos[0], &id.index) ||
      !absl::SimpleAtoi(pos[1], &id.count) || id.count == 0 || id.count > kMaxImportChunks ||
      id.index >= id.count) {
    return bad();
  }
  return id;
}

absl::Status CheckChunkFitsMaxPayload(int64_t chunk_bytes, std::string_view stream,
                                      int64_t max_payload) {
  const int64_t room = kChunkHeaderRoom + static_cast<int64_t>(stream.size());
  if (chunk_bytes + room <= max_payload) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrCat(
      "replicated_log.import_chunk_bytes ", chunk_bytes, " does not fit one NATS message: the "
      "server's max_payload is ", max_payload, " bytes, of which ", room,
      " are kept for headers; use at most ", max_payload - room));
}

std::vector<std::string> SplitIntoChunks(std::string_view data, size_t chunk_bytes) {
  std::vector<std::string> out;
  for (size_t at = 0; at < data.size(); at += chunk_bytes) {
    out.emplace_back(data.substr(at, chunk_bytes));
  }
  if (out.empty()) out.emplace_back();
  return out;
}

ImportAssembler::Judgement ImportAssembler::Judge(uint64_t sequence, const ChunkId& id,
                                                  size_t bytes) const {
  // Imports the span rule drops at this sequence count as gone already (Expired's contract:
  // they are removed before the record is applied).
  int64_t live_bytes = buffered_bytes_;
  for (const auto& [other, o] : open_) {
    if (Expires(o, sequence)) live_bytes -= o.bytes;
  }
  const int64_t size = static_cast<int64_t>(bytes);
  auto too_big = [&] {
    return Judgement{Action::kDrop,
                     absl::StrCat("import ", id.import_id,
                                  " would hold more than import_buffer_bytes (",
                                  limits_.max_buffered_bytes, ") with the imports already open")};
  };
  auto it = open_.find(id.import_id);
  if (it == open_.end() || Expires(it->second, sequence)) {
    if (id.index != 0) {
      return {Action::kIgnore, absl::StrCat("chunk ", id.index, "/", id.count, " of import ",
                                            id.import_id, ", which is not open (dropped or done)")};
    }
    if (id.count == 1) return {Action::kComplete, ""};
    if (live_bytes + size > limits_.max_buffered_bytes) return too_big();
    return {Action::kBuffer, ""};
  }
  const Open& o = it->second;
  const uint32_t next = static_cast<uint32_t>(o.chunks.size());
  if (id.count != o.count) {
    return {Action::kDrop, absl::StrCat("import ", id.import_id, ": chunk ", id.index, "/",
                                        id.count, " disagrees with its first chunk's count ",
                                        o.count)};
  }
  if (id.index < next) {
    return {Action::kIgnore, absl::StrCat("chunk ", id.index, "/", id.count, " of import ",
                                          id.import_id, " again")};
  }
  if (id.index > next) {
    return {Action::kDrop, absl::StrCat("import ", id.import_id, ": chunk ", next, "/", id.count,
                                        " is missing (chunk ", id.index, " came next)")};
  }
  if (id.index + 1 == id.count) return {Action::kComplete, ""};
  if (live_bytes + size > limits_.max_buffered_bytes) return too_big();
  return {Action::kBuffer, ""};
}

bool ImportAssembler::Expires(const Open& o, uint64_t sequence) const {
  return sequence > o.first_sequence && sequence - o.first_sequence > limits_.max_span_records;
}

std::vector<std::string> ImportAssembler::Expired(uint64_t sequence) const {
  std::vector<std::string> out;
  for (const auto& [id, o] : open_) {
    if (Expires(o, sequence)) out.push_back(id);
  }
  return out;
}

std::string ImportAssembler::Assemble(const std::string& import_id, std::string_view last) const {
  std::string out;
  auto it = open_.find(import_id);
  if (it != open_.end()) {
    out.reserve(static_cast<size_t>(it->second.bytes) + last.size());
    for (const std::string& c : it->second.chunks) out.append(c);
  }
  out.append(last);
  return out;
}

void ImportAssembler::Buffer(uint64_t sequence, const ChunkId& id, std::string data) {
  Open& o = open_[id.import_id];
  if (o.chunks.empty()) {
    o.first_sequence = sequence;
    o.count = id.count;
  }
  o.bytes += static_cast<int64_t>(data.size());
  buffered_bytes_ += static_cast<int64_t>(data.size());
  o.chunks.push_back(std::move(data));
}

void ImportAssembler::Remove(const std::string& import_id) {
  auto it = open_.find(import_id);
  if (it == open_.end()) return;
  buffered_bytes_ -= it->second.bytes;
  open_.erase(it);
}

void ImportAssembler::Restore(uint64_t sequence, const ChunkId& id, std::string data) {
  Buffer(sequence, id, std::move(data));
}

uint32_t ImportAssembler::BufferedChunks(const std::string& import_id) const {
  auto it = open_.find(import_id);
  return it == open_.end() ? 0 : static_cast<uint32_t>(it->second.chunks.size());
}

}  // namespace server::replicated
