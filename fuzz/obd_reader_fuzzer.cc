// The Open Bandit Dataset CSV reader (replay/obd_reader.h) on arbitrary files.
//
// Input: [u8 flags][u8 dims] then the file; if it holds a NUL byte, the bytes before it are
// item_context.csv (written beside the log) and the bytes after it the log, else there is no item
// context and num_items = 1 + flags / 16. flags: 1 skip_bad, 2 affinity, (flags / 4) % 4 the
// position filter; dims: user_feature_dim = dims % 9, item_category_dim = dims / 16 % 5.
// Checked: no crash; Open fails with InvalidArgument only; every event keeps the LoggedEvent
// contract and a Rewind reads the same events again (fuzz/reader_checks.h).
#include <cstdint>
#include <string>

#include "fuzz/fuzz_util.h"
#include "fuzz/reader_checks.h"
#include "replay/obd_reader.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  fuzz::Bytes in(data, size);
  const uint8_t flags = in.U8();
  const uint8_t dims = in.U8();
  std::string_view log = in.Rest();
  bandit::replay::ObdReaderOptions options;
  options.read.skip_bad = flags & 1;
  options.affinity = flags & 2;
  options.position = (flags >> 2) % 4;
  options.user_feature_dim = dims % 9;
  options.item_category_dim = dims / 16 % 5;
  if (const size_t nul = log.find('\0'); nul != std::string_view::npos) {
    fuzz::WriteScratchFile("item_context.csv", log.substr(0, nul));
    log.remove_prefix(nul + 1);
  } else {
    fuzz::RemoveScratchFile("item_context.csv");
    options.num_items = 1 + flags / 16;
  }
  const std::string path = fuzz::WriteScratchFile("log.csv", log);
  auto reader = bandit::replay::ObdReader::Open(path, options);
  if (!reader.ok()) {
    FUZZ_CHECK(absl::IsInvalidArgument(reader.status()));
    return 0;
  }
  FUZZ_CHECK((*reader)->context_dim() >= 0 && (*reader)->arm_feature_dim() >= 0);
  fuzz::CheckReader(**reader);
  return 0;
}
