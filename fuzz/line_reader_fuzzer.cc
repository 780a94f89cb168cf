// The line splitter and field parsers every log reader shares (replay/line_reader.h):
// LineReader over a file, SplitFields, ParseDouble, ParseInt and ParseTimestamp on every field.
//
// Input: the file.
// Checked: no crash or UB (UBSan: overflow in the date arithmetic); the lines are exactly the
// input's newline-separated segments, each without one trailing "\r", with no empty last line;
// progress() ends at 1; Rewind reads the same lines; a parsed number is finite.
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "fuzz/fuzz_util.h"
#include "replay/line_reader.h"

namespace {

namespace internal = bandit::replay::internal;

// The lines LineReader promises: split at '\n', one trailing '\r' dropped, and the text after
// the last '\n' a line only when non-empty.
std::vector<std::string> ExpectedLines(std::string_view s) {
  std::vector<std::string> out;
  size_t start = 0;
  for (;;) {
    const size_t nl = s.find('\n', start);
    std::string_view line = s.substr(start, nl == std::string_view::npos ? s.npos : nl - start);
    if (nl == std::string_view::npos && line.empty()) break;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    out.emplace_back(line);
    if (nl == std::string_view::npos) break;
    start = nl + 1;
  }
  return out;
}

std::vector<std::string> ReadLines(internal::LineReader& r) {
  std::vector<std::string> out;
  std::vector<std::string_view> fields;
  while (auto line = r.Next()) {
    FUZZ_CHECK(r.line() == static_cast<int64_t>(out.size()) + 1);
    out.emplace_back(*line);
    internal::SplitFields(*line, ',', &fields);
    for (std::string_view f : fields) {
      double d;
      int64_t i;
      if (internal::ParseDouble(f, &d)) FUZZ_CHECK(std::isfinite(d));
      (void)internal::ParseInt(f, &i);
      if (internal::ParseTimestamp(f, &d)) FUZZ_CHECK(std::isfinite(d));
    }
  }
  FUZZ_CHECK(!r.read_error());
  FUZZ_CHECK(r.progress() == 1.0);
  return out;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  const std::string path = fuzz::WriteScratchFile("lines.txt", text);
  auto reader = internal::LineReader::Open(path);
  FUZZ_CHECK(reader.ok());
  const std::vector<std::string> lines = ReadLines(**reader);
  FUZZ_CHECK(lines == ExpectedLines(text));
  FUZZ_CHECK((*reader)->Rewind().ok());
  FUZZ_CHECK(ReadLines(**reader) == lines);
  return 0;
}
