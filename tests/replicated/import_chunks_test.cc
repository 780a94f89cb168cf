// ImportModel chunk reassembly on the replicated log (server/replicated/import_chunks.h), without
// NATS: message ids, splitting, in-order reassembly, and every way an import is dropped or a
// chunk ignored, each a function of stream sequences only; and a restored assembler (what a
// replica rebuilds from its store after a crash between chunks) judging exactly as the one that
// never stopped.
#include "server/replicated/import_chunks.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "tests/testutil/status_matchers.h"

namespace {

using server::replicated::CheckChunkFitsMaxPayload;
using server::replicated::ChunkId;
using server::replicated::ChunkMessageId;
using server::replicated::ImportAssembler;
using server::replicated::ImportLimits;
using server::replicated::ParseChunkMessageId;
using server::replicated::SplitIntoChunks;
using testutil::IsOk;
using Action = ImportAssembler::Action;

constexpr char kA[] = "0123456789abcdef0123456789abcdef";
constexpr char kB[] = "fedcba9876543210fedcba9876543210";

ChunkId Id(const char* import, uint32_t i, uint32_t n) { return ChunkId{import, i, n}; }

// Judges, and on kBuffer / kComplete / kDrop does what the replica does after its commit.
// Returns the action; *whole gets the assembled bytes on kComplete.
Action Feed(ImportAssembler& a, uint64_t seq, const ChunkId& id, const std::string& data,
            std::string* whole = nullptr) {
  for (const std::string& gone : a.Expired(seq)) a.Remove(gone);
  ImportAssembler::Judgement j = a.Judge(seq, id, data.size());
  switch (j.action) {
    case Action::kBuffer:
      a.Buffer(seq, id, data);
      break;
    case Action::kComplete:
      if (whole != nullptr) *whole = a.Assemble(id.import_id, data);
      a.Remove(id.import_id);
      break;
    case Action::kDrop:
      a.Remove(id.import_id);
      break;
    case Action::kIgnore:
      break;
  }
  return j.action;
}

TEST(ImportChunksTest, MessageIdsRoundTripAndMalformedOnesAreRefused) {
  absl::StatusOr<ChunkId> id = ParseChunkMessageId(ChunkMessageId(Id(kA, 3, 7)));
  ASSERT_THAT(id, IsOk());
  EXPECT_EQ(id->import_id, kA);
  EXPECT_EQ(id->index, 3u);
  EXPECT_EQ(id->count, 7u);
  EXPECT_EQ(ChunkMessageId(Id(kA, 3, 7)), std::string("import:") + kA + ":3/7");
  for (const std::string& bad :
       {std::string("m:") + kA, std::string("import:") + kA + ":7/7",
        std::string("import:") + kA + ":0/0", std::string("import:abc:0/1"),
        std::string("import:") + kA + ":1", std::string("import:") + kA + ":-1/2",
        std::string("import:0123456789ABCDEF0123456789ABCDEF:0/1")}) {
    EXPECT_TRUE(absl::IsInvalidArgument(ParseChunkMessageId(bad).status())) << bad;
  }
}

TEST(ImportChunksTest, SplitPiecesConcatenateToTheDataAndRespectTheSize) {
  std::string data;
  for (int i = 0; i < 1000; ++i) data.push_back(static_cast<char>(i * 7));
  std::vector<std::string> pieces = SplitIntoChunks(data, 64);
  ASSERT_EQ(pieces.size(), 16u);  // ceil(1000 / 64)
  std::string joined;
  for (const std::string& p : pieces) {
    EXPECT_LE(p.size(), 64u);
    joined += p;
  }
  EXPECT_EQ(joined, data);
  EXPECT_EQ(SplitIntoChunks("", 64), std::vector<std::string>{""});
}

TEST(ImportChunksTest, AChunkMustFitTheServersMaxPayloadWithItsHeaders) {
  // nats-server's default max_payload (1 MiB) and the config's largest chunk.
  EXPECT_THAT(CheckChunkFitsMaxPayload((1 << 20) - 1024 - 13, "BANDIT_EVENTS", 1 << 20), IsOk());
  // The headers of the longest chunk message id really fit the room kept for them.
  const std::string longest = ChunkMessageId(Id(kA, 4294967294u, 4294967295u));
  EXPECT_LE(static_cast<int64_t>(longest.size()) + 112,
            server::replicated::kChunkHeaderRoom);
  // One byte more, or a server configured smaller: refused, naming the field and the sizes.
  EXPECT_THAT(CheckChunkFitsMaxPayload((1 << 20) - 1024 - 12, "BANDIT_EVENTS", 1 << 20),
              testutil::StatusIs(absl::StatusCode::kInvalidArgument,
                                 testing::AllOf(testing::HasSubstr("replicated_log.import_chunk_bytes"),
                                                testing::HasSubstr("max_payload is 1048576"),
                                                testing::HasSubstr("at most 1047539"))));
  EXPECT_THAT(CheckChunkFitsMaxPayload(512 << 10, "S", 256 << 10),
              testutil::StatusIs(absl::StatusCode::kInvalidArgument,
                                 testing::HasSubstr("max_payload is 262144")));
}

TEST(ImportChunksTest, ChunksInterleavedWithAnotherImportReassembleAtTheLastChunk) {
  ImportAssembler a(ImportLimits{});
  std::string whole_a, whole_b;
  EXPECT_EQ(Feed(a, 10, Id(kA, 0, 3), "aa"), Action::kBuffer);
  EXPECT_EQ(Feed(a, 11, Id(kB, 0, 2), "BB"), Action::kBuffer);
  EXPECT_EQ(Feed(a, 12, Id(kA, 1, 3), "bb"), Action::kBuffer);
  EXPECT_EQ(a.open_imports(), 2u);
  EXPECT_EQ(a.buffered_bytes(), 6);
  EXPECT_EQ(Feed(a, 13, Id(kB, 1, 2), "CC", &whole_b), Action::kComplete);
  EXPECT_EQ(whole_b, "BBCC");
  EXPECT_EQ(Feed(a, 14, Id(kA, 2, 3), "c", &whole_a), Action::kComplete);
  EXPECT_EQ(whole_a, "aabbc");
  EXPECT_EQ(a.open_imports(), 0u);
  EXPECT_EQ(a.buffered_bytes(), 0);
  // A one-chunk import completes at once, buffering nothing.
  std::string single;
  EXPECT_EQ(Feed(a, 15, Id(kB, 0, 1), "solo", &single), Action::kComplete);
  EXPECT_EQ(single, "solo");
}

TEST(ImportChunksTest, RedeliveredChunksAreIgnoredAndAGapDropsTheImport) {
  ImportAssembler a(ImportLimits{});
  EXPECT_EQ(Feed(a, 1, Id(kA, 0, 4), "x"), Action::kBuffer);
  EXPECT_EQ(Feed(a, 2, Id(kA, 1, 4), "y"), Action::kBuffer);
  EXPECT_EQ(Feed(a, 3, Id(kA, 1, 4), "y"), Action::kIgnore);  // past the duplicate window
  EXPECT_EQ(Feed(a, 4, Id(kA, 0, 4), "x"), Action::kIgnore);
  EXPECT_EQ(a.BufferedChunks(kA), 2u);
  EXPECT_EQ(Feed(a, 5, Id(kA, 3, 4), "w"), Action::kDrop);  // chunk 2 missing
  EXPECT_EQ(a.open_imports(), 0u);
  // Stragglers of the dropped import are ignored and buffer nothing.
  EXPECT_EQ(Feed(a, 6, Id(kA, 2, 4), "z"), Action::kIgnore);
  EXPECT_EQ(a.buffered_bytes(), 0);
  // A chunk whose count disagrees with the first chunk's drops the import.
  EXPECT_EQ(Feed(a, 7, Id(kB, 0, 3), "p"), Action::kBuffer);
  EXPECT_EQ(Feed(a, 8, Id(kB, 1, 4), "q"), Action::kDrop);
  EXPECT_EQ(a.open_imports(), 0u);
}

TEST(ImportChunksTest, AnImportNotCompleteWithinTheSpanIsDroppedAtThatSequence) {
  ImportAssembler a(ImportLimits{.max_buffered_bytes = 1 << 20, .max_span_records = 100});
  EXPECT_EQ(Feed(a, 1000, Id(kA, 0, 2), "x"), Action::kBuffer);
  EXPECT_TRUE(a.Expired(1100).empty());  // 100 records after: still in the span
  EXPECT_EQ(a.Expired(1101), std::vector<std::string>{kA});
  // Its last chunk, had it come at 1100, completes; at 1101 it finds the import gone.
  ImportAssembler b = a;
  std::string whole;
  EXPECT_EQ(Feed(b, 1100, Id(kA, 1, 2), "y", &whole), Action::kComplete);
  EXPECT_EQ(whole, "xy");
  EXPECT_EQ(Feed(a, 1101, Id(kA, 1, 2), "y"), Action::kIgnore);
  EXPECT_EQ(a.open_imports(), 0u);
}

TEST(ImportChunksTest, TheBufferLimitDropsTheImportWhoseChunkWouldExceedIt) {
  ImportAssembler a(ImportLimits{.max_buffered_bytes = 10, .max_span_records = 1000});
  EXPECT_EQ(Feed(a, 1, Id(kA, 0, 3), "aaaa"), Action::kBuffer);   // 4
  EXPECT_EQ(Feed(a, 2, Id(kB, 0, 3), "bbbb"), Action::kBuffer);   // 8
  EXPECT_EQ(Feed(a, 3, Id(kA, 1, 3), "aaaa"), Action::kDrop);     // would be 12: A is dropped
  EXPECT_EQ(a.buffered_bytes(), 4);
  EXPECT_EQ(Feed(a, 4, Id(kB, 1, 3), "bbbb"), Action::kBuffer);   // 8 again
  // The last chunk is not buffered, so it never counts against the limit.
  std::string whole;
  EXPECT_EQ(Feed(a, 5, Id(kB, 2, 3), "bbbbbbbb", &whole), Action::kComplete);
  EXPECT_EQ(whole, "bbbbbbbbbbbbbbbb");
  // A first chunk that alone exceeds the limit is dropped; the rest of that import is ignored.
  EXPECT_EQ(Feed(a, 6, Id(kA, 0, 2), std::string(11, 'x')), Action::kDrop);
  EXPECT_EQ(Feed(a, 7, Id(kA, 1, 2), "x"), Action::kIgnore);
}

// What a replica does after a crash between chunks: rebuild from the stored chunks (the ones
// committed with its cursor) and go on from the next sequence. Same judgements as never stopping.
TEST(ImportChunksTest, ARestoredAssemblerJudgesTheRestOfTheStreamAlike) {
  const ImportLimits limits{.max_buffered_bytes = 12, .max_span_records = 6};
  struct Rec {
    uint64_t seq;
    ChunkId id;
    std::string data;
  };
  const std::vector<Rec> stream = {
      {1, Id(kA, 0, 4), "aaa"}, {2, Id(kB, 0, 3), "bbb"}, {3, Id(kA, 1, 4), "aaa"},
      {4, Id(kB, 1, 3), "bbb"}, {5, Id(kA, 2, 4), "aaa"}, {6, Id(kB, 2, 3), "bbb"},
      {7, Id(kA, 3, 4), "aaa"}, {8, Id(kB, 0, 2), "cc"},  {15, Id(kB, 1, 2), "c"},
  };
  for (size_t crash = 1; crash < stream.size(); ++crash) {
    SCOPED_TRACE(crash);
    ImportAssembler live(limits);
    std::vector<Action> expected;
    std::vector<std::string> wholes(stream.size());
    for (size_t i = 0; i < stream.size(); ++i) {
      expected.push_back(Feed(live, stream[i].seq, stream[i].id, stream[i].data, &wholes[i]));
    }
    // The first `crash` records were committed: their buffered chunks are what the store holds.
    ImportAssembler before(limits);
    std::vector<Rec> stored;
    for (size_t i = 0; i < crash; ++i) {
      const Rec& r = stream[i];
      for (const std::string& gone : before.Expired(r.seq)) {
        before.Remove(gone);
        std::erase_if(stored, [&](const Rec& s) { return s.id.import_id == gone; });
      }
      const Action act = Feed(before, r.seq, r.id, r.data);
      if (act == Action::kBuffer) stored.push_back(r);
      if (act == Action::kComplete || act == Action::kDrop) {
        std::erase_if(stored, [&](const Rec& s) { return s.id.import_id == r.id.import_id; });
      }
    }
    ImportAssembler restored(limits);
    for (const Rec& r : stored) restored.Restore(r.seq, r.id, r.data);
    EXPECT_EQ(restored.buffered_bytes(), before.buffered_bytes());
    for (size_t i = crash; i < stream.size(); ++i) {
      std::string whole;
      EXPECT_EQ(Feed(restored, stream[i].seq, stream[i].id, stream[i].data, &whole), expected[i])
          << "record " << i;
      EXPECT_EQ(whole, wholes[i]) << "record " << i;
    }
  }
}

}  // namespace
