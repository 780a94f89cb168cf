// The reader of the service's own decision-log export (replay/decision_log_reader.h, JSON lines
// of bandit.v1.DecisionRecord) on arbitrary files.
//
// Input: [u8 flags] then the file. flags: 1 skip_bad, 2 keep only model "m".
// Checked: no crash; Open fails with InvalidArgument only; every event keeps the LoggedEvent
// contract, with the dimensions Open fixed from the first row, and a Rewind reads the same events
// again (fuzz/reader_checks.h).
#include <cstdint>
#include <string>

#include "fuzz/fuzz_util.h"
#include "fuzz/reader_checks.h"
#include "replay/decision_log_reader.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  fuzz::Bytes in(data, size);
  const uint8_t flags = in.U8();
  bandit::replay::DecisionLogReaderOptions options;
  options.read.skip_bad = flags & 1;
  if (flags & 2) options.model = "m";
  const std::string path = fuzz::WriteScratchFile("decisions.jsonl", in.Rest());
  auto reader = bandit::replay::DecisionLogReader::Open(path, options);
  if (!reader.ok()) {
    FUZZ_CHECK(absl::IsInvalidArgument(reader.status()));
    return 0;
  }
  FUZZ_CHECK((*reader)->context_dim() >= 0 && (*reader)->arm_feature_dim() >= 0);
  fuzz::CheckReader(**reader);
  return 0;
}
