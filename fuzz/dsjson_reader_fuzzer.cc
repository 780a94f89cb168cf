// The Vowpal Wabbit DSJSON reader (replay/dsjson_reader.h) on arbitrary files.
//
// Input: [u8 flags] then the file. flags: 1 skip_bad; context_dim = 1 + (flags / 2) % 16,
// arm_feature_dim = flags / 32 (0 ignores per-action features).
// Checked: no crash; every event keeps the LoggedEvent contract and a Rewind reads the same events
// again (fuzz/reader_checks.h).
#include <cstdint>
#include <string>

#include "fuzz/fuzz_util.h"
#include "fuzz/reader_checks.h"
#include "replay/dsjson_reader.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  fuzz::Bytes in(data, size);
  const uint8_t flags = in.U8();
  bandit::replay::DsjsonReaderOptions options;
  options.read.skip_bad = flags & 1;
  options.context_dim = 1 + (flags >> 1) % 16;
  options.arm_feature_dim = flags >> 5;
  const std::string path = fuzz::WriteScratchFile("log.dsjson", in.Rest());
  auto reader = bandit::replay::DsjsonReader::Open(path, options);
  if (!reader.ok()) {
    FUZZ_CHECK(absl::IsInvalidArgument(reader.status()));
    return 0;
  }
  fuzz::CheckReader(**reader);
  return 0;
}
